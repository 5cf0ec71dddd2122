name: procedural_eon_votenet
description: EON-VoteNet (KPConv, C_4) on procedural rooms, CPU-sized (the procedural counterpart of scan2cad_eon_votenet)
data:
  dataset: procedural
  num_points: 4096
  max_objects: 32
  procedural: {num_train_scenes: 240, num_val_scenes: 40, cache: true}
  augment: {flip: true, flip_y: true, rotate_degrees: 5.0}
  eval_splits: [val, unusual]
model:
  detector: eon_votenet
  backbone: kpconv
  num_rotations: 4
  num_proposals: 256
  kpconv:
    npoints: [1024, 512, 256, 64]
    radii: [0.2, 0.4, 0.8, 1.6]
    nsamples: [16, 16, 16, 12]
    channels: [16, 32, 32, 64]
    fp_channels: 32
    num_seeds: 512
  aggregation_channels: [64, 64, 64]
  seed_head_channels: [32, 32]
train:
  epochs: 6
  batch_size: 8
  lr: 0.002
  lr_decay_epochs: [5]
  bn_momentum_step: 2
  log_every: 5
eval:
  batch_size: 8
