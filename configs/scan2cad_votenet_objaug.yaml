base: scan2cad_votenet
name: scan2cad_votenet_objaug
description: "Ablation ObjAug: VoteNet trained with object-rotation augmentation (each object turned about its own axis)"
data: {augment: {object_rotation_degrees: 180.0}}
