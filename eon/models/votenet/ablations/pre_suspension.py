"""PreEON (paper Sec. 5.4, Table 6): equivariance suspended one backbone layer before the seeds.

The equivariant backbone runs up to its second-last FP layer (the "pre" level, e.g. 512 points);
the suspension (the same heads and decomposition as `Suspension`) happens on those points; the
last FP layer then runs PLAIN on the invariant features, with the seed level's skip features
max-pooled over the group. Each seed takes its orientation, orientation logits and foreground
logits/probability from its nearest pre-level point (k-NN, k=1: rotation invariant), so voting,
aggregation and the losses are those of EON-VoteNet.

A KPConv FP layer convolves relative coordinates, which rotate with the scene, so the plain last
layer runs in each seed's object frame: its neighbourhood rotated by g~^-1 (for exact ties, the
outputs of the tied frames averaged), which keeps the seed features invariant. A PointNet++ FP
layer (3-NN interpolation + MLP) reads no coordinates and runs as it is.

Graph: "seeds" = `PreSeedExtraction` (equivariant part), "suspension" = `PreSuspension`
(suspension at the pre level, plain last layer, transfer to the seeds).
"""

from __future__ import annotations

from typing import Literal

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import nn

from eon.geometry.group import rotate_points_by_element
from eon.stages.suspension import OrientationHeads, orientation_weights, suspend
from eon.nn.backbones import KPConvFeaturePropagation
from eon.nn.mlp import batch_norm_channels
from eon.ops import ball_query, gather, knn, three_interpolate


def _out_channels(layer: nn.Module) -> int:
    """Output channels of an SA or FP layer of either backbone."""
    block = getattr(layer, "block", None)  # KPConv layers
    return block.conv.out_channels if block is not None else layer.out_channels


class PreSeedExtraction(TensorDictModuleBase):
    """The equivariant backbone without its last FP layer (the layer is removed from ``backbone``).

    Writes (pre, xyz) [B,M,3], (pre, features_eqv) [B,M,C,G], (pre, index) [B,M] (the level before
    the seeds) and (seed, xyz) [B,S,3], (seed, index) [B,S], (seed, features_eqv) [B,S,Cs,G]: the
    encoder's equivariant features at the seed level (the skip input of the last layer).
    """

    def __init__(self, backbone: nn.Module):
        super().__init__()
        if len(backbone.fp_layers) < 1:
            raise ValueError(
                "pre_eon_votenet needs a backbone with at least one FP layer (num_seeds above the deepest level)"
            )
        backbone.fp_layers = backbone.fp_layers[:-1]
        self.backbone = backbone
        num_fp = len(backbone.fp_layers)
        self.seed_level = len(backbone.sa_layers) - 1 - num_fp
        pre_layer = backbone.fp_layers[-1] if num_fp else backbone.sa_layers[-1]
        self.pre_channels = _out_channels(pre_layer)
        self.skip_channels = _out_channels(backbone.sa_layers[self.seed_level - 1])
        self.in_keys = ["points", "point_features"]
        self.out_keys = [("pre", "xyz"), ("pre", "features_eqv"), ("pre", "index"),
                         ("seed", "xyz"), ("seed", "features_eqv"), ("seed", "index")]

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        levels = self.backbone.encode(td["points"], td["point_features"])
        pre = self.backbone.decode(levels)
        seed = levels[self.seed_level]
        td.set(("pre", "xyz"), pre.xyz)
        td.set(("pre", "features_eqv"), pre.features)
        td.set(("pre", "index"), pre.index)
        td.set(("seed", "xyz"), seed.xyz)
        td.set(("seed", "features_eqv"), seed.features)
        td.set(("seed", "index"), seed.index)
        return td


class InvariantPropagation(nn.Module):
    """A plain (num_rotations=1) PointNet++ FP layer on invariant features.

    forward(query_xyz [B,Q,3], known_xyz [B,M,3], known [B,M,C], skip [B,Q,Cs], weights [B,Q,G]
    (unused: the layer reads no coordinates)) -> [B,Q,C'].
    """

    def __init__(self, layer: nn.Module):
        super().__init__()
        self.layer = layer

    def forward(self, query_xyz, known_xyz, known, skip, weights):
        return self.layer(query_xyz, known_xyz, known.unsqueeze(-1), skip.unsqueeze(-1)).squeeze(-1)


