base: procedural_votenet
name: demo_votenet
description: "`eon demo`: VoteNet (KPConv, plain) at the same budget as demo_eon_votenet"
