base: procedural_eon_group_free
name: procedural_group_free
description: Group-Free-3D (Liu et al., plain PointNet++, absolute position embeddings) on procedural rooms, CPU-sized
model: {detector: group_free, num_rotations: 1, position: absolute}
