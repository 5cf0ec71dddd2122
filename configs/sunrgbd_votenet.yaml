base: sunrgbd_eon_votenet
name: sunrgbd_votenet
description: VoteNet (KPConv backbone) on SUN RGB-D, full settings (paper Table 2 baseline)
model: {detector: votenet, num_rotations: 1}
