base: procedural_eon_votenet
name: demo_eon_votenet
description: "`eon demo`: EON-VoteNet (KPConv, C_4) on procedural rooms at a few-minute CPU budget"
# Chosen by measurement (eon train with these settings, one thread, seed 0; val mAP@0.25):
# - 3072 points per room (seeds 384, FPS [768, 384, 192, 48]) learn as fast per step as 4096 and
#   cost ~3/4: 11.2 / 21.3 / 26.7 / 33.3 at steps 120 / 180 / 240 / 300 (4096 points, 720-step
#   study: 10.4 / - / 29.5 / - at 120 / 240, mean of two seeds).
# - constant learning rate: a decay at 3/4 of a short run stops the fastest part of the learning
#   (240 steps with x0.1 at step 180: 19.9 against 26.7-29.5 without).
# - 12 epochs = 360 steps of batch 8, both models in turn with both cores: at 300 steps the
#   fresh-clone demo gave 29.4 and 27.1 (seeds 0, 1; target 30), and with the faster batch norm and
#   NMS (a step 1.12 -> 0.88 s on 2 threads, the final evaluation 80 -> 22 s) 360 steps fit the 10
#   minutes that 300 took before (the 720-step study is at 45.9 at step 360).
# - lr 0.004 (300 steps, seed 0): 31.4 against 29.4; one run, within the seed spread: not taken.
data:
  num_points: 3072
model:
  kpconv: {npoints: [768, 384, 192, 48], num_seeds: 384}
train: {epochs: 12, lr_decay_epochs: [], bn_momentum_step: 8}
