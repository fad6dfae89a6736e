# nuScenes v1.0-mini on the CPU, nuScenes Map (extended) classes: the six cameras of every
# keyframe (MapTR's mini_train / mini_val scenes), tiny images (900 x 1600 scaled by 0.1 to
# 90 x 160, padded to 96 x 160), the tiny camera model. About 2 s per mapvr step on one shared
# CPU core (measured on the test fixture's images; docs/data.md), so about 4 minutes of training.
#   geomap train --config configs/nuscenes_mini_cpu.yaml --set data.dataroot=/data/nuscenes
#   geomap predict --checkpoint runs/nuscenes_mini_cpu/last.pt --out pred.json
#   geomap eval all pred.json --classes nuscenes_extended
# Drop `classes` (and --classes) for MapTR's three classes.
name: nuscenes_mini_cpu
seed: 0
device: cpu
out_dir: runs/nuscenes_mini_cpu
classes:  # nuScenes Map (extended): geomap.classes.ClassTable.nuscenes_extended()
  0: [divider, line]
  1: [ped_crossing, polygon]
  2: [boundary, line]
  3: [stop_line, polygon]
  4: [intersection, polygon]
  5: [carpark_area, polygon]
model:
  preset: tiny
  num_queries: 30
  num_points: 20
  num_cameras: 6
data:
  source: nuscenes
  val_source: nuscenes
  dataroot: data/nuscenes
  version: v1.0-mini
  train_frames: 404
  val_frames: 81
  input: camera
  input_size: [128, 64]
  image_size: [96, 160]
recipe:
  name: mapvr      # maptr | mapvr, plus any Recipe field, e.g. line_grad: exact
train:
  steps: 100
  batch_size: 2
  warmup_steps: 10
  lr: 6.0e-4
  val_every: 50
  ckpt_every: 50
eval:
  max_det: 50
  metrics: [raster, chamfer]
