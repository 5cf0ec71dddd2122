"""ProceduralIndoor(view="single"): one Kinect-like depth frame of a procedural room (SUN RGB-D-like).

The frustum and range, occlusion by nearer surfaces (a constructed wall, and the tile culling
against casting every surface at every ray), Kinect's depth noise, amodal boxes in the upright
camera frame, determinism, the full view unchanged, and the settings refused.
"""

import hashlib
import math

import numpy as np
import pytest
import torch

from eon.config import ConfigError
from eon.data import ProceduralIndoor
from eon.data.synthetic.indoor import RoomFileCache
from eon.data.synthetic.indoor import camera as camera_module
from eon.data.synthetic.indoor.camera import KINECT_IMAGE, DepthCamera, _Surfaces, kinect_depth_sigma
from eon.data.synthetic.indoor.shapes import _Shape
from eon.geometry.boxes import points_in_boxes
from eon.geometry.group import wrap_angle


def _frame(split="val", index=0, **kwargs):
    ds = ProceduralIndoor(split, index + 1, seed=0, view="single", **kwargs)
    return ds[index], ds.camera(index)


@pytest.mark.parametrize("split, index", [("val", 0), ("val", 1), ("unusual", 2)])
def test_every_point_is_in_the_frustum_and_range_and_every_object_in_its_box(split, index):
    td, cam = _frame(split, index)
    points, instance, boxes = td["points"], td["instance"], td["gt", "boxes"]
    local = cam.upright_to_camera(points.double().numpy())  # x right, y depth, z the image's up
    depth = local[:, 1]
    near, far = cam.depth_range
    assert depth.min() >= near - 1e-4 and depth.max() <= far + 1e-4
    assert np.abs(local[:, 0] / depth).max() <= math.tan(cam.fov[0] / 2) + 1e-6
    assert np.abs(local[:, 2] / depth).max() <= math.tan(cam.fov[1] / 2) + 1e-6
    assert 1.0 <= cam.position[2] <= 1.6 and math.radians(5) <= cam.pitch <= math.radians(20)
    # the upright frame: origin at the camera, z up, so the floor lies at minus the camera's height
    floor = points[instance == -1, 2]
    assert abs(float(torch.quantile(floor, 0.01)) + cam.position[2]) < 0.05
    assert 15_000 <= points.shape[0] <= camera_module.VIEW_RAYS and points.dtype == torch.float32
    assert 1 <= boxes.shape[0] <= 12 and (boxes[:, 6] >= -math.pi).all() and (boxes[:, 6] < math.pi).all()
    assert torch.bincount(instance[instance >= 0], minlength=boxes.shape[0]).min() >= 30
    fg = torch.nonzero(instance >= 0)[:, 0]
    assert bool(points_in_boxes(points, boxes)[fg, instance[fg]].all())


def _wall_and_object(wall: bool) -> _Surfaces:
    """A 1 m wide wall 2 m ahead of a camera at (0, 0, 1) looking along +y (owner 0), and a
    2 m wide, 4 m tall closed box 3-3.5 m ahead (owner 1)."""
    background, thing = _Shape(), _Shape()
    if wall:
        background.box((-0.5, 2.0, 0.0), (0.5, 2.1, 2.0), "y")  # its -y face, towards the camera
    else:
        background.box((-0.5, 20.0, 0.0), (0.5, 20.1, 0.1), "Y")  # far away, facing away: never seen
    thing.box((-1.0, 3.0, -1.0), (1.0, 3.5, 3.0))
    return _Surfaces([background, thing], np.zeros((2, 3)))


def _camera(pitch=0.0) -> DepthCamera:
    return DepthCamera([0.0, 0.0, 1.0], math.pi / 2, pitch, (math.radians(57.0), math.radians(43.0)), (0.4, 4.5))


def test_a_nearer_wall_hides_what_is_behind_it_and_back_faces_are_not_seen():
    cam, pixels = _camera(), np.arange(0, KINECT_IMAGE[0] * KINECT_IMAGE[1], 7)
    depth, owner, dirs = cam.cast(_wall_and_object(wall=True), pixels)
    at_wall = dirs * 2.0 + cam.position  # where each ray crosses the wall's plane y = 2
    behind = (np.abs(at_wall[:, 0]) < 0.499) & (at_wall[:, 2] > 0.001) & (at_wall[:, 2] < 1.999)
    beside = (np.abs(at_wall[:, 0]) > 0.501) | (at_wall[:, 2] < -0.001) | (at_wall[:, 2] > 2.001)
    assert behind.sum() > 1000 and beside.sum() > 1000
    assert (owner[behind] == 0).all() and np.allclose(depth[behind], 2.0)  # the wall, never the box behind it
    on_box = beside & (np.abs(dirs[:, 0] * 3.0) < 0.999)  # rays reaching the box's front face (x in [-1, 1])
    assert on_box.sum() > 500 and (owner[on_box] == 1).all()
    assert np.allclose(depth[on_box], 3.0)  # the box's front face, not its back face at 3.5 m
    # without the wall the same rays reach the box; a face turned away is never hit
    depth, owner, _ = cam.cast(_wall_and_object(wall=False), pixels)
    assert (owner[behind] == 1).all() and np.allclose(depth[behind], 3.0) and not (owner == 0).any()


