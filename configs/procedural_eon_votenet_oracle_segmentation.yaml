base: procedural_eon_votenet
name: procedural_eon_votenet_oracle_segmentation
description: "Oracle: EON-VoteNet with ground-truth segmentation at training and test"
model: {oracle_segmentation: true}
