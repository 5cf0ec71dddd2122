base: procedural_votenet
name: demo_votenet
description: "`eon demo`: VoteNet (KPConv, plain) at the same budget as demo_eon_votenet"
# 4 epochs (120 steps of batch 8): what fits `make demo`'s 10 minutes on 2 cores with both trained
# at once (measured: EON-VoteNet ~4.4 s/step, VoteNet ~2.2 s/step, one thread each, 256 proposals)
train: {epochs: 4, lr_decay_epochs: [3], bn_momentum_step: 2}
