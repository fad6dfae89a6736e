# The CPU benchmark run (under an hour on 2 cores for either recipe: mapvr about 2 s/step,
# maptr about 0.3 s/step on one core): tiny model with 30 instance queries, noisy BEV-raster
# input, synthetic world, validated on synthetic frames. benchmarks/train_compare.py trains
# both recipes with a shorter budget of its own; this config is the longer single-recipe run.
#   geomap train --config configs/cpu_bench.yaml --set recipe.name=maptr
name: cpu_bench
seed: 0
device: cpu
out_dir: runs/cpu_bench
model:
  preset: tiny
  num_queries: 30
data:
  source: synthetic
  val_source: synthetic
  train_frames: 4096
  val_frames: 64
  input: raster
  input_size: [128, 64]
recipe:
  name: mapvr      # maptr | mapvr, plus any Recipe field, e.g. line_grad: exact
train:
  steps: 1500
  batch_size: 4
  warmup_steps: 75
  lr: 2.0e-3
  val_every: 250
  ckpt_every: 250
eval:
  max_det: 50
  metrics: [raster, chamfer]
