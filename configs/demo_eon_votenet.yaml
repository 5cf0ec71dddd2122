base: procedural_eon_votenet
name: demo_eon_votenet
description: "`eon demo`: EON-VoteNet (KPConv, C_4) on procedural rooms at a few-minute CPU budget"
train: {epochs: 10, lr_decay_epochs: [8], bn_momentum_step: 3}
