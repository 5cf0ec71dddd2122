"""Group-Free-3D's transformer decoder layer and its two kinds of positional terms.

One layer (post-norm, as the authors'): self-attention over the K queries, cross-attention from
the queries to all S seeds, FFN; each sub-layer with dropout, a residual and LayerNorm.

Positional terms (see docs/design_group_free.md):
- `AbsolutePositions` (the authors'): learned embeddings of the queries' previous boxes (centre,
  size; 6-d) and of the seeds' xyz, added to queries, keys AND values. They read absolute
  scene coordinates, so the layer's output changes when the scene rotates or translates.
- `RelativePositions` (EON): per-head additive attention biases computed from geometry
  expressed in each query's own frame (its position c_i and orientation R_i): cross-attention
  b_ij = MLP(R_i^T (x_j - c_i)), self-attention b_ik = MLP(R_i^T (c_k - c_i), s_i, s_k,
  cos/sin(a_k - a_i)). Rotating the scene by g maps x -> g x, c -> g c, R_i -> g R_i, a -> a + angle(g),
  so every input of the MLPs, and hence every bias, is unchanged; translation cancels in the
  differences. Nothing position-dependent is added to the features.
"""

from __future__ import annotations

from typing import Literal

import torch
from torch import Tensor, nn

from eon.nn.mlp import SharedMLP


class AbsolutePositions(nn.Module):
    """The authors' learned absolute position embeddings (one pair of MLPs per layer).

    forward(query_center [B,K,3], query_size [B,K,3], seed_xyz [B,S,3]) -> (query_pos [B,K,C],
    seed_pos [B,S,C]) scene frame.
    """

    def __init__(self, channels: int):
        super().__init__()
        self.query = nn.Sequential(SharedMLP((6, channels)), nn.Linear(channels, channels))
        self.seed = nn.Sequential(SharedMLP((3, channels)), nn.Linear(channels, channels))

    def forward(self, query_center: Tensor, query_size: Tensor, seed_xyz: Tensor) -> tuple[Tensor, Tensor]:
        return self.query(torch.cat([query_center, query_size], dim=-1)), self.seed(seed_xyz)


def in_frame(rotation: Tensor, vectors: Tensor) -> Tensor:
    """R^T v for rotations about z: rotation [B,K,3,3], vectors [B,K,M,3] -> [B,K,M,3] (products
    and sums of the matrix entries, so exact matrices give exact results)."""
    r = rotation.unsqueeze(2)
    x, y = vectors[..., 0], vectors[..., 1]
    return torch.stack([r[..., 0, 0] * x + r[..., 1, 0] * y, r[..., 0, 1] * x + r[..., 1, 1] * y, vectors[..., 2]], dim=-1)


class RelativePositions(nn.Module):
    """EON's positional terms: per-head attention biases from geometry in each query's frame.

    forward(query_center [B,K,3], query_size [B,K,3], query_rotation [B,K,3,3], query_angle
    [B,K], seed_xyz [B,S,3]) -> (self_bias [B,H,K,K], cross_bias [B,H,K,S]).
    """

    def __init__(self, num_heads: int, hidden: int = 32):
        super().__init__()
        self.cross = nn.Sequential(nn.Linear(3, hidden), nn.ReLU(), nn.Linear(hidden, num_heads))
        self.self_ = nn.Sequential(nn.Linear(11, hidden), nn.ReLU(), nn.Linear(hidden, num_heads))

    def forward(self, query_center: Tensor, query_size: Tensor, query_rotation: Tensor, query_angle: Tensor,
                seed_xyz: Tensor) -> tuple[Tensor, Tensor]:
        cross = in_frame(query_rotation, seed_xyz.unsqueeze(1) - query_center.unsqueeze(2))  # [B,K,S,3]
        between = in_frame(query_rotation, query_center.unsqueeze(1) - query_center.unsqueeze(2))  # [B,K,K,3]
        k = query_center.shape[1]
        turn = query_angle.unsqueeze(1) - query_angle.unsqueeze(2)  # a_k - a_i [B,K,K]
        pair = torch.cat([
            between, query_size.unsqueeze(2).expand(-1, -1, k, -1), query_size.unsqueeze(1).expand(-1, k, -1, -1),
            torch.cos(turn).unsqueeze(-1), torch.sin(turn).unsqueeze(-1),
        ], dim=-1)
        return self.self_(pair).permute(0, 3, 1, 2), self.cross(cross).permute(0, 3, 1, 2)


class DecoderLayer(nn.Module):
    """Self-attention -> cross-attention -> FFN, post-norm (the authors' layer).

    forward(queries [B,K,C], seeds [B,S,C], query_pos / seed_pos [B,K,C] / [B,S,C] or None
    (absolute terms, added to queries, keys and values), self_bias [B,H,K,K] / cross_bias
    [B,H,K,S] or None (relative terms, added to the attention logits)) -> [B,K,C].
    """

    def __init__(self, channels: int, num_heads: int = 8, ffn_channels: int = 2048, dropout: float = 0.1):
        super().__init__()
        self.num_heads = num_heads
        self.self_attention = nn.MultiheadAttention(channels, num_heads, dropout=dropout, batch_first=True)
        self.cross_attention = nn.MultiheadAttention(channels, num_heads, dropout=dropout, batch_first=True)
        self.ffn = nn.Sequential(nn.Linear(channels, ffn_channels), nn.ReLU(), nn.Dropout(dropout),
                                 nn.Linear(ffn_channels, channels))
        self.norms = nn.ModuleList(nn.LayerNorm(channels) for _ in range(3))
        self.dropouts = nn.ModuleList(nn.Dropout(dropout) for _ in range(3))

    def forward(self, queries: Tensor, seeds: Tensor, query_pos: Tensor | None = None, seed_pos: Tensor | None = None,
                self_bias: Tensor | None = None, cross_bias: Tensor | None = None) -> Tensor:
        x = queries
        q = x if query_pos is None else x + query_pos
        attended = self.self_attention(q, q, q, attn_mask=self._mask(self_bias), need_weights=False)[0]
        x = self.norms[0](x + self.dropouts[0](attended))
        q = x if query_pos is None else x + query_pos
        kv = seeds if seed_pos is None else seeds + seed_pos
        attended = self.cross_attention(q, kv, kv, attn_mask=self._mask(cross_bias), need_weights=False)[0]
        x = self.norms[1](x + self.dropouts[1](attended))
        return self.norms[2](x + self.dropouts[2](self.ffn(x)))

    def _mask(self, bias: Tensor | None) -> Tensor | None:
        # nn.MultiheadAttention takes a float mask [B*H,Q,K] added to the logits, batch-major
        return None if bias is None else bias.reshape(-1, *bias.shape[-2:])


PositionKind = Literal["absolute", "relative"]
