"""VoteNet's proposal head, applied in the region frame.

From an invariant region feature it predicts objectness, the box centre offset from the region
centre, heading (bin scores + normalised residuals), size (class scores + normalised residuals
per size cluster) and semantic class scores — all in the region's own frame h~ (VoteNet: h~ = 0,
the scene frame). `Resumption` turns them into scene-frame boxes.
"""

from __future__ import annotations

from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import Tensor, nn

from eon.nn.mlp import SharedMLP


class ProposalHead(nn.Module):
    """features [B,R,C] -> dict of region-frame box parameters (shapes in `Proposal`)."""

    def __init__(self, in_channels: int, num_classes: int, num_heading_bins: int, num_size_clusters: int, hidden: int = 128):
        super().__init__()
        self.num_classes = num_classes
        self.num_heading_bins = num_heading_bins
        self.num_size_clusters = num_size_clusters
        out = 2 + 3 + 2 * num_heading_bins + 4 * num_size_clusters + num_classes
        self.mlp = nn.Sequential(SharedMLP((in_channels, hidden, hidden)), nn.Linear(hidden, out))

    def forward(self, features: Tensor) -> dict[str, Tensor]:
        out = self.mlp(features)
        nh, ns = self.num_heading_bins, self.num_size_clusters
        sizes = [2, 3, nh, nh, ns, 3 * ns, self.num_classes]
        objectness, centre, heading_logits, heading_res, size_logits, size_res, class_logits = out.split(sizes, dim=-1)
        return {
            "objectness_logits": objectness,
            "center_offset": centre,
            "heading_logits": heading_logits,
            "heading_residuals": heading_res,
            "size_logits": size_logits,
            "size_residuals": size_res.reshape(*size_res.shape[:-1], ns, 3),
            "class_logits": class_logits,
        }


class Proposal(TensorDictModuleBase):
    """Reads (region, features) [B,R,C]. Writes under ``proposal`` (region frame):
    objectness_logits [B,R,2], center_offset [B,R,3], heading_logits / heading_residuals [B,R,NH]
    (residuals normalised by pi/NH), size_logits [B,R,NS], size_residuals [B,R,NS,3] (normalised
    by the cluster's mean size), class_logits [B,R,C]."""

    def __init__(self, head: ProposalHead):
        super().__init__()
        self.head = head
        self.in_keys = [("region", "features")]
        self.out_keys = [("proposal", k) for k in (
            "objectness_logits", "center_offset", "heading_logits", "heading_residuals",
            "size_logits", "size_residuals", "class_logits",
        )]

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        for key, value in self.head(td["region", "features"]).items():
            td.set(("proposal", key), value)
        return td
