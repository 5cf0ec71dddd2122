base: procedural_eon_votenet
name: procedural_eon_votenet_n6
description: "Ablation: EON-VoteNet with 6 rotation bins (C_6; paper's number-of-bins study)"
model: {num_rotations: 6}
