"""Seed extraction: a backbone (plain or C_N-equivariant) from the input cloud to seed features."""

from __future__ import annotations

from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import nn


class SeedExtraction(TensorDictModuleBase):
    """Runs ``backbone(points [B,P,3], point_features [B,P,F])`` and writes the seeds.

    Writes (seed, xyz) [B,S,3] scene frame, (seed, features_eqv) [B,S,C,G] (plain backbone:
    G = 1), (seed, index) [B,S] long indices into ``points``.
    """

    def __init__(self, backbone: nn.Module):
        super().__init__()
        self.backbone = backbone
        self.in_keys = ["points", "point_features"]
        self.out_keys = [("seed", "xyz"), ("seed", "features_eqv"), ("seed", "index")]

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        xyz, features, index = self.backbone(td["points"], td["point_features"])
        td.set(("seed", "xyz"), xyz)
        td.set(("seed", "features_eqv"), features)
        td.set(("seed", "index"), index)
        return td
