name: procedural_eon_votenet
description: EON-VoteNet (KPConv, C_4) on procedural rooms, CPU-sized (the procedural counterpart of scan2cad_eon_votenet)
data:
  dataset: procedural
  num_points: 4096
  max_objects: 32
  procedural: {num_train_scenes: 240, num_val_scenes: 40, cache: true}
  # rooms aligned to the axes up to 5 degrees, as ScanNet scans are. For scans of unknown
  # orientation train with rotate_degrees: 45 (procedural_eon_votenet_yaw45: one cell of C_4, the
  # quarter turns are exact): docs/results.md "mAP against the room's yaw" (bench/room_yaw.py)
  # measured val mAP@0.25 80.3 averaged over the room's yaw against 66.7 with this setting, 73.6
  # at the worst yaw against 41.4, for 4.0 points less on aligned rooms (83.5 against 87.5);
  # or N = 8 bins (procedural_eon_votenet_n8, twice the step): 81.2 averaged, 74.6 worst, 85.0 aligned
  augment: {flip: true, flip_y: true, rotate_degrees: 5.0}
  eval_splits: [val, unusual]
model:
  detector: eon_votenet
  backbone: kpconv
  num_rotations: 4
  # 256 (VoteNet's default) not 64: with 64 FPS centres over mostly-background votes few objects
  # get a proposal. Measured: VoteNet overfitting 2 rooms for 150 steps reaches mAP@0.25 0.60 with
  # 256 vs 0.075 with 64 (tests/detectors/test_learning_health.py); at 720 steps on 240 rooms
  # 36.7 vs 8.6 (issue 11's measurement, random-yaw rooms)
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
  # 66 epochs = 1980 steps: learning is still climbing at 2000 steps (issue 11: VoteNet 36.7 at 720
  # steps, 63.6 at 1980 with this schedule); the 6 epochs shipped before stopped at 180 steps.
  # The LR/BN steps are the 6-epoch schedule's scaled by 11, as bench/study.py scales them
  epochs: 66
  batch_size: 8
  lr: 0.002
  lr_decay_epochs: [55]
  bn_momentum_step: 22
  log_every: 5
eval:
  batch_size: 8
