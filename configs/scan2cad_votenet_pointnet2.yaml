base: scan2cad_votenet
name: scan2cad_votenet_pointnet2
description: VoteNet with VoteNet's original PointNet++ backbone on ScanNetV2 + Scan2CAD
model: {backbone: pointnet2}
