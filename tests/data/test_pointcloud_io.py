"""Point-cloud file reading (.ply/.pcd/.bin/.npy round trips, clear errors) and box wireframe PLYs."""

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from dashboards.scene import class_colors
from eon.data.io.pointcloud import _import_open3d, read_point_cloud, write_box_wireframes_ply

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture
def cloud():
    rng = np.random.default_rng(0)
    return rng.uniform(-3, 3, (200, 3)).astype(np.float32), rng.uniform(0, 1, (200, 3)).astype(np.float32)


def test_npy_and_bin_round_trip_exactly(tmp_path, cloud):
    points, colors = cloud
    np.save(tmp_path / "a.npy", np.concatenate([points, colors], 1).astype(np.float64))
    got, features = read_point_cloud(tmp_path / "a.npy")
    assert got.dtype == np.float32 and features.dtype == np.float32
    np.testing.assert_array_equal(got, points)
    np.testing.assert_array_equal(features, colors)

    np.save(tmp_path / "b.npy", points)
    assert read_point_cloud(tmp_path / "b.npy")[1] is None

    points.tofile(tmp_path / "c.bin")
    got, features = read_point_cloud(tmp_path / "c.bin")
    np.testing.assert_array_equal(got, points)
    assert features is None
    np.concatenate([points, colors[:, :1]], 1).tofile(tmp_path / "d.bin")  # KITTI-style x y z intensity
    got, features = read_point_cloud(tmp_path / "d.bin", num_features=1)
    np.testing.assert_array_equal(got, points)
    np.testing.assert_array_equal(features, colors[:, :1])


@pytest.mark.parametrize("suffix", [".ply", ".pcd"])
def test_open3d_formats_with_and_without_colours(tmp_path, cloud, suffix):
    o3d = _import_open3d()
    points, colors = cloud
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points.astype(np.float64)))
    o3d.io.write_point_cloud(str(tmp_path / f"plain{suffix}"), pcd)
    got, features = read_point_cloud(tmp_path / f"plain{suffix}")
    np.testing.assert_allclose(got, points, atol=1e-6)
    assert got.dtype == np.float32 and features is None

    pcd.colors = o3d.utility.Vector3dVector(colors.astype(np.float64))
    o3d.io.write_point_cloud(str(tmp_path / f"rgb{suffix}"), pcd)
    got, features = read_point_cloud(tmp_path / f"rgb{suffix}")
    np.testing.assert_allclose(got, points, atol=1e-6)
    assert features.shape == (200, 3) and features.min() >= 0 and features.max() <= 1
    np.testing.assert_allclose(features, colors, atol=1 / 255)  # stored as 8-bit colour


def test_errors_name_the_file_and_the_problem(tmp_path, cloud):
    points, _ = cloud
    with pytest.raises(ValueError, match=r"missing\.npy: no such file"):
        read_point_cloud(tmp_path / "missing.npy")
    (tmp_path / "a.xyz").write_text("0 0 0\n")
    with pytest.raises(ValueError, match=r"a\.xyz: unknown point cloud extension '\.xyz'"):
        read_point_cloud(tmp_path / "a.xyz")

    points[:7].tofile(tmp_path / "odd.bin")  # 84 bytes = 7 points of 3, not a whole number of 4-wide rows
    with pytest.raises(ValueError, match=r"odd\.bin: 84 bytes is not a whole number of points of 4 float32"):
        read_point_cloud(tmp_path / "odd.bin", num_features=1)
    np.zeros(0, np.float32).tofile(tmp_path / "empty.bin")
    with pytest.raises(ValueError, match=r"empty\.bin: empty point cloud"):
        read_point_cloud(tmp_path / "empty.bin")

    bad = points.copy()
    bad[[3, 5], 1] = [np.nan, np.inf]
    np.save(tmp_path / "nan.npy", bad)
    with pytest.raises(ValueError, match=r"nan\.npy: 2 of 200 points have NaN/inf coordinates"):
        read_point_cloud(tmp_path / "nan.npy")
    huge = points.copy()
    huge[7] = 1e30
    np.save(tmp_path / "huge.npy", huge)
    with pytest.raises(ValueError, match=r"huge\.npy: coordinates reach 1e\+30 m"):
        read_point_cloud(tmp_path / "huge.npy")
    np.save(tmp_path / "flat.npy", points[:, :2])
    with pytest.raises(ValueError, match=r"flat\.npy: expected a numeric array of shape \[N, >=3\]"):
        read_point_cloud(tmp_path / "flat.npy")
    (tmp_path / "junk.npy").write_bytes(b"not numpy")
    with pytest.raises(ValueError, match=r"junk\.npy: not a numpy \.npy file \(no \.npy header"):
        read_point_cloud(tmp_path / "junk.npy")
    (tmp_path / "junk.ply").write_text("this is not a ply file\n")
    with pytest.raises(ValueError, match=r"junk\.ply: no points could be read"):
        read_point_cloud(tmp_path / "junk.ply")


def _parse_ply(path: Path) -> tuple[dict, np.ndarray, np.ndarray]:
    """(element counts, vertex rows, edge rows) of an ASCII PLY."""
    lines = path.read_text().splitlines()
    assert lines[:2] == ["ply", "format ascii 1.0"]
    end = lines.index("end_header")
    counts = {line.split()[1]: int(line.split()[2]) for line in lines[:end] if line.startswith("element")}
    body = [list(map(float, line.split())) for line in lines[end + 1:]]
    nv = counts["vertex"]
    return counts, np.array(body[:nv]).reshape(nv, 6), np.array(body[nv:]).reshape(counts["edge"], 5)


