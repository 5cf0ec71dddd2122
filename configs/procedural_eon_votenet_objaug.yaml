base: procedural_eon_votenet
name: procedural_eon_votenet_objaug
description: "Ablation ObjAug: EON-VoteNet trained with object-rotation augmentation (each object turned about its own axis)"
data: {augment: {object_rotation_degrees: 180.0}}
