base: scan2cad_eon_votenet
name: scan2cad_full_eon_votenet
description: "Ablation FullEON: equivariant through aggregation, decomposed at the proposal (paper Table 5)"
model: {detector: full_eon_votenet}
