"""Parameter counts of the VoteNet family and Liu et al. (Group-Free-3D, L6 O256) with their EON
variants at the paper's settings, beside the paper's numbers.

Settings: 10 classes (Scan2CAD), 12 heading bins, 256 proposals, height as the input feature,
full-size backbones (KPConv: the authors' EON-VoteNet table; PointNet++: VoteNet's original).
The paper (table "time_and_param") reports 0.96M for VoteNet and 1.10M for EON-VoteNet; it does
not say which backbone its VoteNet row uses (VoteNet's own is PointNet++), so 0.96M is printed
beside both plain rows.

Usage: python bench/params.py
"""

from __future__ import annotations

import torch

from eon.data.classes import PROCEDURAL_MEAN_SIZES
from eon.models.votenet.config import VoteNetConfig
from eon.models.votenet.graph import build_votenet
from eon.models.group_free.config import GroupFreeConfig
from eon.models.group_free.graph import build_group_free
from eon.nn import count_parameters

PAPER = {("votenet", "kpconv"): "0.96M", ("votenet", "pointnet2"): "0.96M", ("eon_votenet", "kpconv"): "1.10M"}
DETECTORS = ("votenet", "eon_votenet", "ion_votenet", "pre_eon_votenet", "full_eon_votenet", "votenet_nocs")


def main() -> None:
    print(f"{'detector':<18} {'backbone':<10} {'parameters':>12} {'backbone':>10} {'paper':>7}")
    for backbone in ("kpconv", "pointnet2"):
        for detector in DETECTORS:
            n = 1 if detector in ("votenet", "votenet_nocs") else 4
            config = VoteNetConfig(detector=detector, backbone=backbone, num_rotations=n, num_classes=10,
                                    num_heading_bins=12, num_proposals=256)
            torch.manual_seed(0)
            model = build_votenet(config, PROCEDURAL_MEAN_SIZES)
            total = count_parameters(model)
            seeds = count_parameters(model["seeds"])
            paper = PAPER.get((detector, backbone), "")
            print(f"{detector:<18} {backbone:<10} {total / 1e6:>11.3f}M {seeds / 1e6:>9.3f}M {paper:>7}")
    for detector in ("group_free", "eon_group_free"):  # Liu et al. / EON-Liu et al. at the authors' L6 O256
        n = 1 if detector == "group_free" else 4
        torch.manual_seed(0)
        model = build_group_free(GroupFreeConfig(detector=detector, num_rotations=n), PROCEDURAL_MEAN_SIZES)
        total, seeds = count_parameters(model), count_parameters(model["seeds"])
        print(f"{detector:<18} {'pointnet2':<10} {total / 1e6:>11.3f}M {seeds / 1e6:>9.3f}M {'':>7}")


if __name__ == "__main__":
    main()
