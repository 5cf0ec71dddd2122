"""Rotation equivariance suspension (paper Sec. 4.2, eq. 2): equivariant seed features to an
orientation hypothesis g~ and an invariant object-frame feature.

For a seed with equivariant feature f [C,G]:
    g~    = argmax_g H(f(g))                      (orientation head, shared over branches)
    f_inv = f(g~)           if foreground          (the feature seen in the object's own frame)
            max_g f(g)      otherwise              (background: no frame, pool the orbit)
The authors blend the two cases by the predicted foreground probability p (``mode="soft"``,
differentiable, the default): f_inv = p * f(g~) + (1 - p) * max_g f(g). ``mode="hard"`` uses p > 0.5.
Rotating the scene by g_m rolls f by m, so g~ -> g~ + m and f_inv is unchanged.

Exact ties. A seed whose neighbourhood gives every branch the same feature (e.g. no neighbour
inside any kernel point's influence) scores all orientations equally; a first-index arg-max would
then not rotate with the scene. Such a seed's orientation is the uniform distribution over its
tied maxima: ``(seed, orientation_weights)`` [B,S,G] is one-hot for a unique maximum and uniform
over exact ties, and the object-frame feature and the votes average over it. The set of exact
maxima rolls with the scene, so the contract holds for every seed.
"""

from __future__ import annotations

from typing import Literal

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import Tensor, nn

from eon.data.labels import point_labels
from eon.nn.mlp import SharedMLP


class OrientationHeads(nn.Module):
    """Foreground and orientation heads on equivariant seed features.

    forward(features_eqv [B,S,C,G]) -> (foreground_logits [B,S], orientation_logits [B,S,G]).
    The orientation head scores every branch with the same MLP (so its logits roll with the
    group axis); the foreground head reads the group max-pool (so it is invariant).
    """

    def __init__(self, in_channels: int, hidden: tuple[int, ...] = (64, 64, 64)):
        super().__init__()
        self.orientation = nn.Sequential(SharedMLP((in_channels, *hidden)), nn.Linear(hidden[-1], 1))
        self.foreground = nn.Sequential(SharedMLP((in_channels, *hidden)), nn.Linear(hidden[-1], 1))

    def forward(self, features_eqv: Tensor) -> tuple[Tensor, Tensor]:
        per_branch = features_eqv.transpose(-1, -2)  # [B,S,G,C]
        orientation_logits = self.orientation(per_branch).squeeze(-1)
        foreground_logits = self.foreground(features_eqv.amax(dim=-1)).squeeze(-1)
        return foreground_logits, orientation_logits


def orientation_weights(logits: Tensor) -> Tensor:
    """[...,G]: one-hot of the arg-max, uniform over exactly tied maxima (see module doc)."""
    is_max = (logits == logits.amax(dim=-1, keepdim=True)).to(logits.dtype)
    return is_max / is_max.sum(dim=-1, keepdim=True)


def suspend(features_eqv: Tensor, weights: Tensor, foreground_prob: Tensor) -> Tensor:
    """Object-frame invariant features [B,S,C] from features_eqv [B,S,C,G], orientation weights
    [B,S,G] (one-hot of g~, see `orientation_weights`) and foreground probability [B,S] in [0,1]
    (1/0 for the hard rule)."""
    object_frame = (features_eqv * weights.unsqueeze(-2)).sum(dim=-1)
    pooled = features_eqv.amax(dim=-1)
    p = foreground_prob.unsqueeze(-1).to(features_eqv.dtype)
    # == p * object_frame + (1 - p) * pooled, written so that a single branch (N = 1, where both
    # terms are the same feature) returns that feature bitwise
    return pooled + p * (object_frame - pooled)


