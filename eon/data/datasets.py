"""The datasets EON reads, in one table: ``data.dataset`` in a config is a key of `DATASETS`.

Each row says how to open a split's scenes (before the per-scene transform), the class names, the
mean box sizes of the box coder (None: estimated from the training scenes), whether it is an
outdoor (lidar, KITTI-protocol) dataset, which splits can be evaluated, whether it needs
``data.root``, and how `eon show` recognises its folder from the path alone (``recognise(path)``
returns the opened dataset, or None when the path is not this dataset's). A new dataset is a
reader in `eon.data` and one row here. The functions take the experiment's `DataConfig`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import torch


@dataclass(frozen=True)
class DatasetKind:
    scenes: Callable  # (data config, split) -> a torch Dataset of scene TensorDicts
    classes: Callable  # (data config) -> tuple of class names, in label order
    mean_sizes: Callable | None  # (data config) -> [C,3] tensor; None: estimated from the training scenes
    outdoor: bool  # lidar frames: intensity feature, KITTI's evaluation protocol
    eval_splits: tuple[str, ...]  # the splits `data.eval_splits` may name
    needs_root: bool
    recognise: Callable | None = None  # (path) -> dataset or None, for `eon show`


def custom_data(data):
    """``data.custom`` filled in (`eon.experiment.CustomDataConfig`); ValueError when ``data.root``
    is not prepared."""
    if not data.custom.classes:
        from eon.data.readers.custom import read_dataset_info

        read_dataset_info(data.root)  # raises: no dataset.json there
        raise ValueError(f"{data.root} was prepared after this config was loaded; load the config again")
    return data.custom


# ---------------------------------------------------------------------------------------------
# how each dataset opens


def _procedural(data, split):
    from eon.data.synthetic.indoor import ProceduralIndoor, RoomFileCache

    p = data.procedural
    num = p.num_train_scenes if split == "train" else p.num_val_scenes
    scenes = ProceduralIndoor(
        split, num, seed=p.seed, orientation=p.orientation, occlusion=p.occlusion, noise=p.noise,
        density=p.density, room_orientation=p.room_orientation, room_jitter_degrees=p.room_jitter_degrees,
        view=p.view,
    )
    if p.cache_dir is not None:
        return RoomFileCache(scenes, p.cache_dir)
    return Cached(scenes) if p.cache else scenes


def _procedural_street(data, split):
    from eon.data.synthetic.street import ProceduralStreet

    p = data.street
    num = p.num_train_scenes if split == "train" else p.num_val_scenes
    return ProceduralStreet(split, num, seed=p.seed, fov_deg=p.fov_deg, noise=p.noise, dropout=p.dropout)


def _kitti(data, split):
    from eon.data.readers.kitti import KittiDataset

    frames_file = Path(data.root) / "ImageSets" / f"{split}.txt"
    frames = frames_file.read_text().split() if frames_file.is_file() else None
    return KittiDataset(data.root, "training", frames=frames, fov_crop=True)


def _scan2cad(data, split):
    from eon.data.readers.scan2cad import ScanNetScan2CAD

    return ScanNetScan2CAD(data.root, split)


def _custom(data, split):
    from eon.data.readers.custom import CustomDataset

    scenes = CustomDataset(data.root, split, num_features=3 if data.use_color else None)
    if scenes.classes != custom_data(data).classes:
        raise ValueError(f"{data.root} holds classes {', '.join(scenes.classes)}, but this experiment (or "
                         f"checkpoint) was made for {', '.join(data.custom.classes)}")
    return scenes


def _sunrgbd(data, split):
    from eon.data.readers.sunrgbd import SunRGBDVoteNet

    return SunRGBDVoteNet(Path(data.root) / split)


def _scannet18(data, split):
    from eon.data.readers.scannet import ScanNetMMDet3D

    return ScanNetMMDet3D(data.root)


def _scan2cad_classes(data):
    from eon.data.classes import SCAN2CAD_CLASSES

    return SCAN2CAD_CLASSES


def _kitti_classes(data):
    from eon.data.readers.kitti import KITTI_CLASSES

    return KITTI_CLASSES


def _sunrgbd_classes(data):
    from eon.data.readers.sunrgbd import SUNRGBD_CLASSES

    return SUNRGBD_CLASSES


def _scannet18_classes(data):
    from eon.data.readers.scannet import SCANNET18_CLASSES

    return SCANNET18_CLASSES


def _procedural_sizes(data):
    from eon.data.classes import PROCEDURAL_MEAN_SIZES

    return PROCEDURAL_MEAN_SIZES.clone()


def _kitti_sizes(data):  # OpenPCDet's KITTI anchors: Car, Pedestrian, Cyclist (l, w, h)
    return torch.tensor([[3.9, 1.6, 1.56], [0.8, 0.6, 1.73], [1.76, 0.6, 1.73]])


def _scan2cad_sizes(data):
    from eon.data.readers.prepare import default_splits_dir
    from eon.data.readers.scan2cad import scan2cad_mean_sizes

    return torch.as_tensor(scan2cad_mean_sizes(default_splits_dir() / "scan2cad" / "mean_size.npy"), dtype=torch.float32)


def _custom_sizes(data):
    return torch.tensor(custom_data(data).mean_sizes, dtype=torch.float32)


# ---------------------------------------------------------------------------------------------
# how `eon show` recognises a folder


def _recognise_custom(path: Path):
    if path.is_dir() and (path / "dataset.json").is_file():
        from eon.data.readers.custom import CustomDataset

        return CustomDataset(path)
    return None


def _recognise_scan2cad(path: Path):
    if path.is_dir() and any(path.glob("scene*.npz")):
        from eon.data.readers.scan2cad import ScanNetScan2CAD

        return ScanNetScan2CAD(path)
    return None


def _recognise_kitti(path: Path):
    from eon.data.readers.kitti import KittiDataset

    if path.is_dir() and (path / "velodyne").is_dir():
        return KittiDataset(path.parent, path.name)
    if path.is_dir() and (path / "training" / "velodyne").is_dir():
        return KittiDataset(path, "training")
    return None


def _recognise_sunrgbd(path: Path):
    if path.is_dir() and any(path.glob("*_pc.npz")):
        from eon.data.readers.sunrgbd import SunRGBDVoteNet

        return SunRGBDVoteNet(path)
    return _mmdet3d_pickle(path, "SUNRGBD")


def _recognise_scannet18(path: Path):
    return _mmdet3d_pickle(path, "SCANNET")


def _mmdet3d_pickle(path: Path, dataset_name: str):
    """An mmdet3d info .pkl (or a folder holding exactly one) whose metainfo.DATASET is ``dataset_name``."""
    if path.is_dir():
        pickles = sorted(path.glob("*.pkl"))
        if len(pickles) != 1:
            return None
        path = pickles[0]
    if path.suffix != ".pkl":
        return None
    from eon.data.io.safe_pickle import load_pickle

    infos = load_pickle(path)
    name = str(infos.get("metainfo", {}).get("DATASET", "")).upper() if isinstance(infos, dict) else ""
    if name != dataset_name:
        return None
    if name == "SCANNET":
        from eon.data.readers.scannet import ScanNetMMDet3D

        return ScanNetMMDet3D(path)
    from eon.data.readers.sunrgbd import SunRGBDMMDet3D

    return SunRGBDMMDet3D(path)


INDOOR_SPLITS = ("train", "val", "test")
DATASETS = {  # in this order `eon show` tries the recognisers
    "procedural": DatasetKind(_procedural, _scan2cad_classes, _procedural_sizes, outdoor=False,
                              eval_splits=("val", "unusual"), needs_root=False),
    "procedural_street": DatasetKind(_procedural_street, _kitti_classes, _kitti_sizes, outdoor=True,
                                     eval_splits=("val",), needs_root=False),
    "custom": DatasetKind(_custom, lambda data: custom_data(data).classes, _custom_sizes, outdoor=False,
                          eval_splits=INDOOR_SPLITS, needs_root=True, recognise=_recognise_custom),
    "scannet_scan2cad": DatasetKind(_scan2cad, _scan2cad_classes, _scan2cad_sizes, outdoor=False,
                                    eval_splits=INDOOR_SPLITS, needs_root=True, recognise=_recognise_scan2cad),
    "kitti": DatasetKind(_kitti, _kitti_classes, _kitti_sizes, outdoor=True, eval_splits=INDOOR_SPLITS,
                         needs_root=True, recognise=_recognise_kitti),
    "sunrgbd": DatasetKind(_sunrgbd, _sunrgbd_classes, None, outdoor=False, eval_splits=INDOOR_SPLITS,
                           needs_root=True, recognise=_recognise_sunrgbd),
    "scannet18": DatasetKind(_scannet18, _scannet18_classes, None, outdoor=False, eval_splits=INDOOR_SPLITS,
                             needs_root=True, recognise=_recognise_scannet18),
}
OUTDOOR_DATASETS = tuple(name for name, kind in DATASETS.items() if kind.outdoor)


def dataset_kind(name: str) -> DatasetKind:
    """The `DATASETS` row of ``name``; an unknown name is an error listing the known ones."""
    if name not in DATASETS:
        raise ValueError(f"data.dataset {name!r} is not one of the known datasets: {', '.join(DATASETS)}")
    return DATASETS[name]


class Cached(torch.utils.data.Dataset):
    """Memoise the scenes of a deterministic dataset (generated once, then reused every epoch)."""

    def __init__(self, dataset):
        self.dataset, self.cache = dataset, {}
        self.classes = getattr(dataset, "classes", None)

    def __len__(self):
        return len(self.dataset)

    def __getitem__(self, index):
        if index not in self.cache:
            self.cache[index] = self.dataset[index]
        return self.cache[index]


class Transformed(torch.utils.data.Dataset):
    """``dataset`` with ``transform`` applied to every scene it returns."""

    def __init__(self, dataset, transform):
        self.dataset, self.transform = dataset, transform
        self.classes = getattr(dataset, "classes", None)

    def __len__(self):
        return len(self.dataset)

    def __getitem__(self, index):
        return self.transform(self.dataset[index])
