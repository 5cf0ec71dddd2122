"""ProceduralIndoor: determinism, schema, tight boxes, object conventions, orientation splits."""

import math

import pytest
import torch

from eon.data import PROCEDURAL_MEAN_SIZES, SCAN2CAD_CLASSES, ProceduralIndoor, scene_point_labels
from eon.data.classes import SYMMETRY_FOUR_FOLD, SYMMETRY_INFINITE, SYMMETRY_NONE, SYMMETRY_TWO_FOLD
from eon.geometry.boxes import points_in_boxes, points_to_box_frame
from eon.geometry.group import yaw_to_bin

CHAIR, TABLE, TRASH_BIN, DISPLAY = (SCAN2CAD_CLASSES.index(n) for n in ("chair", "table", "trash_bin", "display"))


def _assert_same(a, b):
    assert set(a.keys(include_nested=True, leaves_only=True)) == set(b.keys(include_nested=True, leaves_only=True))
    for key in a.keys(include_nested=True, leaves_only=True):
        assert torch.equal(a[key], b[key]), key


def _foreground_inside(td):
    instance = td["instance"]
    fg = torch.nonzero(instance >= 0)[:, 0]
    inside = points_in_boxes(td["points"], td["gt", "boxes"])
    return bool(inside[fg, instance[fg]].all())


def test_same_split_seed_index_gives_identical_scene():
    a = ProceduralIndoor("train", 10, seed=3)[4]
    _assert_same(a, ProceduralIndoor("train", 10, seed=3)[4])  # a fresh dataset object
    others = [ProceduralIndoor("train", 10, seed=3)[5], ProceduralIndoor("train", 10, seed=4)[4], ProceduralIndoor("val", 10, seed=3)[4]]
    for other in others:
        assert other["points"].shape != a["points"].shape or not torch.equal(other["points"], a["points"])


@pytest.mark.parametrize(
    "split, kwargs",
    [("train", {}), ("unusual", {}), ("val", {"orientation": "uniform"}), ("train", {"occlusion": False, "noise": 0.03})],
)
def test_scene_schema_and_every_foreground_point_inside_its_box(split, kwargs):
    ds = ProceduralIndoor(split, 2, seed=1, **kwargs)
    for i in range(2):
        td = ds[i]
        points, instance, boxes = td["points"], td["instance"], td["gt", "boxes"]
        assert td.batch_size == torch.Size([]) and points.dtype == torch.float32
        assert 15_000 <= points.shape[0] <= 60_000
        assert td["point_features"].shape == (points.shape[0], 0)
        assert 1 <= boxes.shape[0] <= 12 and int(td["scene_index"]) == i
        assert torch.isfinite(points).all() and (boxes[:, 3:6] > 0).all()
        assert (boxes[:, 6] >= -math.pi).all() and (boxes[:, 6] < math.pi).all()
        assert instance.min() >= -1 and instance.max() < boxes.shape[0]
        # every object keeps points, and background exists (floor, walls, clutter)
        assert torch.bincount(instance[instance >= 0], minlength=boxes.shape[0]).min() >= 30
        assert (instance == -1).sum() > 1000
        assert _foreground_inside(td)


def test_boxes_are_tight_without_noise_or_occlusion():
    td = ProceduralIndoor("train", 2, seed=2, occlusion=False, noise=0.0)[0]
    local = points_to_box_frame(td["points"], td["gt", "boxes"])  # [P,K,3]
    for k in range(td["gt", "boxes"].shape[0]):
        own = local[td["instance"] == k, k]
        extent = own.max(0).values - own.min(0).values
        assert torch.allclose(extent, td["gt", "boxes"][k, 3:6], atol=0.03), k


def test_occlusion_drops_hidden_and_back_facing_samples():
    full = ProceduralIndoor("train", 2, seed=5, occlusion=False)
    seen = ProceduralIndoor("train", 2, seed=5, occlusion=True)
    for i in range(2):
        assert seen[i]["points"].shape[0] < 0.85 * full[i]["points"].shape[0]


