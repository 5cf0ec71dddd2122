name: scan2cad_eon_group_free
description: EON-Liu et al. (Group-Free-3D with EON, PointNet++ over C_4, 6 decoder layers) on ScanNetV2 + Scan2CAD, the authors' settings (paper Table 1)
data:
  dataset: scannet_scan2cad
  root: data/scannet_scan2cad   # written by `eon prepare scannet`
  num_points: 50000             # the authors' Group-Free-3D input
  max_objects: 64
  augment: {flip: true, flip_y: true, rotate_degrees: 5.0}
  eval_splits: [val]
model:
  detector: eon_group_free
  num_rotations: 4
  num_classes: 10
  num_heading_bins: 12          # oriented Scan2CAD boxes (the authors' ScanNet model is axis-aligned, 1 bin)
  num_queries: 256
  num_layers: 6
  num_heads: 8
  ffn_channels: 2048
  dropout: 0.1
  position: relative
  conf_threshold: 0.0           # the authors' evaluation keeps every box after NMS
train:
  # the authors' recipe: AdamW 0.006, decoder 0.0006, wd 5e-4, 400 epochs, x0.1 at 280 and 340,
  # gradient clip 0.1 (their batch: 8 scenes on each of 4 GPUs)
  optimizer: adamw
  lr: 0.006
  decoder_lr_scale: 0.1
  weight_decay: 0.0005
  grad_clip_norm: 0.1
  epochs: 400
  batch_size: 8
  lr_decay_epochs: [280, 340]
  bn_momentum_init: 0.1         # the authors' constant batch-norm momentum 0.1
  bn_momentum_decay: 1.0
  bn_momentum_step: 400
  checkpoint_every: 1000
eval:
  every_epochs: 10
