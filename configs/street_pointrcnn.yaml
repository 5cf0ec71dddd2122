name: street_pointrcnn
description: PointRCNN (plain PointNet++) on procedural streets, CPU-sized
data:
  dataset: procedural_street
  # Points (issue 31; `python bench/street_diagnosis.py` on 40 validation streets, the first
  # number at 4096 uniform points, as shipped before, the second at these settings): a pedestrian
  # keeps a median of 4 -> 15 points, a cyclist 8 -> 24, a car 11 -> 41; ground_share keeps at most a quarter of the points on the ground
  # (within 0.2 m of the lowest point of its 2 m cell), which is most of a uniform draw.
  num_points: 8192
  ground_share: 0.25
  max_objects: 32
  augment: {flip: true, rotate_degrees: 45.0}
  street: {num_train_scenes: 400, num_val_scenes: 40}
  eval_splits: [val]
model:
  detector: pointrcnn
  num_rotations: 1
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
  # RoIs (issue 31), by bench/street_diagnosis.py on PointRCNN trained 1000 steps at 8192 points:
  # the 1024 best-scored points were nearly all on cars (a car has 41), so only 18% of the
  # pedestrians (11% of cyclists) had a point among them and 8% a RoI above their KITTI IoU;
  # with every point a candidate and 200 RoIs, 100% and 45%. So: all points are candidates
  # (OpenPCDet keeps 9000 of 16384 before its NMS), 200 RoIs at test (OpenPCDet: 100, on scenes
  # with fewer objects) and 256 in training, 64 sampled a scene.
  # Together with the class-balanced segmentation below, `eon train street_pointrcnn` (one seed,
  # val 3D AP40 moderate, Car / Pedestrian / Cyclist) at step 500: 18.3 / 6.5 / 0.0, at step
  # 1000: 42.6 / 9.8 / 4.4, at step 1500: 80.7 / 25.8 / 12.8, at step 2000 (the end): 87.7 / 23.6 / 15.2, against 14.6 / 0.0 / 0.0, 27.9 /
  # 0.0 / 0.0 and 70.7 / 1.4 / 0.0 as shipped before (which ended at 69.2 / 2.2 / 0.0 at step
  # 2000), and 17.2 / 0.0 / 0.0 and 28.7 / 2.0 / 0.0 with the points alone (steps 500, 1000). Cost of a training step, `python bench/street_cost.py` (1 thread, quiet
  # 2-core machine, median of 3, interleaved with the settings shipped before): PointRCNN 1025 ms
  # against 466 (2.2x; 651 ms, 1.4x, with the points alone), EON-PointRCNN 3883 ms against 1420
  # (2.7x; runs 2415-4322 ms), so 20 epochs take about 35 min and 2 h 10 min.
  num_candidates: 8192
  num_rois: 200               # test; training keeps num_train_rois and samples roi_per_scene of them
  num_train_rois: 256
  roi_sampling: {roi_per_scene: 64}   # the rest as OpenPCDet (half foreground at IoU >= 0.55, ...)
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
loss:
  # each class present gets the same total weight in the foreground focal loss: cars own most
  # foreground points, and without it a pedestrian's best foreground probability had a median
  # of 0.23 (0.49 with it, PointRCNN at step 800, 4096 points; bench/street_diagnosis.py)
  segmentation_balance: class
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