def test_chair_front_faces_local_plus_x_and_symmetry_codes():
    ds = ProceduralIndoor("train", 6, seed=7, occlusion=False, noise=0.0, density=150.0)
    chairs = 0
    for i in range(len(ds)):
        td = ds[i]
        boxes, labels, symmetry = td["gt", "boxes"], td["gt", "labels"], td["gt", "symmetry"]
        local = points_to_box_frame(td["points"], boxes)
        for k in range(boxes.shape[0]):
            label = int(labels[k])
            if label == CHAIR:
                own = local[td["instance"] == k, k]
                back = own[own[:, 2] > 0.25 * boxes[k, 5]]  # above the seat: the backrest, at the rear
                assert back[:, 0].mean() < -0.1 * boxes[k, 3]
                chairs += 1
            expected = {CHAIR: SYMMETRY_NONE, TRASH_BIN: SYMMETRY_INFINITE, DISPLAY: SYMMETRY_NONE}.get(label)
            if expected is not None:
                assert int(symmetry[k]) == expected
            if label == TABLE:
                square = abs(float(boxes[k, 3] - boxes[k, 4])) < 1e-4
                assert int(symmetry[k]) == (SYMMETRY_FOUR_FOLD if square else SYMMETRY_TWO_FOLD)
    assert chairs >= 3


def _chair_stats(split, num_scenes=12):
    """(fraction of table-group chairs facing their nearest table, chair yaws)."""
    ds = ProceduralIndoor(split, num_scenes, seed=11, occlusion=False, density=60.0)
    facing, yaws = [], []
    for i in range(num_scenes):
        td = ds[i]
        boxes, labels = td["gt", "boxes"], td["gt", "labels"]
        tables = boxes[labels == TABLE]
        for chair in boxes[labels == CHAIR]:
            yaws.append(float(chair[6]))
            if len(tables) == 0:
                continue
            to_table = tables[:, :2] - chair[:2]
            nearest = to_table[to_table.norm(dim=1).argmin()]
            if nearest.norm() > 1.6:  # a lone chair, not part of a table group
                continue
            front = torch.stack([torch.cos(chair[6]), torch.sin(chair[6])])
            facing.append(float(front @ nearest / nearest.norm()) > 0.5)
    return sum(facing) / max(len(facing), 1), len(facing), torch.tensor(yaws)


def test_unusual_split_turns_chairs_away_from_tables():
    layout, n_layout, layout_yaws = _chair_stats("train")
    unusual, n_unusual, _ = _chair_stats("unusual")
    assert n_layout >= 10 and n_unusual >= 10
    assert layout > 0.8 and unusual < 0.3
    # the orientation bins relative to the room are not only multiples of 90 degrees
    off_axis = torch.remainder(layout_yaws, math.pi / 2)
    near_axis = torch.minimum(off_axis, math.pi / 2 - off_axis) < math.radians(5)
    assert near_axis.float().mean() < 0.5
    assert len(torch.unique(yaw_to_bin(layout_yaws, 4))) == 4


def test_mean_sizes_match_the_generator_and_thin_objects_are_thin():
    ds = ProceduralIndoor("val", 30, seed=0, occlusion=False, density=60.0)  # sizes do not depend on density
    sizes = {k: [] for k in range(len(SCAN2CAD_CLASSES))}
    for i in range(len(ds)):
        td = ds[i]
        for box, label in zip(td["gt", "boxes"], td["gt", "labels"]):
            sizes[int(label)].append(box[3:6])
    for k, rows in sizes.items():
        if len(rows) >= 8:
            mean = torch.stack(rows).mean(0)
            assert torch.allclose(mean, PROCEDURAL_MEAN_SIZES[k], rtol=0.25), SCAN2CAD_CLASSES[k]
    assert PROCEDURAL_MEAN_SIZES[DISPLAY, 0] < 0.3  # depth of a display (panel on a stand)


