base: procedural_eon_votenet
name: demo_eon_votenet
description: "`eon demo`: EON-VoteNet (KPConv, C_4) on procedural rooms at a few-minute CPU budget"
# 6 epochs (180 steps of batch 8), the two models trained one after the other with both cores, to
# stay within 10 minutes on 2 cores (measured at 240 steps: VoteNet's run 260 s, EON-VoteNet's 450 s,
# 0.6 and 1.5 s/step; the demo took 748 s in all). Neither model reaches the demo's target here
train: {epochs: 6, lr_decay_epochs: [5], bn_momentum_step: 2}
