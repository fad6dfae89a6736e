# The CPU benchmark run (under an hour on 2 cores): tiny model, noisy BEV-raster input,
# synthetic world, validated on synthetic frames. benchmarks/train_compare.py trains both
# recipes with a budget of its own; this config is the longer single-recipe run.
#   geomap train --config configs/cpu_bench.yaml --set train.recipe=maptr
name: cpu_bench
seed: 0
device: cpu
out_dir: runs/cpu_bench
model:
  preset: tiny
data:
  source: synthetic
  val_source: synthetic
  train_frames: 4096
  val_frames: 64
  input: raster
  input_size: [128, 64]
train:
  recipe: mapvr
  steps: 3000
  batch_size: 4
  lr: 6.0e-4
  warmup_steps: 150
  log_every: 10
  val_every: 500
  ckpt_every: 500
eval:
  max_det: 50
  metrics: [raster, chamfer]
