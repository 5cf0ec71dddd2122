base: procedural_eon_votenet
name: procedural_eon_votenet_n2
description: "Ablation: EON-VoteNet with 2 rotation bins (C_2; paper's number-of-bins study)"
model: {num_rotations: 2}
