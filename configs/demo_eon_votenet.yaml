base: procedural_eon_votenet
name: demo_eon_votenet
description: "`eon demo`: EON-VoteNet (KPConv, C_4) on procedural rooms at a few-minute CPU budget"
# 4 epochs (120 steps of batch 8): about 10 minutes of training on 2 cores with both trained at
# once (measured: EON-VoteNet ~4.4 s/step, VoteNet ~2.2 s/step, one thread each, 256 proposals;
# the whole demo took 586 s after the install)
train: {epochs: 4, lr_decay_epochs: [3], bn_momentum_step: 2}