def test_wireframes_ply_corners_edges_and_colours(tmp_path):
    boxes = np.array([[1.0, 2.0, 0.5, 2.0, 1.0, 1.0, math.pi / 2], [0.0, 0.0, 1.0, 0.4, 0.6, 2.0, 0.3]], np.float32)
    names = ["chair", "table", "bed"]
    path = write_box_wireframes_ply(tmp_path / "sub" / "boxes.ply", boxes, [2, 0], names)
    counts, vertices, edges = _parse_ply(path)
    assert counts == {"vertex": 16, "edge": 24}
    # yaw 90 degrees turns the 2 m x-size along y: corners are (1 +- 0.5, 2 +- 1, 0.5 +- 0.5)
    expected = {(x, y, z) for x in (0.5, 1.5) for y in (1.0, 3.0) for z in (0.0, 1.0)}
    assert {tuple(np.round(v, 5)) for v in vertices[:8, :3]} == expected
    colours = class_colors(len(names))
    assert (vertices[:8, 3:] == colours[2]).all() and (vertices[8:, 3:] == colours[0]).all()
    assert (edges[:12, 2:] == colours[2]).all()
    # every edge joins two corners of its own box; per box 4 edges of each of the three sizes
    index = edges[:, :2].astype(int)
    assert (index[:12] < 8).all() and ((index[12:] >= 8) & (index[12:] < 16)).all()
    for k, box in enumerate(boxes):
        rows = index[12 * k: 12 * (k + 1)]
        lengths = np.linalg.norm(vertices[rows[:, 0], :3] - vertices[rows[:, 1], :3], axis=1)
        np.testing.assert_allclose(np.sort(lengths), np.sort(np.repeat(box[3:6], 4)), atol=1e-5)
        assert len({tuple(sorted(r)) for r in rows}) == 12

    # open3d reads it back as a coloured line set
    o3d = _import_open3d()
    lines = o3d.io.read_line_set(str(path))
    assert np.asarray(lines.points).shape == (16, 3) and np.asarray(lines.lines).shape == (24, 2)

    empty = write_box_wireframes_ply(tmp_path / "none.ply", np.zeros((0, 7)), [], names)
    assert _parse_ply(empty)[0] == {"vertex": 0, "edge": 0}


def test_wireframes_reject_bad_boxes_and_labels(tmp_path):
    box = np.array([[0, 0, 0, 1, 1, 1, 0]], np.float32)
    with pytest.raises(ValueError, match=r"b\.ply: labels must be in \[0, 1\]"):
        write_box_wireframes_ply(tmp_path / "b.ply", box, [5], ["chair", "table"])
    with pytest.raises(ValueError, match=r"b\.ply: 1 boxes but 2 labels"):
        write_box_wireframes_ply(tmp_path / "b.ply", box, [0, 1], ["chair", "table"])
    with pytest.raises(ValueError, match=r"b\.ply: box 0 has a size <= 0"):
        write_box_wireframes_ply(tmp_path / "b.ply", box * 0, [0], ["chair", "table"])


def test_importing_the_reader_stays_light():
    code = (
        "import sys, eon.data.io.pointcloud, eon.predict\n"
        "heavy = [m for m in ('rerun', 'open3d', 'zenoh') if m in sys.modules]\n"
        "assert not heavy, heavy"
    )
    subprocess.run([sys.executable, "-c", code], check=True, cwd=REPO)


def test_npz_clouds_hold_points_or_a_single_array(tmp_path, cloud):
    points, colors = cloud
    data = np.concatenate([points, colors], 1)
    np.savez(tmp_path / "named.npz", points=data, other=np.zeros(3))
    np.savez(tmp_path / "single.npz", anything=points)
    np.savez(tmp_path / "two.npz", a=points, b=points)
    got, features = read_point_cloud(tmp_path / "named.npz")
    np.testing.assert_array_equal(got, points)
    np.testing.assert_array_equal(features, colors)
    assert read_point_cloud(tmp_path / "single.npz")[1] is None
    with pytest.raises(ValueError, match=r"two\.npz: a .npz cloud needs an array named 'points' or a single array, got a, b"):
        read_point_cloud(tmp_path / "two.npz")


def test_the_distance_limit_is_in_metres_whatever_the_file_units(tmp_path):
    """A 200 m room in millimetres (2e5 mm) is fine; 2e8 mm (200 km) is refused in its own units."""
    room = np.random.default_rng(0).uniform(0, 2e5, size=(100, 3)).astype(np.float32)
    room[0, 0] = 2e5  # the farthest coordinate: 200 m
    np.save(tmp_path / "room_mm.npy", room)
    points, _ = read_point_cloud(tmp_path / "room_mm.npy", units="mm")
    assert points.shape == (100, 3)
    with pytest.raises(ValueError, match=r"room_mm\.npy: coordinates reach 2e\+05 m;"):
        read_point_cloud(tmp_path / "room_mm.npy")  # the same file read as metres
    np.save(tmp_path / "far_mm.npy", room * 1000)
    with pytest.raises(ValueError, match=r"far_mm\.npy: coordinates reach 2e\+08 mm \(2e\+05 m\)"):
        read_point_cloud(tmp_path / "far_mm.npy", units="mm")
