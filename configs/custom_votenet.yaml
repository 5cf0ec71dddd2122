base: custom_eon_votenet
name: custom_votenet
description: VoteNet (KPConv backbone) on your own data (`eon prepare custom`), the Scan2CAD full settings; needs only data.root
model: {detector: votenet, num_rotations: 1}
