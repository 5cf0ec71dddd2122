base: procedural_eon_votenet
name: demo_eon_votenet
description: "`eon demo`: EON-VoteNet (KPConv, C_4) on procedural rooms at a few-minute CPU budget"
# Chosen by measurement (eon train with these settings, one thread, seed 0; val mAP@0.25):
# - 3072 points per room (seeds 384, FPS [768, 384, 192, 48]) learn as fast per step as 4096 and
#   cost ~3/4: 11.2 / 21.3 / 26.7 / 33.3 at steps 120 / 180 / 240 / 300 (4096 points, 720-step
#   study: 10.4 / - / 29.5 / - at 120 / 240, mean of two seeds).
# - constant learning rate: a decay at 3/4 of a short run stops the fastest part of the learning
#   (240 steps with x0.1 at step 180: 19.9 against 26.7-29.5 without).
# - 10 epochs = 300 steps of batch 8; both models in turn with both cores, to stay within 10
#   minutes on 2 cores after install.
data:
  num_points: 3072
model:
  kpconv: {npoints: [768, 384, 192, 48], num_seeds: 384}
train: {epochs: 10, lr_decay_epochs: [], bn_momentum_step: 8}
