# A quick CPU run (minutes on 2 cores): tiny model, noisy BEV-raster input, synthetic world.
#   geomap train --config configs/quick_cpu.yaml [--set train.recipe=maptr]
name: quick_cpu
seed: 0
device: cpu
out_dir: runs/quick_cpu
model:
  preset: tiny
data:
  source: synthetic
  val_source: synthetic
  train_frames: 512
  val_frames: 32
  input: raster
  input_size: [128, 64]
train:
  recipe: mapvr
  steps: 300
  batch_size: 4
  lr: 6.0e-4
  backbone_lr_mult: 0.1
  weight_decay: 0.01
  grad_clip: 35.0
  warmup_steps: 30
  amp: true
  val_every: 100
  ckpt_every: 100
eval:
  max_det: 50
  metrics: [raster, chamfer]