class Suspension(TensorDictModuleBase):
    """EON's suspension stage.

    Reads (seed, features_eqv) [B,S,C,G]; with an oracle also (seed, xyz), (seed, index),
    ``instance`` and (gt, ...). Writes (seed, foreground_logits) [B,S],
    (seed, orientation_logits) [B,S,G], (seed, orientation) long [B,S], (seed, foreground_prob)
    [B,S] (the probability used by the decomposition), (seed, orientation_weights) [B,S,G] and
    (seed, features) [B,S,C] invariant. (seed, orientation) is the arg-max of the weights, for
    reading; the graph uses the weights.

    Oracles (paper's ablation): ``oracle_orientation`` replaces g~ of foreground seeds by the bin
    of their ground-truth box yaw; ``oracle_segmentation`` replaces p by the ground-truth
    foreground indicator. Both read ground truth, at training and at test time.
    """

    def __init__(
        self,
        in_channels: int,
        num_rotations: int,
        mode: Literal["soft", "hard"] = "soft",
        oracle_orientation: bool = False,
        oracle_segmentation: bool = False,
        hidden: tuple[int, ...] = (64, 64, 64),
    ):
        super().__init__()
        if mode not in ("soft", "hard"):
            raise ValueError(f"suspension mode must be 'soft' or 'hard', got {mode!r}")
        self.heads = OrientationHeads(in_channels, hidden)
        self.num_rotations = num_rotations
        self.mode = mode
        self.oracle_orientation = oracle_orientation
        self.oracle_segmentation = oracle_segmentation
        self.in_keys = [("seed", "features_eqv")]
        if oracle_orientation or oracle_segmentation:
            self.in_keys += [("seed", "xyz"), ("seed", "index"), "instance", ("gt", "boxes"), ("gt", "labels"), ("gt", "symmetry")]
        self.out_keys = [
            ("seed", "foreground_logits"),
            ("seed", "orientation_logits"),
            ("seed", "orientation"),
            ("seed", "orientation_weights"),
            ("seed", "foreground_prob"),
            ("seed", "features"),
        ]

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        features_eqv = td["seed", "features_eqv"]
        if features_eqv.shape[-1] != self.num_rotations:
            raise ValueError(
                f"suspension expects {self.num_rotations} group elements, seed features have {features_eqv.shape[-1]}"
            )
        foreground_logits, orientation_logits = self.heads(features_eqv)
        weights = orientation_weights(orientation_logits.detach())
        prob = torch.sigmoid(foreground_logits)
        if self.mode == "hard":
            prob = (prob > 0.5).to(prob.dtype)
        if self.oracle_orientation or self.oracle_segmentation:
            labels = seed_labels(td, self.num_rotations)
            if self.oracle_orientation:
                truth = torch.nn.functional.one_hot(labels["orientation_bin"].clamp_min(0), self.num_rotations)
                weights = torch.where(labels["foreground"].unsqueeze(-1), truth.to(weights.dtype), weights)
            if self.oracle_segmentation:
                prob = labels["foreground"].to(prob.dtype)
        td.set(("seed", "foreground_logits"), foreground_logits)
        td.set(("seed", "orientation_logits"), orientation_logits)
        td.set(("seed", "orientation"), weights.argmax(dim=-1))
        td.set(("seed", "orientation_weights"), weights)
        td.set(("seed", "foreground_prob"), prob)
        td.set(("seed", "features"), suspend(features_eqv, weights, prob))
        return td


class InvariantPooling(TensorDictModuleBase):
    """Max-pool over the group axis for every seed, orientation 0 (no suspension).

    With a plain backbone (G = 1) this is VoteNet's seed stage; with an equivariant backbone it is
    the paper's ION ablation (invariant network: equivariant features reduced to invariants
    without an orientation hypothesis, so the boxes cannot rotate with the objects).
    Writes (seed, orientation) long [B,S] zeros, (seed, orientation_weights) [B,S,G] one-hot at
    element 0, and (seed, features) [B,S,C].
    """

    def __init__(self):
        super().__init__()
        self.in_keys = [("seed", "features_eqv")]
        self.out_keys = [("seed", "orientation"), ("seed", "orientation_weights"), ("seed", "features")]

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        features_eqv = td["seed", "features_eqv"]
        orientation = torch.zeros(features_eqv.shape[:-2], dtype=torch.long, device=features_eqv.device)
        weights = torch.nn.functional.one_hot(orientation, features_eqv.shape[-1]).to(features_eqv.dtype)
        td.set(("seed", "orientation"), orientation)
        td.set(("seed", "orientation_weights"), weights)
        td.set(("seed", "features"), features_eqv.amax(dim=-1))
        return td


def seed_labels(td: TensorDictBase, num_rotations: int):
    """Per-seed ground-truth labels (eon.data.labels.point_labels gathered at (seed, index))."""
    index = td["seed", "index"]
    instance = torch.gather(td["instance"], 1, index)
    return point_labels(td["seed", "xyz"], instance, td["gt", "boxes"], td["gt", "labels"], td["gt", "symmetry"], num_rotations)
