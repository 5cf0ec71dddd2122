base: procedural_eon_votenet
name: procedural_full_eon_votenet
description: "Ablation FullEON: equivariant through aggregation, decomposed at the proposal (paper Table 5)"
model: {detector: full_eon_votenet}
