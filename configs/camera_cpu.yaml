# Camera input on CPU: six synthetic camera views (64 x 112) -> tiny ResNet-18-shaped backbone
# (GroupNorm, trained from scratch) -> GKT lifting (BEV queries, pillars at 0 and 1 m projected
# with each sample's own calibration, 3 x 5 kernel, 4 heads) -> 50 x 25 BEV -> decoder.
# A non-flat ground (grades up to 4 %, hills up to 0.6 m, a road crown: flat-ground lifting is
# wrong), per-sample rig jitter (body pitch/roll +-1 degree, height +-5 cm) and a training
# resize / crop of the images (intrinsics follow); the views are rendered in a DataLoader worker.
#   geomap train --config configs/camera_cpu.yaml [--set model.lifting.kind=ipm]
name: camera_cpu
seed: 0
device: cpu
out_dir: runs/camera_cpu
model:
  preset: tiny
  num_queries: 30
  backbone: {depth: 18, widths: [16, 32, 64, 128], blocks: [1, 1, 1, 1], norm: group, neck_stride: 16}
  lifting: {kind: gkt, heights: [0.0, 1.0], kernel: [3, 5], num_heads: 4, ffn_dims: 128}
data:
  source: synthetic
  val_source: synthetic
  train_frames: 256
  val_frames: 16
  input: camera
  image_size: [64, 112]
  image_scale: [0.9, 1.1]
  rig_jitter: [1.0, 0.05]
  relief: 1.0
  workers: 1
train:
  recipe: mapvr
  steps: 300
  batch_size: 2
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
