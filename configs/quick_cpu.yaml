# A quick CPU run (about 5 minutes with mapvr, 2 with maptr, on one core): tiny model with 30
# instance queries (synthetic frames hold about 5-20 elements), noisy BEV-raster input,
# synthetic world. benchmarks/train_compare.py starts from this config.
#   geomap train --config configs/quick_cpu.yaml [--set recipe.name=maptr]
name: quick_cpu
seed: 0
device: cpu
out_dir: runs/quick_cpu
model:
  preset: tiny
  num_queries: 30
data:
  source: synthetic
  val_source: synthetic
  train_frames: 512
  val_frames: 32
  input: raster
  input_size: [128, 64]
recipe:
  name: mapvr      # maptr | mapvr, plus any Recipe field, e.g. line_grad: exact
train:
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
