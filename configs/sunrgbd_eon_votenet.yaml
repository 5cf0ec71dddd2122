base: scan2cad_eon_votenet
name: sunrgbd_eon_votenet
description: EON-VoteNet (KPConv, C_4) on SUN RGB-D (VoteNet's preprocessed layout), full settings (paper Table 2)
data:
  dataset: sunrgbd
  root: data/sunrgbd   # VoteNet's sunrgbd_pc_bbox_votes_50k_v1_{train,val}
  num_points: 20000
  augment: {flip: true, rotate_degrees: 30.0, scale: [0.85, 1.15]}
