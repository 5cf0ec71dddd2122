base: procedural_eon_votenet
name: procedural_ion_votenet
description: "Ablation ION: equivariant seeds max-pooled to invariants, no suspension (paper Table 4)"
model: {detector: ion_votenet}
