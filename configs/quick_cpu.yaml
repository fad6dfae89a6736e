# The first training to run: a quick CPU run that visibly learns (what to expect, measured: README,
# "Your first training"). Tiny model with 50 instance queries, noisy BEV-raster input 128 x 64,
# the synthetic world, the maptr recipe (on this budget it learns the lines fastest; mapvr, the
# rendered supervision, is --set recipe.name=mapvr: slower per step, ahead on AP_raster).
#   geomap train --config configs/quick_cpu.yaml [--set recipe.name=mapvr]
name: quick_cpu
seed: 0
device: cpu
out_dir: runs/quick_cpu
model:
  preset: tiny
  num_queries: 50
data:
  source: synthetic
  val_source: synthetic
  train_frames: 2048
  val_frames: 32
  input: raster
  input_size: [128, 64]
recipe:
  name: maptr      # maptr | mapvr, plus any Recipe field, e.g. line_grad: exact
train:
  steps: 1500
  batch_size: 4
  lr: 2.0e-3
  backbone_lr_mult: 0.1
  weight_decay: 0.01
  grad_clip: 35.0
  warmup_steps: 75
  amp: true
  val_every: 500
  ckpt_every: 500
eval:
  max_det: 50
  metrics: [raster, chamfer]
