base: scan2cad_eon_votenet
name: scan2cad_pre_eon_votenet
description: "Ablation PreEON: suspension one backbone layer earlier (paper Table 5)"
model: {detector: pre_eon_votenet}
