# One Argoverse 2 sensor log (or a folder of logs) on the CPU: the seven ring cameras synchronised
# to ring_front_center at 10 Hz (25 ms tolerance), scaled so the portrait front camera fits
# 96 x 128 (then padded to a multiple of 32), MapTR's three classes. The first val_frames samples
# validate, the rest train.
#   geomap train --config configs/av2_sensor_cpu.yaml --set data.dataroot=/data/av2/sensor/val/<log_id>
#   geomap predict --checkpoint runs/av2_sensor_cpu/last.pt --out pred.json
#   geomap eval all pred.json
name: av2_sensor_cpu
seed: 0
device: cpu
out_dir: runs/av2_sensor_cpu
model:
  preset: tiny
  num_queries: 30
  num_points: 20
  num_cameras: 7
data:
  source: av2_sensor
  val_source: av2_sensor
  dataroot: data/av2/log
  train_frames: 1000
  val_frames: 30
  input: camera
  input_size: [128, 64]
  image_size: [96, 128]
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
