"""`eon show`: write one dataset scene (points + gt boxes) to a rerun ``.rrd`` recording.

`open_dataset` recognises, from the path alone:

| path | dataset |
|---|---|
| ``procedural`` (the word) | `ProceduralIndoor` val split |
| folder with ``dataset.json`` | `CustomDataset` (made by ``eon prepare custom``) |
| folder of ``scene*.npz`` | `ScanNetScan2CAD` (made by ``eon prepare scannet``) |
| folder with ``velodyne/`` or ``training/velodyne/`` | `KittiDataset` |
| folder of ``*_pc.npz`` | `SunRGBDVoteNet` |
| ``.pkl`` file (or a folder holding exactly one) | mmdet3d ScanNet / SUN RGB-D, by its ``metainfo.DATASET`` |
"""

from __future__ import annotations

from pathlib import Path

from eon.data.classes import SCAN2CAD_CLASSES


def open_dataset(dataset_dir_or_file):
    """The dataset at ``dataset_dir_or_file`` (see the module table; each dataset's ``recognise`` in
    `eon.data.datasets.DATASETS`); it has a ``classes`` tuple."""
    from eon.data.datasets import DATASETS
    from eon.data.synthetic.indoor import ProceduralIndoor

    if str(dataset_dir_or_file) == "procedural":
        dataset = ProceduralIndoor("val", num_scenes=100)
        dataset.classes = SCAN2CAD_CLASSES
        return dataset
    path = Path(dataset_dir_or_file)
    if not path.exists():
        raise ValueError(f"{path}: no such dataset file or folder")
    for kind in DATASETS.values():
        dataset = kind.recognise(path) if kind.recognise is not None else None
        if dataset is not None:
            return dataset
    if path.is_dir():
        pickles = len(list(path.glob("*.pkl")))
        raise ValueError(f"{path}: not a recognised dataset folder (no dataset.json, scene*.npz, velodyne/, "
                         f"*_pc.npz, and {pickles} .pkl files instead of one mmdet3d info file)")
    if path.suffix == ".pkl":
        raise ValueError(f"{path}: info pickle whose metainfo.DATASET is neither SCANNET nor SUNRGBD")
    raise ValueError(f"{path}: not a recognised dataset file (expected a folder or an info .pkl)")


def show(dataset_dir_or_file, index: int = 0, out_rrd="scene.rrd") -> Path:
    """Write scene ``index`` of the dataset to the rerun recording ``out_rrd``; returns its path.

    Entities (dashboards/scene.py): ``scene/points`` coloured by RGB (grey without colour),
    ``scene/gt`` boxes with class names and colours.
    """
    import rerun as rr

    from dashboards.scene import log_scene

    dataset = open_dataset(dataset_dir_or_file)
    if not 0 <= index < len(dataset):
        raise ValueError(f"{dataset_dir_or_file}: scene index {index} out of range (dataset has {len(dataset)} scenes)")
    scene = dataset[index]
    features = scene["point_features"]
    colors = features[:, :3].numpy() if features.shape[-1] >= 3 else None
    out_rrd = Path(out_rrd)
    out_rrd.parent.mkdir(parents=True, exist_ok=True)
    rec = rr.RecordingStream("eon_show")
    rec.save(out_rrd)
    rec.log("/", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    log_scene(
        rec,
        "scene",
        scene["points"].numpy(),
        list(dataset.classes),
        gt_boxes=scene["gt", "boxes"].numpy(),
        gt_labels=scene["gt", "labels"].numpy(),
        point_colors=colors,
    )
    rec.flush()
    rec.disconnect()
    return out_rrd