def test_point_labels_of_a_scene():
    td = ProceduralIndoor("train", 1, seed=9)[0]
    labels = scene_point_labels(td, 4)
    instance = td["instance"]
    fg = instance >= 0
    assert torch.equal(labels["foreground"], fg)
    assert torch.equal(labels["label"][fg], td["gt", "labels"][instance[fg]])
    assert (labels["label"][~fg] == -1).all() and (labels["orientation_bin"][~fg] == -1).all()
    assert torch.equal(labels["orientation_bin"][fg], yaw_to_bin(td["gt", "boxes"][instance[fg], 6], 4))
    assert torch.allclose(labels["vote_target"][fg] + td["points"][fg], td["gt", "boxes"][instance[fg], :3])


def test_bad_arguments_raise_clear_errors():
    with pytest.raises(ValueError, match="unknown split"):
        ProceduralIndoor("test")
    with pytest.raises(ValueError, match="orientation"):
        ProceduralIndoor("train", orientation="random")
    with pytest.raises(ValueError, match="unusual"):
        ProceduralIndoor("unusual", orientation="uniform")
    with pytest.raises(IndexError, match="out of range"):
        ProceduralIndoor("train", 2)[2]


def test_room_orientation_turns_the_same_room_by_a_jitter_or_any_yaw():
    import math

    from eon.geometry.group import wrap_angle

    axes = ProceduralIndoor("val", 4, room_orientation="aligned", room_jitter_degrees=0.0)
    jittered = ProceduralIndoor("val", 4)  # default: aligned, 5 degrees
    turned = ProceduralIndoor("val", 4, room_orientation="random")
    turns = []
    for i in range(4):
        base = axes[i]["gt", "boxes"]
        for other, limit in ((jittered, math.radians(5.0)), (turned, math.pi)):
            boxes = other[i]["gt", "boxes"]
            delta = wrap_angle(boxes[:, 6] - base[:, 6])
            assert torch.allclose(delta, delta[0].expand_as(delta), atol=1e-5)  # one turn of the whole room
            assert float(delta[0].abs()) <= limit + 1e-6
            assert torch.allclose(boxes[:, :2].norm(dim=1), base[:, :2].norm(dim=1), atol=1e-4)  # about the origin
            if other is turned:
                turns.append(float(delta[0]))
    assert max(abs(t) for t in turns) > math.radians(5.0)  # random rooms are not kept near the axes
    with pytest.raises(ValueError, match="room_orientation"):
        ProceduralIndoor("train", room_orientation="tilted")
    with pytest.raises(ValueError, match="room_jitter_degrees"):
        ProceduralIndoor("train", room_jitter_degrees=-1.0)


def test_room_file_cache_gives_the_generated_rooms_and_is_keyed_by_the_settings(tmp_path):
    from eon.data.synthetic.indoor import RoomFileCache

    rooms = ProceduralIndoor("val", 3, seed=4)
    first = RoomFileCache(rooms, tmp_path)
    assert first.path.exists() and len(first) == 3
    class ReadOnly(ProceduralIndoor):
        def generate(self, index):
            raise AssertionError("the cache should have been read, not generated")

    again = RoomFileCache(ReadOnly("val", 3, seed=4), tmp_path)
    for i in range(3):
        _assert_same(again[i], rooms[i])
    other = RoomFileCache(ProceduralIndoor("val", 3, seed=5), tmp_path)
    assert other.path != first.path and not torch.equal(other[0]["points"], again[0]["points"])
    first.path.write_bytes(b"not a torch file")
    with pytest.warns(UserWarning, match="unreadable room cache"):
        mended = RoomFileCache(ProceduralIndoor("val", 3, seed=4), tmp_path)
    assert torch.equal(mended[1]["points"], rooms[1]["points"]) and RoomFileCache(rooms, tmp_path)._read()
