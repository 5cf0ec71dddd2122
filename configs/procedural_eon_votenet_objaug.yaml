base: procedural_eon_votenet
name: procedural_eon_votenet_objaug
description: "Ablation ObjAug: EON-VoteNet trained with object-rotation augmentation (each object turned by up to 30 degrees about its own axis, as in the paper)"
data: {augment: {object_rotation_degrees: 30.0}}
