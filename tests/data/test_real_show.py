"""`eon show`: dataset detection and the rerun recording it writes (read back with RrdReader)."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import rerun as rr
from rerun.chunk import RrdReader

from dashboards.scene import class_colors, log_scene
from eon.data.readers.kitti import KittiDataset
from eon.data.readers.scannet import ScanNetMMDet3D
from eon.show import open_dataset, show
from eon.data.readers.sunrgbd import SunRGBDMMDet3D

REPO = Path(__file__).resolve().parents[2]


def _columns(path: Path) -> dict[str, dict[str, list]]:
    """{entity path: {component column or "step": first row's value}} of a recording."""
    out = {}
    for chunk in RrdReader(path).store().stream():
        batch = chunk.to_record_batch()
        names = [n for n in batch.schema.names if ":" in n or n == "step"]
        out.setdefault(chunk.entity_path, {}).update({n: batch.column(n).to_pylist()[0] for n in names})
    return out


@pytest.mark.parametrize(
    "relative, kind",
    [("scannet/scannet_infos.pkl", ScanNetMMDet3D), ("sunrgbd", SunRGBDMMDet3D), ("kitti", KittiDataset)],
)
def test_show_writes_points_and_class_named_boxes(tmp_path, real_sample, relative, kind):
    path = real_sample(relative)
    dataset = open_dataset(path)
    assert isinstance(dataset, kind)
    scene = dataset[0]
    out = show(path, 0, tmp_path / "sub" / "scene.rrd")
    columns = _columns(out)
    points = columns["/scene/points"]["Points3D:positions"]
    assert len(points) == scene["points"].shape[0]
    gt = columns["/scene/gt"]
    names = [dataset.classes[i] for i in scene["gt", "labels"]]
    assert gt["Boxes3D:labels"] == names and gt["Boxes3D:class_ids"] == scene["gt", "labels"].tolist()
    np.testing.assert_allclose(gt["Boxes3D:centers"], scene["gt", "boxes"][:, :3].numpy(), rtol=1e-6)
    np.testing.assert_allclose(
        np.array(gt["Boxes3D:half_sizes"]) * 2, scene["gt", "boxes"][:, 3:6].numpy(), rtol=1e-6
    )
    assert "AnnotationContext:context" in columns["/scene"]


def test_log_scene_with_predictions_and_colours(tmp_path):
    rec = rr.RecordingStream("test_scene")
    out = tmp_path / "pred.rrd"
    rec.save(out)
    boxes = np.array([[0, 0, 0.5, 1, 2, 1, 0.3], [2, 0, 0.5, 1, 1, 1, -1.0]], np.float32)
    log_scene(
        rec, "probe", np.zeros((5, 3)), ["chair", "table"], boxes, [0, 1], boxes[:1], [1], [0.875],
        point_colors=np.ones((5, 3)), step=7,
    )
    rec.flush()
    rec.disconnect()
    columns = _columns(out)
    assert columns["/probe/pred"]["Boxes3D:labels"] == ["table 0.88"]
    assert columns["/probe/gt"]["Boxes3D:labels"] == ["chair", "table"]
    assert columns["/probe/pred"]["step"] == 7
    colours = class_colors(10)
    assert len({tuple(c) for c in colours}) == 10  # distinct class colours


def test_unrecognised_dataset_is_a_clear_error(tmp_path):
    with pytest.raises(ValueError, match="no such dataset"):
        open_dataset(tmp_path / "nothing")
    with pytest.raises(ValueError, match="not a recognised dataset folder"):
        open_dataset(tmp_path)


def test_import_eon_and_the_readers_stay_light():
    code = (
        "import sys, eon, eon.data, eon.data.readers.scannet, eon.data.readers.scan2cad, eon.data.readers.sunrgbd, eon.data.readers.kitti, "
        "eon.data.readers.prepare, eon.show\n"
        "heavy = [m for m in ('rerun', 'open3d', 'zenoh') if m in sys.modules]\n"
        "assert not heavy, heavy"
    )
    subprocess.run([sys.executable, "-c", code], check=True, cwd=REPO)
