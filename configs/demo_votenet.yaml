base: procedural_votenet
name: demo_votenet
description: "`eon demo`: VoteNet (KPConv, plain) at the same budget as demo_eon_votenet"
# The same data, points, schedule and budget as demo_eon_votenet (see there for how they were
# chosen); VoteNet, measured the same way: 6.5 val mAP@0.25 at step 120 (4096 points, 720-step
# study: 5.1 at 120, 15.3 at 240, 23.5 at 360).
data:
  num_points: 3072
  procedural: {num_val_scenes: 120}
model:
  kpconv: {npoints: [768, 384, 192, 48], num_seeds: 384}
train: {epochs: 20, lr_decay_epochs: [], bn_momentum_step: 8}
