"""Scenes and datasets.

    schema.py, classes.py, labels.py   the scene TensorDict, class tables, per-point labels
    transforms.py, collate.py          per-scene transforms and batching
    datasets.py                        the DATASETS table: every `data.dataset` a config can name
    synthetic/                         procedural rooms (the embedded default) and streets
    readers/                           ScanNetV2 + Scan2CAD, ScanNet-18, SUN RGB-D, KITTI, your own data
    io/                                point-cloud files, safe pickles
"""

from eon.data.classes import (
    PROCEDURAL_MEAN_SIZES,
    SCAN2CAD_CLASSES,
    SYMMETRY_FOUR_FOLD,
    SYMMETRY_INFINITE,
    SYMMETRY_NONE,
    SYMMETRY_TWO_FOLD,
    class_index,
)
from eon.data.labels import equivalent_bins, foreground_mask, gather_per_point, point_labels, scene_point_labels
from eon.data.collate import collate_scenes
from eon.data.synthetic.indoor import ProceduralIndoor
from eon.data.schema import make_scene, validate_scene
from eon.data.transforms import (
    Compose,
    HeightFeature,
    ObjectRotationAugmentation,
    RandomFlip,
    RandomScale,
    RandomYawRotation,
    ResamplePoints,
)

__all__ = [
    "Compose",
    "HeightFeature",
    "ObjectRotationAugmentation",
    "ProceduralIndoor",
    "RandomFlip",
    "RandomScale",
    "RandomYawRotation",
    "ResamplePoints",
    "collate_scenes",
    "PROCEDURAL_MEAN_SIZES",
    "SCAN2CAD_CLASSES",
    "SYMMETRY_FOUR_FOLD",
    "SYMMETRY_INFINITE",
    "SYMMETRY_NONE",
    "SYMMETRY_TWO_FOLD",
    "class_index",
    "equivalent_bins",
    "foreground_mask",
    "gather_per_point",
    "make_scene",
    "point_labels",
    "scene_point_labels",
    "validate_scene",
]
