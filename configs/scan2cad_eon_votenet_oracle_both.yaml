base: scan2cad_eon_votenet
name: scan2cad_eon_votenet_oracle_both
description: "Oracle: EON-VoteNet with ground-truth orientation and segmentation at training and test"
model: {oracle_orientation: true, oracle_segmentation: true}