class ObjectFramePropagation(nn.Module):
    """A plain (num_rotations=1) KPConv FP layer run in each query point's object frame.

    The conv sees the neighbourhood rotated by g^-1 for every g, its outputs are weighted by the
    orientation weights (one-hot of g~: exactly the plain layer in the frame g~), then the layer's
    BatchNorm and activation. forward as `InvariantPropagation` -> [B,Q,C'].
    """

    def __init__(self, layer: KPConvFeaturePropagation, num_rotations: int):
        super().__init__()
        if layer.block.mix.conv is not None:
            raise ValueError("ObjectFramePropagation needs a plain (num_rotations=1) KPConv FP layer")
        self.layer = layer
        self.num_rotations = num_rotations

    def forward(self, query_xyz, known_xyz, known, skip, weights):
        layer, block = self.layer, self.layer.block
        x = torch.cat([three_interpolate(query_xyz, known_xyz, known), skip], dim=-1)
        neighbor_index, count = ball_query(query_xyz, query_xyz, layer.radius, layer.nsample)
        rel_xyz = gather(query_xyz, neighbor_index) - query_xyz.unsqueeze(2)
        neighbors = gather(x, neighbor_index)
        valid = torch.arange(layer.nsample, device=count.device) < count.unsqueeze(-1)
        out = 0.0
        for g in range(self.num_rotations):
            branch = block.conv(rotate_points_by_element(rel_xyz, -g, self.num_rotations), neighbors, valid)
            out = out + weights[..., g, None] * branch.squeeze(-1)  # [B,Q,C']
        return block.activation(batch_norm_channels(block.norm, out))


def plain_last_layer(layer: nn.Module, num_rotations: int) -> nn.Module:
    """Wrap the last FP layer of a plain backbone for `PreSuspension`."""
    if isinstance(layer, KPConvFeaturePropagation):
        return ObjectFramePropagation(layer, num_rotations)
    return InvariantPropagation(layer)


class PreSuspension(TensorDictModuleBase):
    """Suspension at the pre level, the plain last FP layer, and the transfer to the seeds.

    Reads (pre, xyz), (pre, features_eqv) [B,M,C,G], (seed, xyz), (seed, features_eqv) [B,S,Cs,G].
    Writes the keys of `Suspension` for the seeds (foreground_logits [B,S], orientation_logits
    [B,S,G], orientation [B,S], orientation_weights [B,S,G], foreground_prob [B,S], features
    [B,S,C'] invariant) and (pre, features) [B,M,C], the invariant pre-level features.
    """

    def __init__(
        self,
        pre_channels: int,
        last_layer: nn.Module,
        num_rotations: int,
        mode: Literal["soft", "hard"] = "soft",
        hidden: tuple[int, ...] = (64, 64, 64),
    ):
        super().__init__()
        if mode not in ("soft", "hard"):
            raise ValueError(f"suspension mode must be 'soft' or 'hard', got {mode!r}")
        self.heads = OrientationHeads(pre_channels, hidden)
        self.last_layer = last_layer
        self.num_rotations = num_rotations
        self.mode = mode
        self.in_keys = [("pre", "xyz"), ("pre", "features_eqv"), ("seed", "xyz"), ("seed", "features_eqv")]
        self.out_keys = [("seed", k) for k in ("foreground_logits", "orientation_logits", "orientation",
                                               "orientation_weights", "foreground_prob", "features")]
        self.out_keys.append(("pre", "features"))

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        pre_xyz, pre_eqv = td["pre", "xyz"], td["pre", "features_eqv"]
        seed_xyz, seed_eqv = td["seed", "xyz"], td["seed", "features_eqv"]
        if pre_eqv.shape[-1] != self.num_rotations:
            raise ValueError(f"suspension expects {self.num_rotations} group elements, features have {pre_eqv.shape[-1]}")
        foreground_logits, orientation_logits = self.heads(pre_eqv)
        weights = orientation_weights(orientation_logits.detach())
        prob = torch.sigmoid(foreground_logits)
        if self.mode == "hard":
            prob = (prob > 0.5).to(prob.dtype)
        pre_features = suspend(pre_eqv, weights, prob)

        nearest = knn(pre_xyz, seed_xyz, 1)[1][..., 0]  # [B,S]
        seed_weights = gather(weights, nearest)
        features = self.last_layer(seed_xyz, pre_xyz, pre_features, seed_eqv.amax(dim=-1), seed_weights)
        td.set(("seed", "foreground_logits"), gather(foreground_logits, nearest))
        td.set(("seed", "orientation_logits"), gather(orientation_logits, nearest))
        td.set(("seed", "orientation"), seed_weights.argmax(dim=-1))
        td.set(("seed", "orientation_weights"), seed_weights)
        td.set(("seed", "foreground_prob"), gather(prob, nearest))
        td.set(("seed", "features"), features)
        td.set(("pre", "features"), pre_features)
        return td
