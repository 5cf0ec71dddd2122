base: procedural_eon_votenet
name: procedural_eon_votenet_n8
description: "Ablation: EON-VoteNet with 8 rotation bins (C_8; paper's number-of-bins study)"
model: {num_rotations: 8}