def test_tile_culling_finds_the_first_surface_of_casting_every_surface_at_every_ray(monkeypatch):
    ds = ProceduralIndoor("val", 3, seed=0, view="single")
    culled, every = [], []
    cast = DepthCamera.cast

    def both(self, surfaces, pixels):
        some = pixels[::6]  # every surface at every ray costs (surfaces x rays): a sixth of the frame's rays
        culled.append(cast(self, surfaces, some))
        with monkeypatch.context() as m:
            count = len(surfaces.owners())
            m.setattr(DepthCamera, "_pairs", lambda s, surf, p: (np.repeat(np.arange(count), len(p)),
                                                                 np.tile(np.arange(len(p)), count)))
            every.append(cast(self, surfaces, some))
        return cast(self, surfaces, pixels)

    monkeypatch.setattr(DepthCamera, "cast", both)
    for i in (0, 2):
        ds[i]
    assert culled and len(culled) == len(every)
    for (depth_a, owner_a, _), (depth_b, owner_b, _) in zip(culled, every):
        assert np.array_equal(depth_a, depth_b) and np.array_equal(owner_a, owner_b)
        assert np.isfinite(depth_a).mean() > 0.2


def test_depth_noise_follows_the_kinect_model():
    rng = np.random.default_rng(0)
    for distance in (1.0, 4.0):
        wall = _Shape()
        wall.box((-5.0, distance, -5.0), (5.0, distance + 0.1, 5.0), "y")  # 10 m square, facing the camera
        surfaces = _Surfaces([wall], np.zeros((1, 3)))
        cam = _camera()
        pixels = rng.choice(KINECT_IMAGE[0] * KINECT_IMAGE[1], 20_000, replace=False)
        depth, owner, dirs = cam.cast(surfaces, pixels)
        assert np.allclose(depth, distance)
        points, _ = cam.measure(rng, depth, owner, dirs, np.zeros((0, 7)))
        error = points[:, 1] - distance
        sigma = kinect_depth_sigma(distance)
        assert abs(error.std() / sigma - 1) < 0.05 and abs(error.mean()) < 0.05 * sigma
    assert kinect_depth_sigma(4.0) > 10 * kinect_depth_sigma(1.0)


def test_boxes_are_the_rooms_amodal_boxes_in_the_upright_camera_frame():
    room = ProceduralIndoor("val", 3, seed=0, occlusion=False, room_jitter_degrees=0.0)
    for i in (0, 1):
        td, cam = _frame("val", i)
        full = room[i]  # the same room and objects, in the room frame (walls on the axes)
        c, s = math.cos(cam.frame_yaw), math.sin(cam.frame_yaw)
        centre = full["gt", "boxes"][:, :3].double().numpy() - cam.position
        centre[:, :2] = centre[:, :2] @ np.array([[c, -s], [s, c]]).T
        yaw = wrap_angle(full["gt", "boxes"][:, 6].double() + cam.frame_yaw)
        for box, label in zip(td["gt", "boxes"].double(), td["gt", "labels"]):
            same = (full["gt", "labels"] == label) & (full["gt", "boxes"][:, 3:6].double() - box[3:6]).abs().lt(1e-5).all(1)
            assert same.sum() >= 1
            k = int(torch.nonzero(same)[0, 0])
            assert np.allclose(centre[k], box[:3].numpy(), atol=1e-4)
            assert abs(float(wrap_angle(yaw[k] - box[6]))) < 1e-4
    # the walls stand at the camera's yaw: over rooms, their yaw in the frame is anything, not near 0
    turns = [math.degrees(ProceduralIndoor("train", 12, seed=1, view="single").camera(i).frame_yaw) for i in range(6)]
    assert max(abs((t + 45) % 90 - 45) for t in turns) > 15


def test_same_split_seed_index_gives_the_same_frame():
    a, cam = _frame("train", 1)
    b, again = _frame("train", 1)
    for key in a.keys(include_nested=True, leaves_only=True):
        assert torch.equal(a[key], b[key]), key
    assert np.array_equal(cam.position, again.position) and cam.heading == again.heading
    for other in (ProceduralIndoor("train", 3, seed=0, view="single")[2], _frame("val", 1)[0],
                  ProceduralIndoor("train", 3, seed=1, view="single")[1]):
        assert other["points"].shape != a["points"].shape or not torch.equal(other["points"], a["points"])


