base: scan2cad_eon_votenet
name: scan2cad_ion_votenet
description: "Ablation ION: equivariant seeds max-pooled to invariants, no suspension (paper Table 4)"
model: {detector: ion_votenet}
