base: scan2cad_eon_votenet
name: scan2cad_eon_votenet_pointnet2
description: EON-VoteNet with VoteNet's original PointNet++ backbone on ScanNetV2 + Scan2CAD
model: {backbone: pointnet2}
