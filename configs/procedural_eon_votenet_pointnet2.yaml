base: procedural_eon_votenet
name: procedural_eon_votenet_pointnet2
description: EON-VoteNet with VoteNet's original PointNet++ backbone on procedural rooms, CPU-sized
model: {backbone: pointnet2}
