# VoteNet on single-view procedural rooms: the baseline of procedural_single_eon_votenet (see there).
base: procedural_single_eon_votenet
name: procedural_single_votenet
description: VoteNet (KPConv backbone) on single-view procedural rooms (the SUN RGB-D-like counterpart of procedural_votenet), CPU-sized
model: {detector: votenet, num_rotations: 1}
