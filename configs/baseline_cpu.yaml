# The CPU baseline: the tiny model at the budget where its validation curve is flat, on one core
# (run times with their machine: wall_s of benchmarks/results/train_runs/compare/*.json).
# Measured against quick_cpu's input (benchmarks/results/train_tuning.md, section 3): a 256 x 128
# input raster (0.23 m / px) and a 64 x 32 BEV grid (quick_cpu: 128 x 64 input resampled to
# 50 x 25) gave +4.9 AP_Chamfer and +5.5 AP_raster at 3,000 steps for 1.3x the step time.
# benchmarks/train_compare.py trains both recipes from this config.
#   geomap train --config configs/baseline_cpu.yaml --set recipe.name=maptr
name: baseline_cpu
seed: 0
device: cpu
out_dir: runs/baseline_cpu
model:
  preset: tiny
  num_queries: 50   # 30 -> 50: +10.6 AP_Chamfer at 5,000 steps (train_tuning.md, section 5)
  bev_size: [64, 32]
data:
  source: synthetic
  val_source: synthetic
  train_frames: 2048
  val_frames: 64
  input: raster
  input_size: [256, 128]
recipe:
  name: mapvr      # maptr | mapvr, plus any Recipe field, e.g. line_grad: exact
train:
  steps: 5000
  batch_size: 4
  warmup_steps: 250
  lr: 2.0e-3
  # decay_frac 1 (the default): the cosine runs to the last step, the best model for the budget
  # (56.8 AP_Chamfer over 3 seeds). benchmarks/train_compare.py sets 0.8 (the cosine ends at step
  # 4,000, the last 1,000 hold its floor) so that the curve's last 20 % can show that the schedule
  # has run its course; that costs about 5 AP_Chamfer (train_compare.md)
  val_every: 500
  ckpt_every: 500
eval:
  max_det: 50
  metrics: [raster, chamfer]
