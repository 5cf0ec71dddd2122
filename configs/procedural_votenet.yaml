base: procedural_eon_votenet
name: procedural_votenet
description: VoteNet (KPConv backbone) on procedural rooms, CPU-sized
model: {detector: votenet, num_rotations: 1}
