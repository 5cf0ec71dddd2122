base: procedural_votenet
name: procedural_votenet_yaw180
description: "VoteNet for scans of unknown orientation: rooms turned by any yaw (uniform +-180 degrees) in training"
data:
  augment: {rotate_degrees: 180.0}
