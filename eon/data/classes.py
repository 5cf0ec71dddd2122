"""Class names, symmetry codes and per-class mean sizes.

Label order follows the Scan2CAD benchmark used by the paper (and the authors' code).
"""

from __future__ import annotations

from typing import Sequence

import torch

SCAN2CAD_CLASSES: tuple[str, ...] = (
    "chair",
    "table",
    "cabinet",
    "trash_bin",
    "bookshelf",
    "display",
    "sofa",
    "bathtub",
    "bed",
    "others",
)

# Scan2CAD symmetry codes: rotational symmetry of an object about its up axis.
SYMMETRY_NONE = 0
SYMMETRY_TWO_FOLD = 1
SYMMETRY_FOUR_FOLD = 2
SYMMETRY_INFINITE = 3
SYMMETRY_NAMES: tuple[str, ...] = ("none", "two_fold", "four_fold", "infinite")

# Mean tight-box sizes (dx, dy, dz) in metres of the procedural indoor objects, one row per class
# in SCAN2CAD_CLASSES order (dx along the object's front axis). These are the sample means of
# `ProceduralIndoor` (checked by tests/data/test_procedural.py), used as the box coder's anchors.
PROCEDURAL_MEAN_SIZES = torch.tensor(
    [
        [0.48, 0.48, 0.90],  # chair
        [1.29, 0.83, 0.73],  # table
        [0.48, 0.99, 1.16],  # cabinet
        [0.34, 0.34, 0.51],  # trash_bin
        [0.35, 1.11, 1.53],  # bookshelf
        [0.20, 0.80, 0.58],  # display
        [0.90, 1.92, 0.85],  # sofa
        [0.77, 1.62, 0.53],  # bathtub
        [2.06, 1.40, 1.01],  # bed
        [0.46, 0.48, 0.98],  # others
    ],
    dtype=torch.float32,
)


def class_index(name: str, classes: Sequence[str] = SCAN2CAD_CLASSES, source: str = "<unknown>") -> int:
    """Index of class ``name`` in ``classes``; ValueError naming the name, the allowed names and ``source``."""
    try:
        return list(classes).index(name)
    except ValueError:
        raise ValueError(
            f"{source}: unknown class name {name!r}; allowed names are {', '.join(classes)}"
        ) from None
