base: scan2cad_eon_votenet
name: custom_eon_votenet
description: EON-VoteNet (KPConv, C_4) on your own data (`eon prepare custom`), the Scan2CAD full settings; needs only data.root
# Classes, mean box sizes, up axis and units come from <data.root>/dataset.json, written by
# `eon prepare custom` (README "Your own data", docs/custom_data.md); model.num_classes is set to
# the number of classes there. Everything else is scan2cad_eon_votenet's (the authors' recipe).
# Scans of unknown orientation (not aligned to the walls): add data.augment.rotate_degrees=45 (one
# cell of C_4; docs/results.md "mAP against the room's yaw" measures why).
data:
  dataset: custom
  root: data/custom   # the --out folder of `eon prepare custom`
