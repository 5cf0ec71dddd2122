base: procedural_eon_votenet
name: procedural_eon_votenet_n1
description: "Ablation: EON-VoteNet with 1 rotation bins (C_1; paper's number-of-bins study)"
model: {num_rotations: 1}
