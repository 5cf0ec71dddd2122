base: procedural_votenet
name: procedural_votenet_pointnet2
description: VoteNet with VoteNet's original PointNet++ backbone on procedural rooms, CPU-sized
model: {backbone: pointnet2}
