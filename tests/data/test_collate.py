"""collate_scenes, batched per-point labels, and the scene schema's error messages."""

import math

import pytest
import torch

from eon.data import (
    ProceduralIndoor,
    ResamplePoints,
    class_index,
    collate_scenes,
    equivalent_bins,
    make_scene,
    point_labels,
    scene_point_labels,
)
from eon.geometry.group import yaw_to_bin


@pytest.fixture(scope="module")
def scenes():
    ds = ProceduralIndoor("val", 3, seed=2, density=150.0, transform=ResamplePoints(2048, seed=0))
    return [ds[i] for i in range(3)]


def test_collate_stacks_points_and_pads_gt(scenes):
    batch = collate_scenes(scenes, max_objects=16)
    assert batch.batch_size == torch.Size([3])
    assert batch["points"].shape == (3, 2048, 3) and batch["instance"].shape == (3, 2048)
    assert batch["gt", "boxes"].shape == (3, 16, 7) and batch["gt", "mask"].dtype == torch.bool
    for b, td in enumerate(scenes):
        k = td["gt", "boxes"].shape[0]
        assert batch["gt", "mask"][b].tolist() == [True] * k + [False] * (16 - k)
        assert torch.equal(batch["gt", "boxes"][b, :k], td["gt", "boxes"])
        assert torch.equal(batch["gt", "labels"][b, :k], td["gt", "labels"])
        assert torch.equal(batch["points"][b], td["points"])
        assert (batch["gt", "boxes"][b, k:, 3:6] > 0).all()  # padding is a harmless placeholder
    assert batch["scene_index"].tolist() == [0, 1, 2]


def test_batched_labels_equal_per_scene_labels(scenes):
    batch = collate_scenes(scenes, max_objects=16)
    batched = scene_point_labels(batch, 4)
    assert batched.batch_size == torch.Size([3, 2048])
    for b, td in enumerate(scenes):
        single = scene_point_labels(td, 4)
        for key in single.keys():
            assert torch.equal(batched[key][b], single[key]), key


def test_point_labels_against_a_loop_reference():
    boxes = torch.tensor([[1.0, 2.0, 0.5, 1.0, 1.0, 1.0, 0.3], [-1.0, 0.0, 0.4, 0.5, 0.5, 0.8, 3.0]])
    points = torch.tensor([[1.1, 2.1, 0.5], [0.0, 0.0, 0.0], [-1.0, 0.1, 0.2]])
    instance = torch.tensor([0, -1, 1])
    labels = point_labels(points, instance, boxes, torch.tensor([4, 7]), torch.tensor([0, 1]), num_rotations=4)
    assert labels["foreground"].tolist() == [True, False, True]
    assert labels["label"].tolist() == [4, -1, 7]
    assert labels["symmetry"].tolist() == [0, -1, 1]
    assert labels["orientation_bin"].tolist() == [0, -1, int(round(3.0 / (math.pi / 2))) % 4]
    assert torch.allclose(labels["vote_target"], torch.tensor([[-0.1, -0.1, 0.0], [0.0, 0.0, 0.0], [0.0, -0.1, 0.2]]))
    assert labels["equivalent_bins"].tolist() == [[True, False, False, False], [False] * 4, [True, False, True, False]]


@pytest.mark.parametrize(
    "yaw, symmetry, n, expected",
    [
        (0.0, 0, 4, [0]),
        (0.0, 1, 4, [0, 2]),
        (math.pi / 2, 1, 4, [1, 3]),
        (0.1, 2, 4, [0, 1, 2, 3]),
        (0.0, 2, 8, [0, 2, 4, 6]),
        (1.0, 3, 6, [0, 1, 2, 3, 4, 5]),
    ],
)
def test_equivalent_bins_follow_the_symmetry(yaw, symmetry, n, expected):
    mask = equivalent_bins(torch.tensor([yaw]), torch.tensor([symmetry]), n)[0]
    assert torch.nonzero(mask)[:, 0].tolist() == expected
    assert bool(mask[yaw_to_bin(torch.tensor(yaw), n)])


def test_collate_errors_name_the_scene(scenes):
    with pytest.raises(ValueError, match=r"scene 1 .* more than max_objects=1"):
        collate_scenes([make_scene(torch.rand(2048, 3), scene_index=0), scenes[1]], max_objects=1)
    odd = make_scene(torch.rand(100, 3), scene_index=5)
    with pytest.raises(ValueError, match=r"scene 5 .*100 points.*ResamplePoints"):
        collate_scenes([scenes[0], odd], max_objects=16)
    with pytest.raises(ValueError, match="no scenes"):
        collate_scenes([], max_objects=16)


def _scene(**changes):
    args = dict(
        points=torch.rand(4, 3),
        point_features=None,
        instance=torch.tensor([0, 0, -1, -1]),
        gt_boxes=torch.tensor([[0.5, 0.5, 0.5, 1.0, 1.0, 1.0, 0.0]]),
        gt_labels=torch.tensor([2]),
        gt_symmetry=torch.tensor([0]),
        scene_index=0,
        source="room_7.ply",
    )
    args.update(changes)
    return make_scene(**args)


@pytest.mark.parametrize(
    "changes, message",
    [
        ({"points": torch.tensor([[0.0, 0.0, float("nan")]] * 4)}, "NaN/inf coordinates"),
        ({"points": torch.tensor([[0.0, float("inf"), 0.0]] * 4)}, "NaN/inf coordinates"),
        ({"points": torch.zeros(0, 3), "instance": torch.zeros(0, dtype=torch.long)}, "empty point cloud"),
        ({"points": torch.rand(4, 2)}, r"shape \[P,3\]"),
        ({"gt_boxes": torch.tensor([[0.5, 0.5, 0.5, 0.0, 1.0, 1.0, 0.0]])}, "size <= 0"),
        ({"gt_boxes": torch.tensor([[0.5, 0.5, 0.5, 1.0, -1.0, 1.0, 0.0]])}, "size <= 0"),
        ({"instance": torch.tensor([0, 1, -1, -1])}, "instance ids"),
        ({"instance": torch.tensor([0, -1])}, "instance"),
        ({"gt_labels": torch.tensor([10])}, "labels must be in"),
        ({"gt_symmetry": torch.tensor([4])}, "symmetry"),
        ({"point_features": torch.rand(3, 1)}, "point_features"),
    ],
)
def test_bad_scenes_raise_clear_errors_naming_the_source(changes, message):
    with pytest.raises(ValueError, match=message) as err:
        _scene(**changes)
    assert "room_7.ply" in str(err.value)


def test_unknown_class_name_names_the_name_and_the_source():
    assert class_index("bookshelf") == 4
    with pytest.raises(ValueError, match=r"annotations.json: unknown class name 'lamp'.*chair, table"):
        class_index("lamp", source="annotations.json")
