base: scan2cad_eon_votenet
name: scan2cad_eon_votenet_oracle_orientation
description: "Oracle: EON-VoteNet with ground-truth orientation at training and test"
model: {oracle_orientation: true}
