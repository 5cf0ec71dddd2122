base: procedural_eon_votenet
name: procedural_eon_votenet_yaw45
description: "EON-VoteNet for scans of unknown orientation: rooms turned by a uniform +-45 degrees in training (one cell of C_4; the quarter turns are exact)"
data:
  augment: {rotate_degrees: 45.0}
