base: scan2cad_eon_group_free
name: scan2cad_group_free
description: Group-Free-3D (Liu et al., PointNet++, 6 decoder layers, absolute position embeddings) on ScanNetV2 + Scan2CAD, the authors' settings (paper Table 1 baseline)
model: {detector: group_free, num_rotations: 1, position: absolute}
