name: procedural_eon_group_free
description: EON-Liu et al. (Group-Free-3D with EON, PointNet++ over C_4) on procedural rooms, CPU-sized (the procedural counterpart of scan2cad_eon_group_free)
data:
  dataset: procedural
  num_points: 4096
  max_objects: 32
  procedural: {num_train_scenes: 240, num_val_scenes: 40, cache: true}
  augment: {flip: true, flip_y: true, rotate_degrees: 5.0}
  eval_splits: [val, unusual]
model:
  detector: eon_group_free
  num_rotations: 4
  # procedural_eon_votenet_pointnet2's widths, scaled down for 4096 points: 512 seeds of 64 channels
  pointnet2:
    npoints: [1024, 512, 256, 64]
    radii: [0.2, 0.4, 0.8, 1.6]
    nsamples: [16, 16, 16, 12]
    sa_channels: [[16, 16, 32], [32, 32, 64], [32, 32, 64], [64, 64, 64]]
    fp_channels: [[64, 64], [64, 64]]
  seed_head_channels: [32, 32]
  num_queries: 128
  num_layers: 2
  num_heads: 4
  ffn_channels: 128
  dropout: 0.1
  position: relative
  position_hidden: 16
train:
  # the procedural VoteNet comparison's budget (66 epochs x 30 steps) with the authors' optimiser
  optimizer: adamw
  lr: 0.002
  decoder_lr_scale: 0.1
  weight_decay: 0.0005
  grad_clip_norm: 0.1
  epochs: 66
  batch_size: 8
  lr_decay_epochs: [55]
  bn_momentum_step: 22
  log_every: 5
eval:
  batch_size: 8
