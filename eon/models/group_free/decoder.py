"""Group-Free-3D's proposal head and transformer decoder, boxes predicted in each query's frame.

Stage 0 (`QueryProposal`) predicts a box from every query's own feature; each decoder layer l =
1..L (`GroupFreeDecoder`) refines the query features by attention and predicts again with its own
head. Every stage's box is anchored at the query's seed point p_i (not at the previous centre, as
in the authors' code) and predicted in the query frame R_i (EON: the seed's g~; plain: the scene
frame), then resumed: centre = p_i + R_i d, yaw = yaw_local + angle(R_i) (`eon.stages.resumption`).
The previous stage's resumed box (detached) only feeds the next layer's positional terms.

Keys: stage l's head outputs and resumed boxes under (f"stage{l}", key) (shapes as in
`Proposal` / `Resumption`, R = K queries); the last stage's are also written under
("proposal", key), which post-processing and `eon verify` read.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import Tensor, nn

from eon.geometry.box_coder import BoxCoder
from eon.geometry.group import TWO_PI, group_matrices
from eon.stages.proposal import ProposalHead
from eon.stages.resumption import HEAD_KEYS, RESUMED_KEYS, resume
from eon.nn.transformer import AbsolutePositions, DecoderLayer, PositionKind, RelativePositions

STAGE_KEYS = HEAD_KEYS + RESUMED_KEYS
QUERY_KEYS = [("query", k) for k in ("xyz", "features", "orientation")]


def stage_keys(stage: int) -> list[tuple[str, str]]:
    return [(f"stage{stage}", k) for k in STAGE_KEYS]


class _StagePredictor(nn.Module):
    """Shared by both stages: a head's frame-local prediction resumed into the scene frame."""

    def __init__(self, box_coder: BoxCoder, num_rotations: int):
        super().__init__()
        self.box_coder = box_coder
        self.register_buffer("rotations", group_matrices(num_rotations), persistent=False)

    def predict(self, head: ProposalHead, features: Tensor, td: TensorDictBase) -> dict[str, Tensor]:
        out = head(features)
        out.update(resume(self.box_coder, self.rotations, td["query", "xyz"], td["query", "orientation"], out))
        return out


class QueryProposal(TensorDictModuleBase):
    """Stage 0: reads (query, xyz / features / orientation); writes (stage0, key) for every key
    of `STAGE_KEYS`."""

    def __init__(self, head: ProposalHead, box_coder: BoxCoder, num_rotations: int):
        super().__init__()
        self.head = head
        self.predictor = _StagePredictor(box_coder, num_rotations)
        self.in_keys = list(QUERY_KEYS)
        self.out_keys = stage_keys(0)

    @property
    def box_coder(self) -> BoxCoder:
        return self.predictor.box_coder

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        for key, value in self.predictor.predict(self.head, td["query", "features"], td).items():
            td.set(("stage0", key), value)
        return td


class DecoderTransformer(nn.Module):
    """The decoder's transformer part (the parameters the authors train at the smaller decoder
    learning rate): query/seed projections, L layers and their positional terms."""

    lr_group = "decoder"  # trains at lr * train.decoder_lr_scale (eon.train.trainer.build_optimizer)

    def __init__(self, channels: int, num_layers: int, num_heads: int, ffn_channels: int, dropout: float,
                 position: PositionKind, position_hidden: int):
        super().__init__()
        if position not in ("absolute", "relative"):
            raise ValueError(f"position must be 'absolute' or 'relative', got {position!r}")
        self.position = position
        self.query_projection = nn.Linear(channels, channels)
        self.seed_projection = nn.Linear(channels, channels)
        self.layers = nn.ModuleList(DecoderLayer(channels, num_heads, ffn_channels, dropout) for _ in range(num_layers))
        self.positions = nn.ModuleList(
            AbsolutePositions(channels) if position == "absolute" else RelativePositions(num_heads, position_hidden)
            for _ in range(num_layers)
        )
        for p in self.layers.parameters():  # the authors' xavier init of the decoder
            if p.dim() > 1:
                nn.init.xavier_uniform_(p)

    def layer(self, index: int, queries: Tensor, seeds: Tensor, center: Tensor, size: Tensor, rotation: Tensor,
              angle: Tensor, seed_xyz: Tensor) -> Tensor:
        """Layer ``index`` on queries [B,K,C] and seeds [B,S,C] with the previous stage's box
        (center, size [B,K,3] scene frame), query frames (rotation [B,K,3,3], angle [B,K])."""
        positions = self.positions[index]
        if self.position == "absolute":
            query_pos, seed_pos = positions(center, size, seed_xyz)
            return self.layers[index](queries, seeds, query_pos=query_pos, seed_pos=seed_pos)
        self_bias, cross_bias = positions(center, size, rotation, angle, seed_xyz)
        return self.layers[index](queries, seeds, self_bias=self_bias, cross_bias=cross_bias)


class GroupFreeDecoder(TensorDictModuleBase):
    """Stages 1..L. Reads the queries, (seed, xyz) [B,S,3], (seed, features) [B,S,C] invariant
    and (stage0, center / boxes); writes (stage{l}, key) for l = 1..L and the last stage's
    predictions under ("proposal", key)."""

    def __init__(self, transformer: DecoderTransformer, heads: list[ProposalHead], box_coder: BoxCoder,
                 num_rotations: int):
        super().__init__()
        if len(heads) != len(transformer.layers) or not heads:
            raise ValueError(f"need one head per decoder layer (>= 1), got {len(heads)} for {len(transformer.layers)}")
        self.transformer = transformer
        self.heads = nn.ModuleList(heads)
        self.predictor = _StagePredictor(box_coder, num_rotations)
        self.num_rotations = num_rotations
        self.in_keys = QUERY_KEYS + [("seed", "xyz"), ("seed", "features"), ("stage0", "center"), ("stage0", "boxes")]
        self.out_keys = [key for l in range(1, len(heads) + 1) for key in stage_keys(l)] + [
            ("proposal", k) for k in STAGE_KEYS]

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        t = self.transformer
        queries = t.query_projection(td["query", "features"])
        seeds = t.seed_projection(td["seed", "features"])
        orientation = td["query", "orientation"]
        rotation = self.predictor.rotations.to(queries.dtype)[orientation]
        angle = orientation.to(queries.dtype) * (TWO_PI / self.num_rotations)
        center, size = td["stage0", "center"].detach(), td["stage0", "boxes"][..., 3:6].detach()
        for l, head in enumerate(self.heads, start=1):
            queries = t.layer(l - 1, queries, seeds, center, size, rotation, angle, td["seed", "xyz"])
            out = self.predictor.predict(head, queries, td)
            for key, value in out.items():
                td.set((f"stage{l}", key), value)
            center, size = out["center"].detach(), out["boxes"][..., 3:6].detach()
        for key, value in out.items():
            td.set(("proposal", key), value)
        return td
