"""KPS candidate sampling (Group-Free-3D, Liu et al. 2021): the K seeds with the highest learned
objectness become the decoder's queries.

A 3-layer pointwise head scores every seed from its invariant feature (EON: the object-frame
feature of the suspension), so the scores, and with them the chosen seeds, do not change when the
scene rotates. Each query keeps its seed's position and orientation hypothesis: with
``use_orientation`` the query frame is the seed's g~, ties between exactly equal orientation
scores broken as `region_orientation_mode` breaks them (in ways that rotate with the scene);
without it (plain Group-Free) every query is in the scene frame (orientation 0).
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import nn

from eon.stages.orientation import region_orientation_mode
from eon.nn.mlp import SharedMLP
from eon.ops import gather


class CandidateSampling(TensorDictModuleBase):
    """Reads (seed, xyz) [B,S,3], (seed, features) [B,S,C]; with ``use_orientation`` also
    (seed, orientation_weights) and (seed, orientation_logits) [B,S,G].

    Writes (seed, sampling_logits) [B,S] (KPS objectness, trained by a focal loss), (query, index)
    long [B,K] seed indices sorted by score, (query, xyz) [B,K,3] scene frame, (query, features)
    [B,K,C] invariant, (query, orientation) long [B,K] the query frame (an element of C_N).
    """

    def __init__(self, channels: int, num_queries: int, use_orientation: bool):
        super().__init__()
        if num_queries < 1:
            raise ValueError(f"num_queries must be >= 1, got {num_queries}")
        self.num_queries = num_queries
        self.use_orientation = use_orientation
        self.head = nn.Sequential(SharedMLP((channels, channels, channels)), nn.Linear(channels, 1))
        self.in_keys = [("seed", "xyz"), ("seed", "features")]
        if use_orientation:
            self.in_keys += [("seed", "orientation_weights"), ("seed", "orientation_logits")]
        self.out_keys = [("seed", "sampling_logits")] + [("query", k) for k in ("index", "xyz", "features", "orientation")]

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        xyz, features = td["seed", "xyz"], td["seed", "features"]
        if xyz.shape[1] < self.num_queries:
            raise ValueError(f"{xyz.shape[1]} seeds are fewer than num_queries={self.num_queries}")
        logits = self.head(features).squeeze(-1)
        # stable: exactly tied scores keep seed order, which is the same in a rotated scene
        index = torch.argsort(logits.detach(), dim=1, descending=True, stable=True)[:, : self.num_queries]
        query_xyz = gather(xyz, index)
        if self.use_orientation:
            orientation = region_orientation_mode(
                gather(td["seed", "orientation_weights"], index).unsqueeze(2),
                torch.ones(*index.shape, 1, dtype=torch.bool, device=index.device),
                gather(td["seed", "orientation_logits"].detach(), index).unsqueeze(2),
                region_offsets=query_xyz.detach() - xyz.detach().mean(dim=1, keepdim=True),
            )
        else:
            orientation = torch.zeros_like(index)
        td.set(("seed", "sampling_logits"), logits)
        td.set(("query", "index"), index)
        td.set(("query", "xyz"), query_xyz)
        td.set(("query", "features"), gather(features, index))
        td.set(("query", "orientation"), orientation)
        return td
