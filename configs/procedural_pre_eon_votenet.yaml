base: procedural_eon_votenet
name: procedural_pre_eon_votenet
description: "Ablation PreEON: suspension one backbone layer earlier (paper Table 5)"
model: {detector: pre_eon_votenet}
