base: procedural_votenet
name: demo_votenet
description: "`eon demo`: VoteNet (KPConv, plain) at the same budget as demo_eon_votenet"
train: {epochs: 10, lr_decay_epochs: [8], bn_momentum_step: 3}
