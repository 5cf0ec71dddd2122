name: scan2cad_eon_votenet
description: EON-VoteNet (KPConv, C_4) on ScanNetV2 + Scan2CAD, the authors' full settings (paper Table 1)
data:
  dataset: scannet_scan2cad
  root: data/scannet_scan2cad   # written by `eon prepare scannet`
  num_points: 40000
  max_objects: 64
  # VoteNet's ScanNet augmentation (scans aligned to the axes); for scans of unknown orientation
  # use rotate_degrees: 45 (one cell of C_4): measured on procedural rooms in docs/results.md
  # "mAP against the room's yaw", see configs/procedural_eon_votenet.yaml
  augment: {flip: true, flip_y: true, rotate_degrees: 5.0}
  eval_splits: [val]
model:
  detector: eon_votenet
  backbone: kpconv
  num_rotations: 4
  num_classes: 10
  num_heading_bins: 12
  num_proposals: 256
train:
  epochs: 180
  batch_size: 8
  lr: 0.001
  lr_decay_epochs: [80, 120, 160]
  bn_momentum_init: 0.5
  bn_momentum_decay: 0.5
  bn_momentum_step: 20
  checkpoint_every: 1000
eval:
  every_epochs: 10
