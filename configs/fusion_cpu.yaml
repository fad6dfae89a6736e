# Camera + LiDAR (C & L) on the synthetic world at CPU scale: the tiny model with the camera
# lifting branch and the pillar LiDAR branch fused by a ConvFuser (MapTR's fusion setting,
# smaller). Synthetic sweeps: a 32-beam spinning LiDAR ray-cast against each frame's 3D scene
# (ground, curbs, the cameras' vehicle boxes, poles; paint returns brighter).
#   geomap train --config configs/fusion_cpu.yaml [--set recipe.name=maptr]
# configs/lidar_cpu.yaml is the LiDAR-only (L) run with the same budget.
name: fusion_cpu
seed: 0
device: cpu
out_dir: runs/fusion_cpu
model:
  preset: tiny
  num_queries: 30
  pillar_size: [0.3, 0.3]   # MapTR: 0.1 m voxels (GPU scale); 200 x 100 pillars here
  pc_z_range: [-5.0, 3.0]
data:
  source: synthetic
  val_source: synthetic
  train_frames: 512
  val_frames: 32
  input: fusion
  input_size: [128, 64]
  image_size: [96, 160]
  lidar:
    beams: 32
    azimuth_step_deg: 0.4
    max_range: 70.0
    dropout: 0.05
    range_noise_m: 0.02
recipe:
  name: mapvr      # maptr | mapvr, plus any Recipe field, e.g. line_grad: exact
train:
  steps: 300
  batch_size: 2
  lr: 6.0e-4
  backbone_lr_mult: 0.1
  warmup_steps: 30
  val_every: 100
  ckpt_every: 100
eval:
  max_det: 50
  metrics: [raster, chamfer]
