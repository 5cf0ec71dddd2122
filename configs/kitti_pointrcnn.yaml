name: kitti_pointrcnn
description: PointRCNN (plain PointNet++, OpenPCDet v0.3 settings) on KITTI, the baseline of the paper's KITTI table
data:
  dataset: kitti
  root: data/kitti            # KITTI object: training/{velodyne,label_2,calib}
  num_points: 16384
  max_objects: 64
  augment: {flip: true, rotate_degrees: 45.0, scale: [0.95, 1.05]}
  eval_splits: [val]
model:
  detector: pointrcnn
  num_rotations: 1
  num_classes: 3              # Car, Pedestrian, Cyclist
  input_features: 1
  pointnet2:                  # OpenPCDet's PointRCNN backbone: two scales per SA layer, FP back to every point
    npoints: [4096, 1024, 256, 64]
    radii: [[0.1, 0.5], [0.5, 1.0], [1.0, 2.0], [2.0, 4.0]]
    nsamples: [[16, 32], [16, 32], [16, 32], [16, 32]]
    sa_channels: [[[16, 16, 32], [32, 32, 64]], [[64, 64, 128], [64, 96, 128]],
                  [[128, 196, 256], [128, 196, 256]], [[256, 256, 512], [256, 384, 512]]]
    fp_channels: [[512, 512], [512, 512], [256, 256], [128, 128]]
  loc_scope: 3.0
  loc_bin_size: 0.5
  num_heading_bins: 12
  num_candidates: 9000          # OpenPCDet: NMS_PRE_MAXSIZE 9000 of the 16384 points
  num_rois: 100               # OpenPCDet: NMS_POST_MAXSIZE 100 at test, 512 in training
  num_train_rois: 512
  roi_sampling:               # OpenPCDet's TARGET_CONFIG
    roi_per_scene: 128
    fg_ratio: 0.5
    fg_iou: 0.55
    easy_bg_iou: 0.1
    hard_bg_ratio: 0.8
    by_class: true
  roi_nms_iou: 0.8
  pool_points: 512
  pool_margin: 1.0
  conf_threshold: 0.1
  nms_iou: 0.1
loss: {}
train:
  epochs: 80
  batch_size: 4
  lr: 0.002
  weight_decay: 0.01
  lr_decay_epochs: [50, 70]
  grad_clip_norm: 10.0
  bn_momentum_step: 20
  checkpoint_every: 1000
eval:
  batch_size: 4
  iou_thresholds: [0.7, 0.5]
  every_epochs: 10
