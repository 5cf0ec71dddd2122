base: procedural_votenet
name: demo_votenet
description: "`eon demo`: VoteNet (KPConv, plain) at the same budget as demo_eon_votenet"
# 4 epochs (120 steps of batch 8): about 10 minutes of training on 2 cores with both trained at
# once (measured: EON-VoteNet ~4.4 s/step, VoteNet ~2.2 s/step, one thread each, 256 proposals;
# the whole demo took 586 s after the install)
train: {epochs: 4, lr_decay_epochs: [3], bn_momentum_step: 2}
