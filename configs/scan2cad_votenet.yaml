base: scan2cad_eon_votenet
name: scan2cad_votenet
description: VoteNet (KPConv backbone) on ScanNetV2 + Scan2CAD, full settings (paper Table 1 baseline)
model: {detector: votenet, num_rotations: 1}
