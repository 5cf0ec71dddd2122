name: procedural_eon_votenet
description: EON-VoteNet (KPConv, C_4) on procedural rooms, CPU-sized (the procedural counterpart of scan2cad_eon_votenet)
data:
  dataset: procedural
  num_points: 8000
  max_objects: 32
  procedural: {num_train_scenes: 400, num_val_scenes: 50}
  eval_splits: [val, unusual]
model:
  detector: eon_votenet
  backbone: kpconv
  num_rotations: 4
  num_proposals: 64
  kpconv:
    npoints: [1024, 512, 256, 128]
    radii: [0.2, 0.4, 0.8, 1.2]
    nsamples: [32, 16, 16, 12]
    channels: [32, 32, 64, 64]
    fp_channels: 64
    num_seeds: 512
train:
  epochs: 20
  batch_size: 8
  lr_decay_epochs: [12, 16]
  bn_momentum_step: 5
  log_every: 10
