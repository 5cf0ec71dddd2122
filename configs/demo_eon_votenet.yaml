base: procedural_eon_votenet
name: demo_eon_votenet
description: "`eon demo`: EON-VoteNet (KPConv, C_4) on procedural rooms at a few-minute CPU budget"
# Chosen by measurement (eon train with these settings, one thread, seed 0; val mAP@0.25):
# - 3072 points per room (seeds 384, FPS [768, 384, 192, 48]) learn as fast per step as 4096 and
#   cost ~3/4: 11.2 / 21.3 / 26.7 / 33.3 at steps 120 / 180 / 240 / 300 (4096 points, 720-step
#   study: 10.4 / - / 29.5 / - at 120 / 240, mean of two seeds).
# - constant learning rate: a decay at 3/4 of a short run stops the fastest part of the learning
#   (240 steps with x0.1 at step 180: 19.9 against 26.7-29.5 without).
# - 11 epochs = 330 steps of batch 8, both models in turn with both cores. At 300 steps the
#   fresh-clone demo gave 29.4 and 27.1 (seeds 0, 1; target 30); with the faster batch norm (a
#   step 1.12 -> 0.9-1.0 s on 2 threads) 360 steps gave 36.6 (VoteNet 23.9) but took 615 s; 330
#   steps and the rooms generated once for both models (data.procedural.cache_dir) fit 10 minutes.
# - issue 25: with the memory reuse and the matmul group convolution a step takes ~0.44 s
#   (EON-VoteNet) and ~0.20 s (VoteNet) on 2 threads, so 20 epochs = 600 steps fit the same 10
#   minutes; 120 validation rooms (and 120 unusual ones) instead of 40, so a re-draw of the rooms
#   moves the demo's mAP by less than a point (40 rooms: 2-3 points).
# - lr 0.004 (300 steps, seed 0): 31.4 against 29.4; one run, within the seed spread: not taken.
data:
  num_points: 3072
  procedural: {num_val_scenes: 120}
model:
  kpconv: {npoints: [768, 384, 192, 48], num_seeds: 384}
train: {epochs: 20, lr_decay_epochs: [], bn_momentum_step: 8}
