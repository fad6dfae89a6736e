# The camera model that maps on CPU (issue 27's 60-minute budget): camera_cpu.yaml's tiny model
# (ResNet-18-shaped backbone, GroupNorm, from scratch; GKT lifting) on the rich non-flat world
# (Appearance.rich(), relief 1), with what paid in benchmarks/results/camera_ladder.md and
# camera_seeds.md:
#   - features at stride 4 (model.backbone.neck_stride: a divider is about one pixel wide at 10 m);
#   - the pixels' own parameter-free lift at 128 x 64 (model.lifting.pixel_grid) onto the ground
#     measured from a LiDAR sweep of the same scene (model.lifting.pixel_surface=lidar,
#     geomap.bev.ground_from_points; 0.15-0.19 m from the true relief, the flat guess 0.48-0.53 m);
#     the sweep comes from data.lidar's simulated sensor, so the cameras are not the only sensor;
#   - the auxiliary BEV segmentation loss at weight 5 (model.aux_seg, recipe.seg_weight);
#   - 50 instance queries (model.num_queries; camera_cpu.yaml has 30): junction frames hold 12-15
#     elements on average and up to 28 (T 12.2, X 14.9 of the 2,048 training frames; docs/training.md); paired over 3 seeds 50 queries score +2.6 +- 1.3 AP_Chamfer
#     and +2.6 +- 2.1 AP_raster over 30 (benchmarks/results/camera_seeds_60min.md);
#   - twice camera_cpu's learning rate (train.lr 1.2e-3 for 6e-4): paired over 3 seeds +2.8 +- 1.6
#     AP_Chamfer and +3.7 +- 2.9 AP_raster at 7,000 steps, ahead on every seed; four times is not
#     better (one seed; benchmarks/results/camera_train_60min.md);
#   - 10,500 steps (train.steps; 7,000 before): paired over 3 seeds +4.5 +- 2.2 AP_Chamfer and
#     +3.6 +- 1.4 AP_raster over 7,000 at the same rate, ahead on every seed (the model was budget-bound).
# It is the ladder's rung gkt_rich_pixl with those overrides, at 10,500 steps on 2,048 frames
# (tests/benchmarks/test_camera_ladder.py checks that the two are the same config). Render the
# training frames once (their views, sweeps and measured ground: 821-1,467 s for 2,048 frames on
# one core of a 2-core AMD EPYC beside another job), then train (46-55 minutes of one core of a
# Zen 5 EPYC, 10,500 steps of 0.23-0.25 s and 21 validations; on the older EPYCs' 0.32-0.36 s step
# about 64-72 minutes, an estimate):
#   geomap data render --config configs/camera_lidarground_cpu.yaml --frames 2048 --out runs/rendered/lidarground
#   geomap train --config configs/camera_lidarground_cpu.yaml --set data.rendered=runs/rendered/lidarground
# Expect AP_Chamfer about 33 on the synthetic validation frames: 33.4 / 33.5 / 32.6 over seeds 0-2 on
# 96 frames a seed (33.2 +- 0.5, AP_raster 23.5 +- 0.8; benchmarks/results/camera_compare_10500_val96.md);
# the run's own 16 validation frames read 33.2 / 41.2 / 32.6 (35.7 +- 4.8; row lr2_10500 of
# benchmarks/results/camera_train_60min.md; at 7,000 steps 31.2 / 35.2 / 27.2); roads yes, junctions
# poorly (benchmarks/results/fit_gap_lr2.md).
# On a machine with a slower core, --set train.steps=7000 keeps the hour (about 31).
name: camera_lidarground_cpu
seed: 0
device: cpu
out_dir: runs/camera_lidarground_cpu
model:
  preset: tiny
  num_queries: 50
  aux_seg: true
  backbone: {depth: 18, widths: [16, 32, 64, 128], blocks: [1, 1, 1, 1], norm: group, neck_stride: 4}
  lifting: {kind: gkt, heights: [0.0, 1.0], kernel: [3, 5], num_heads: 4, ffn_dims: 128,
            pixel_grid: [128, 64], pixel_surface: lidar}
data:
  source: synthetic
  val_source: synthetic
  train_frames: 2048
  val_frames: 16
  input: camera
  image_size: [64, 112]
  image_scale: [0.9, 1.1]
  rig_jitter: [1.0, 0.05]
  relief: 1.0
  workers: 1
  appearance: {poles: 20.0, facades: true, vegetation: 6.0, lighting: 1.0, fog: 0.004, texture: 0.5}
train:
  recipe: mapvr
  steps: 10500
  batch_size: 2
  lr: 1.2e-3
  backbone_lr_mult: 0.1
  weight_decay: 0.01
  grad_clip: 35.0
  warmup_steps: 30
  amp: true
  val_every: 500
  ckpt_every: 500
recipe:
  seg_weight: 5.0
eval:
  max_det: 50
  metrics: [raster, chamfer]
