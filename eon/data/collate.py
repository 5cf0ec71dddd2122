"""Stack scenes into a batch TensorDict with ``batch_size=[B]`` (docs/ARCHITECTURE.md).

Points need no padding (resample every scene to the same count first, `ResamplePoints`); gt is
padded to ``max_objects`` with (``gt``,``mask``) [B,K] bool marking the real objects. Padded
entries are valid-looking placeholders (box (0,0,0,1,1,1,0), label 0, symmetry 0): always use
the mask. ``instance`` keeps indexing its own scene's (padded) gt.

For a DataLoader: ``collate_fn=functools.partial(collate_scenes, max_objects=64)``.
"""

from __future__ import annotations

from typing import Sequence

import torch
from tensordict import TensorDict

_PAD_BOX = (0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 0.0)


def _name(td: TensorDict, position: int) -> str:
    index = int(td["scene_index"]) if "scene_index" in td.keys() else position
    return f"scene {index} (batch position {position})"


def collate_scenes(scenes: Sequence[TensorDict], max_objects: int) -> TensorDict:
    """list of B scene TensorDicts (equal P and F) -> TensorDict [B]: points [B,P,3],
    point_features [B,P,F], instance [B,P], (gt, boxes/labels/symmetry/mask) [B,K=max_objects,...],
    scene_index [B]."""
    if len(scenes) == 0:
        raise ValueError("collate_scenes: no scenes to collate")
    num_points, num_features = scenes[0]["points"].shape[0], scenes[0]["point_features"].shape[-1]
    boxes = torch.tensor(_PAD_BOX).repeat(len(scenes), max_objects, 1)
    labels = torch.zeros(len(scenes), max_objects, dtype=torch.long)
    symmetry = torch.zeros(len(scenes), max_objects, dtype=torch.long)
    mask = torch.zeros(len(scenes), max_objects, dtype=torch.bool)
    for b, td in enumerate(scenes):
        if td["points"].shape[0] != num_points:
            raise ValueError(
                f"collate_scenes: {_name(td, b)} has {td['points'].shape[0]} points but the first scene has "
                f"{num_points}; resample every scene to the same count first (eon.data.transforms.ResamplePoints)"
            )
        if td["point_features"].shape[-1] != num_features:
            raise ValueError(
                f"collate_scenes: {_name(td, b)} has {td['point_features'].shape[-1]} point features, "
                f"the first scene has {num_features}"
            )
        count = td["gt", "boxes"].shape[0]
        if count > max_objects:
            raise ValueError(f"collate_scenes: {_name(td, b)} has {count} objects, more than max_objects={max_objects}")
        boxes[b, :count] = td["gt", "boxes"]
        labels[b, :count] = td["gt", "labels"]
        symmetry[b, :count] = td["gt", "symmetry"]
        mask[b, :count] = True
    stack = lambda key: torch.stack([td[key] for td in scenes])  # noqa: E731
    return TensorDict(
        {
            "points": stack("points"),
            "point_features": stack("point_features"),
            "instance": stack("instance"),
            "gt": TensorDict({"boxes": boxes, "labels": labels, "symmetry": symmetry, "mask": mask}, batch_size=[len(scenes)]),
            "scene_index": stack("scene_index"),
        },
        batch_size=[len(scenes)],
    )
