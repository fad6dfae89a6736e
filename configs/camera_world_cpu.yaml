# Camera input on CPU, on the rich synthetic world: camera_cpu.yaml's tiny model (ResNet-18-shaped
# backbone, GroupNorm, from scratch; GKT lifting: pillars at 0 and 1 m, 3 x 5 kernel, 4 heads;
# 50 x 25 BEV) trained on views with the whole roadside world of Appearance.rich(): poles every
# ~20 m, building facades behind raised (0.15 m) paved sidewalks, trees and bushes, a per-sample
# sun with cast shadows and brightness, light fog, texture variation; a non-flat ground (grades,
# hills, crown), per-sample rig jitter (body pitch/roll +-1 degree, height +-5 cm) and a training
# resize / crop (intrinsics follow). The views are rendered in a DataLoader worker.
#   geomap train --config configs/camera_world_cpu.yaml [--set model.lifting.kind=ipm]
# Budget: 300 steps of batch 2 (as camera_cpu.yaml). Measured with
#   geomap train --config configs/camera_world_cpu.yaml --set train.steps=3 --set data.val_frames=1
# on a 2-core CPU that two other trainings kept busy (so an upper bound): step 1 took 32.9 s (the
# worker's start and first batch, data 14.0 s), step 2 4.0 s (data 0.2 s: the worker renders the
# next batch, about 1 s a sample, while the network steps); expect ~4 s a step, 300 steps in ~20 min.
name: camera_world_cpu
seed: 0
device: cpu
out_dir: runs/camera_world_cpu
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
  appearance: {poles: 20.0, facades: true, vegetation: 6.0, lighting: 1.0, fog: 0.004, wet: 0.0, texture: 0.5}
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
