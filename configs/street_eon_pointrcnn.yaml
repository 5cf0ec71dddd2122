name: street_eon_pointrcnn
description: EON-PointRCNN (equivariant PointNet++ over C_4) on procedural streets, CPU-sized
data:
  dataset: procedural_street
  num_points: 4096
  max_objects: 32
  augment: {flip: true, rotate_degrees: 45.0}
  street: {num_train_scenes: 400, num_val_scenes: 40}
  eval_splits: [val]
model:
  detector: eon_pointrcnn
  num_rotations: 4
  num_classes: 3
  input_features: 1
  pointnet2:                  # PointRCNN's layout shrunk: two scales per SA layer, FP back to every point
    npoints: [1024, 256, 64, 16]
    radii: [[0.4, 0.8], [0.8, 1.6], [1.6, 3.2], [3.2, 6.4]]
    nsamples: [[8, 16], [8, 16], [8, 16], [8, 8]]
    sa_channels: [[[16], [16, 32]], [[32], [32, 64]], [[64], [64, 64]], [[64], [64, 128]]]
    fp_channels: [[64], [64], [32], [32]]
  seed_head_channels: [32]
  point_head_channels: [64]
  # RoIs (issue 31): cars own most foreground points, so the 256 best-scored points (32 RoIs, as
  # shipped before) were nearly all car points and pedestrians got no RoI; 100 RoIs of 1024
  # (OpenPCDet: 100 at test, 512 in training) spread them (the probe is in the issue-31 note).
  # Cost: a training step 1.59x (PointRCNN) and 1.61x (EON-PointRCNN) at 1 thread, by
  # `python bench/street_cost.py`, mostly the RoI NMS; 16384 points (PointRCNN's KITTI setting)
  # cost 2.6x / 3.0x and were not taken: `eon train street_pointrcnn data.num_points=16384
  # eval.every_epochs=5` had Car 3D AP40 moderate 7.3 at step 500 against 14.6 at 4096, and no
  # pedestrian at either.
  num_candidates: 1024
  num_rois: 100               # test; training keeps num_train_rois and samples roi_per_scene of them
  num_train_rois: 128
  roi_sampling: {roi_per_scene: 32}   # the rest as OpenPCDet (half foreground at IoU >= 0.55, ...)
  roi_nms_iou: 0.8
  pool_points: 64
  pool_margin: 1.0
  refinement:
    npoints: [32]
    radii: [0.8]
    nsamples: [16]
    sa_channels: [[32, 64]]
    global_channels: [64, 128]
    xyz_channels: 32
    head_channels: [64]
  conf_threshold: 0.1
  nms_iou: 0.1
loss: {}
train:
  epochs: 20
  batch_size: 4
  lr: 0.002
  lr_decay_epochs: [12, 16]
  grad_clip_norm: 10.0
  bn_momentum_step: 5
  log_every: 10
eval:
  batch_size: 4
  iou_thresholds: [0.7, 0.5]
