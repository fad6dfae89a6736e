# The MapTR-tiny-sized GPU setting: ResNet-50 (frozen stem + stage 1, frozen BatchNorm
# statistics, one-level FPN at stride 32), GKT lifting (3 x 5 kernel, 4 heads, 4 pillar heights),
# 256-d, 6 decoder layers, BEV 200 x 100, 50 x 20 queries, six synthetic camera images,
# AdamW 6e-4 (backbone x 0.1), wd 0.01, clip 35, cosine with 500 warm-up steps, batch 8 per GPU
# and no dropout (the public 24-epoch config); 24 "epochs" of a nuScenes-train-sized synthetic
# set (28,130 frames) on 8 GPUs = 10,549 steps. AMP on.
#   torchrun --nproc_per_node 8 -m geomap train --config configs/maptr_tiny_gpu.yaml
#   geomap train --config configs/maptr_tiny_gpu.yaml --set recipe.name=maptr   (one GPU)
name: maptr_tiny_gpu
seed: 0
device: cuda
out_dir: runs/maptr_tiny_gpu
model:
  preset: maptr_tiny
  # a LOCAL torchvision ResNet-50 state dict (e.g. torchvision's resnet50 checkpoint file); never
  # downloaded. null: trained from scratch.
  backbone: {weights: null}
data:
  source: synthetic
  val_source: synthetic
  train_frames: 28130
  val_frames: 500
  input: camera
  input_size: [200, 100]
  image_size: [448, 800]
  workers: 8
recipe:
  name: mapvr      # maptr | mapvr, plus any Recipe field, e.g. line_grad: exact
train:
  steps: 10549
  batch_size: 8
  lr: 6.0e-4
  backbone_lr_mult: 0.1
  weight_decay: 0.01
  grad_clip: 35.0
  warmup_steps: 500
  amp: true
  val_every: 2000
  ckpt_every: 1000
eval:
  max_det: 50
  metrics: [raster, chamfer]
  workers: 8