def _fingerprint(td) -> str:
    """A hash of the scene with coordinates rounded to 0.1 mm (last-bit libm differences aside)."""
    digest = hashlib.sha256()
    for key in ("points", ("gt", "boxes")):
        digest.update(np.round(td[key].double().numpy() * 1e4).astype(np.int64).tobytes())
    for key in ("instance", ("gt", "labels"), ("gt", "symmetry")):
        digest.update(td[key].numpy().astype(np.int64).tobytes())
    return digest.hexdigest()[:16]


@pytest.mark.parametrize("split, kwargs, index, expected", [
    ("train", {}, 0, "3c1b15ba4fefbed1"),
    ("unusual", {}, 1, "0e3be5e3e3d47f25"),
    ("val", {"orientation": "uniform", "room_orientation": "random"}, 2, "30932c90bd0fbe34"),
])
def test_the_full_view_is_unchanged(split, kwargs, index, expected):
    """Fingerprints of the full view recorded with the generator before the single view existed."""
    td = ProceduralIndoor(split, 3, seed=0, **kwargs)[index]
    assert _fingerprint(td) == expected
    same = ProceduralIndoor(split, 3, seed=0, view="full", **kwargs)[index]
    assert torch.equal(same["points"], td["points"]) and torch.equal(same["gt", "boxes"], td["gt", "boxes"])


def test_room_file_cache_keeps_full_and_single_rooms_apart(tmp_path):
    full = RoomFileCache(ProceduralIndoor("val", 1, seed=0), tmp_path)
    single = RoomFileCache(ProceduralIndoor("val", 1, seed=0, view="single"), tmp_path)
    assert full.path != single.path and len(list(tmp_path.glob("val-*.pt"))) == 2
    assert torch.equal(single[0]["points"], ProceduralIndoor("val", 1, seed=0, view="single")[0]["points"])


def test_settings_without_meaning_in_the_single_view_are_refused():
    with pytest.raises(ValueError, match="unknown view 'partial'"):
        ProceduralIndoor("val", view="partial")
    for kwargs, named in (({"room_orientation": "random"}, "room_orientation='random'"),
                          ({"room_jitter_degrees": 0.0}, "room_jitter_degrees=0.0"),
                          ({"noise": 0.02}, "noise=0.02"), ({"density": 100.0}, "density=100.0")):
        with pytest.raises(ValueError, match=f"does not use {named}"):
            ProceduralIndoor("val", view="single", **kwargs)
        ProceduralIndoor("val", **kwargs)  # the full view's own settings
    with pytest.raises(ValueError, match="occlusion=False has no single view"):
        ProceduralIndoor("val", view="single", occlusion=False)
    with pytest.raises(ValueError, match="fov_degrees"):
        ProceduralIndoor("val", view="single", fov_degrees=(57.0, 0.0))
    with pytest.raises(ValueError, match="depth_range"):
        ProceduralIndoor("val", view="single", depth_range=(4.5, 0.4))
    with pytest.raises(ValueError, match="no depth camera"):
        ProceduralIndoor("val", 1).camera(0)


def test_the_single_view_configs_and_their_validation():
    from eon.data.datasets import DATASETS
    from eon.experiment import load_experiment

    for name, detector in (("procedural_single_eon_votenet", "eon_votenet"), ("procedural_single_votenet", "votenet")):
        config = load_experiment(name, ["data.procedural.cache=false"])
        assert config.data.procedural.view == "single" and config.model.detector == detector
        assert config.data.augment.rotate_degrees == 30.0 and not config.data.augment.flip_y  # VoteNet's SUN RGB-D
        assert config.data.num_points == load_experiment("procedural_eon_votenet").data.num_points  # the same budget
        scenes = DATASETS["procedural"].scenes(config.data, "unusual")
        assert isinstance(scenes, ProceduralIndoor) and scenes.view == "single" and scenes.split == "unusual"
    assert load_experiment("procedural_votenet").data.procedural.view == "full"
    with pytest.raises(ConfigError, match="'data.procedural.view' must be one of 'full', 'single'"):
        load_experiment("procedural_votenet", ["data.procedural.view=partial"])
    with pytest.raises(ConfigError, match=r"data\.procedural: .*does not use room_orientation='random'"):
        load_experiment("procedural_single_votenet", ["data.procedural.room_orientation=random"])
    with pytest.raises(ConfigError, match="occlusion=False has no single view"):
        load_experiment("procedural_single_votenet", ["data.procedural.occlusion=false"])
