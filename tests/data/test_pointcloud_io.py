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
    with pytest.raises(ValueError, match=r"junk\.ply: not a PLY file"):
        read_point_cloud(tmp_path / "junk.ply")
    (tmp_path / "junk.pcd").write_text("this is not a pcd file\n")
    with pytest.raises(ValueError, match=r"junk\.pcd: not a PCD file"):
        read_point_cloud(tmp_path / "junk.pcd")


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


def _write_ply(path: Path, table: np.ndarray, fmt: str = "binary_little_endian", count: int | None = None,
               before: str = "", after: str = "", body_before: bytes = b"", body_after: bytes = b"") -> Path:
    """A PLY whose vertex element is the structured array ``table`` (its field names and types,
    in order); ``count`` overrides the declared vertex count; ``before``/``after``: header text of
    other elements, ``body_before``/``body_after`` their data."""
    names = {"u1": "uchar", "u2": "ushort", "i4": "int", "f4": "float", "f8": "double"}
    props = "".join(f"property {names[table.dtype[n].str[1:]]} {n}\n" for n in table.dtype.names)
    header = (f"ply\nformat {fmt} 1.0\n{before}element vertex {len(table) if count is None else count}\n"
              f"{props}{after}end_header\n")
    if fmt == "ascii":
        body = "".join(" ".join(repr(v.item()) for v in row) + "\n" for row in table).encode()
    else:
        order = ">" if fmt == "binary_big_endian" else "<"
        packed = np.zeros(len(table), [(name, table.dtype[name].newbyteorder(order)) for name in table.dtype.names])
        for name in table.dtype.names:
            packed[name] = table[name]
        body = packed.tobytes()
    path.write_bytes(header.encode() + body_before + body + body_after)
    return path


def _table(points: np.ndarray, colors: np.ndarray | None = None, order: str = "xyz", **extra) -> np.ndarray:
    """A structured vertex table of ``points`` [N,3] float32 (fields in ``order``), uint8 colours
    and ``extra`` columns."""
    columns = {axis: points[:, "xyz".index(axis)] for axis in order}
    columns.update(extra)
    if colors is not None:
        columns.update(zip(("red", "green", "blue"), np.round(colors * 255).astype(np.uint8).T))
    table = np.zeros(len(points), dtype=[(name, column.dtype) for name, column in columns.items()])
    for name, column in columns.items():
        table[name] = column
    return table


@pytest.mark.parametrize("fmt", ["binary_little_endian", "ascii"])
def test_a_ply_shorter_than_its_header_is_refused(tmp_path, cloud, fmt):
    points, colors = cloud
    table = _table(points, colors)
    path = _write_ply(tmp_path / "short.ply", table, fmt, count=300)
    with pytest.raises(ValueError, match=r"short\.ply: truncated PLY: header says 300 vertices"):
        read_point_cloud(path)


def test_a_ply_declaring_a_huge_count_is_refused_before_allocating(tmp_path):
    import tracemalloc

    points = np.random.default_rng(1).uniform(-3, 3, (30_000, 3)).astype(np.float32)
    for fmt in ("binary_little_endian", "ascii"):
        path = _write_ply(tmp_path / f"huge_{fmt}.ply", _table(points), fmt, count=100_000_000)
        tracemalloc.start()
        with pytest.raises(ValueError, match=rf"huge_{fmt}\.ply: truncated PLY: header says 100000000 vertices"):
            read_point_cloud(path)
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        assert peak < 100e6, f"{fmt}: {peak / 1e6:.0f} MB allocated"


@pytest.mark.parametrize("fmt", ["binary_little_endian", "binary_big_endian", "ascii"])
def test_ply_vertex_properties_are_read_by_name(tmp_path, cloud, fmt):
    points, colors = cloud
    intensity = np.linspace(0, 1, len(points), dtype=np.float32)
    plain = _write_ply(tmp_path / "xyz.ply", _table(points, colors), fmt)
    shuffled = _write_ply(tmp_path / "zyx.ply", _table(points, colors, order="zyx", intensity=intensity)[
        ["intensity", "blue", "z", "red", "y", "green", "x"]], fmt)
    for path in (plain, shuffled):
        got, features = read_point_cloud(path)
        np.testing.assert_array_equal(got, points)
        np.testing.assert_array_equal(features, (np.round(colors * 255) / 255).astype(np.float32))


def test_ply_colours_may_be_diffuse_16_bit_or_float(tmp_path, cloud):
    points, colors = cloud
    expected = (np.round(colors * 255) / 255).astype(np.float32)
    table = _table(points, colors)
    table.dtype.names = ("x", "y", "z", "diffuse_red", "diffuse_green", "diffuse_blue")
    got, features = read_point_cloud(_write_ply(tmp_path / "diffuse.ply", table))
    np.testing.assert_array_equal(got, points)
    np.testing.assert_array_equal(features, expected)

    red, green, blue = np.round(colors * 65535).astype(np.uint16).T
    wide = _table(points, order="xyz", red=red, green=green, blue=blue)
    np.testing.assert_allclose(read_point_cloud(_write_ply(tmp_path / "u16.ply", wide))[1], colors, atol=1 / 65535)
    loud = colors * 1.5 - 0.2
    floats = _table(points, order="xyz", red=loud[:, 0], green=loud[:, 1], blue=loud[:, 2])
    np.testing.assert_array_equal(read_point_cloud(_write_ply(tmp_path / "f.ply", floats))[1], np.clip(loud, 0, 1))


def test_ply_elements_around_the_vertices(tmp_path, cloud):
    """Fixed-size elements before the vertices are skipped, faces after them ignored; a binary
    list element before them cannot be skipped without reading it, and is refused."""
    points, colors = cloud
    table = _table(points, colors)
    faces = "element face 2\nproperty list uchar int vertex_indices\n"
    face_rows = b"".join(np.uint8(3).tobytes() + np.array(face, "<i4").tobytes() for face in ([0, 1, 2], [1, 2, 0]))
    camera = "element camera 1\nproperty float fx\nproperty float fy\n"
    path = _write_ply(tmp_path / "mesh.ply", table, before=camera, after=faces,
                      body_before=np.array([500.0, 500.0], "<f4").tobytes(), body_after=face_rows)
    got, features = read_point_cloud(path)
    np.testing.assert_array_equal(got, points)
    ascii_path = _write_ply(tmp_path / "mesh_ascii.ply", table, "ascii", before=faces + camera,
                            body_before=b"3 0 1 2\n3 1 2 0\n500 500\n", body_after=b"")
    np.testing.assert_array_equal(read_point_cloud(ascii_path)[0], points)
    refused = _write_ply(tmp_path / "faces_first.ply", table, before=faces, body_before=face_rows)
    with pytest.raises(ValueError, match=r"faces_first\.ply: .*'face'.* list propert"):
        read_point_cloud(refused)


def test_clouds_written_by_open3d_read_back_exactly(tmp_path, cloud):
    o3d = _import_open3d()
    points, colors = cloud
    legacy = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points.astype(np.float64)))
    legacy.colors = o3d.utility.Vector3dVector(colors.astype(np.float64))
    tensor = o3d.t.geometry.PointCloud(o3d.core.Tensor(points.astype(np.float64)))
    tensor.point.colors = o3d.core.Tensor(colors.astype(np.float64))
    written = []
    for suffix in (".ply", ".pcd"):
        for mode in ("ascii", "binary", "compressed"):
            path = tmp_path / f"legacy_{mode}{suffix}"
            o3d.io.write_point_cloud(str(path), legacy, write_ascii=mode == "ascii", compressed=mode == "compressed")
            written.append(path)
    for mode in ("ascii", "binary", "compressed"):
        path = tmp_path / f"tensor64_{mode}.pcd"
        o3d.t.io.write_point_cloud(str(path), tensor, write_ascii=mode == "ascii", compressed=mode == "compressed")
        written.append(path)
    assert b"SIZE 8 8 8" in (tmp_path / "tensor64_binary.pcd").read_bytes()[:300]
    eight_bit = (np.round(colors * 255) / 255).astype(np.float32)
    for path in written:
        got, features = read_point_cloud(path)
        assert got.dtype == np.float32 and features.dtype == np.float32, path.name
        if path.name == "legacy_ascii.ply":  # open3d writes 6 significant digits: what open3d itself reads back
            np.testing.assert_array_equal(got, np.asarray(o3d.io.read_point_cloud(str(path)).points, np.float32))
        else:
            np.testing.assert_array_equal(got, points, err_msg=path.name)
        np.testing.assert_array_equal(features, eight_bit, err_msg=path.name)


def test_a_double_precision_pcd_is_not_read_as_zeros(tmp_path, cloud):
    points, _ = cloud
    header = ("# .PCD v0.7\nVERSION 0.7\nFIELDS x y z\nSIZE 8 8 8\nTYPE F F F\nCOUNT 1 1 1\n"
              f"WIDTH {len(points)}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {len(points)}\nDATA binary\n")
    (tmp_path / "f64.pcd").write_bytes(header.encode() + points.astype("<f8").tobytes())
    got, features = read_point_cloud(tmp_path / "f64.pcd")
    np.testing.assert_array_equal(got, points)
    assert features is None


def test_pcd_fields_sizes_and_counts_come_from_its_header(tmp_path, cloud):
    points, colors = cloud
    rgb = (np.round(colors * 255).astype(np.uint32) * [1 << 16, 1 << 8, 1]).sum(1).astype(np.uint32)
    fields = [("intensity", "<f4"), ("rgb", "<f4"), ("z", "<f8"), ("_", "u1", (3,)), ("y", "<f4"), ("x", "<f4")]
    table = np.zeros(len(points), fields)
    table["intensity"], table["rgb"] = 0.5, rgb.view("<f4")
    table["x"], table["y"], table["z"] = points.T
    head = ("VERSION 0.7\nFIELDS intensity rgb z _ y x\nSIZE 4 4 8 1 4 4\nTYPE F F F U F F\nCOUNT 1 1 1 3 1 1\n"
            "WIDTH {n}\nHEIGHT 1\nPOINTS {n}\nDATA {data}\n")
    path = tmp_path / "fields.pcd"
    path.write_bytes(head.format(n=len(points), data="binary").encode() + table.tobytes())
    got, features = read_point_cloud(path)
    np.testing.assert_array_equal(got, points)
    np.testing.assert_array_equal(features, (np.round(colors * 255) / 255).astype(np.float32))

    path.write_bytes(head.format(n=len(points) + 5, data="binary").encode() + table.tobytes())
    with pytest.raises(ValueError, match=r"fields\.pcd: truncated PCD: header says 205 points"):
        read_point_cloud(path)
    path.write_bytes(head.format(n=100_000_000, data="binary").encode() + table.tobytes())
    with pytest.raises(ValueError, match=r"fields\.pcd: truncated PCD: header says 100000000 points"):
        read_point_cloud(path)
    rows = "".join(f"0.5 {r!r} {z!r} 0 0 0 {y!r} {x!r}\n"
                   for r, (x, y, z) in zip(rgb.view("<f4").tolist(), points.tolist()))
    path.write_text(head.format(n=len(points), data="ascii") + rows)
    got, features = read_point_cloud(path)
    np.testing.assert_array_equal(got, points)
    np.testing.assert_array_equal(features, (np.round(colors * 255) / 255).astype(np.float32))
    opaque = rgb | np.uint32(0xFF000000)  # PCL writes the integer: as a float it is NaN
    path.write_text(head.format(n=len(points), data="ascii")
                    + rows.replace(" ".join(rows.split()[:2]), "0.5 " + str(opaque[0]), 1))
    np.testing.assert_array_equal(read_point_cloud(path)[1][0], (np.round(colors[0] * 255) / 255).astype(np.float32))
    path.write_text(head.format(n=len(points) + 1, data="ascii") + rows)
    with pytest.raises(ValueError, match=r"fields\.pcd: truncated PCD: header says 201 points, the body has 200 rows"):
        read_point_cloud(path)


def test_bad_pcd_headers_are_named(tmp_path):
    good = ("VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 2\nHEIGHT 1\nPOINTS 2\n"
            "DATA ascii\n0 0 0\n1 1 1\n")
    cases = {
        "no_z": (good.replace("FIELDS x y z", "FIELDS x y w"), r"no 'z' field"),
        "sizes": (good.replace("SIZE 4 4 4", "SIZE 4 4"), r"SIZE has 2 values for 3 fields"),
        "type": (good.replace("TYPE F F F", "TYPE F F Q"), r"unsupported PCD field type 'Q' of size 4"),
        "points": (good.replace("POINTS 2", "POINTS 3"), r"POINTS 3 is not WIDTH x HEIGHT = 2"),
        "data": (good.replace("DATA ascii", "DATA zip"), r"unsupported PCD DATA 'zip'"),
        "text": ("hello\n", r"not a PCD file"),
    }
    for name, (text, message) in cases.items():
        (tmp_path / f"{name}.pcd").write_text(text)
        with pytest.raises(ValueError, match=rf"{name}\.pcd: .*{message}"):
            read_point_cloud(tmp_path / f"{name}.pcd")


def test_a_transposed_array_is_refused(tmp_path, cloud):
    points, _ = cloud
    np.save(tmp_path / "t.npy", np.random.default_rng(0).uniform(-3, 3, (3, 30_000)).astype(np.float32))
    message = r"t\.npy: looks transposed \(\[3, 30000\]\): points must be rows; save arr\.T"
    with pytest.raises(ValueError, match=message):
        read_point_cloud(tmp_path / "t.npy")
    np.savez(tmp_path / "t.npz", points=points.T.copy())
    with pytest.raises(ValueError, match=r"t\.npz: looks transposed \(\[3, 200\]\)"):
        read_point_cloud(tmp_path / "t.npz")
    np.save(tmp_path / "wide.npy", np.random.default_rng(0).uniform(-3, 3, (40, 20)).astype(np.float32))
    assert read_point_cloud(tmp_path / "wide.npy")[1].shape == (40, 17)  # more rows than columns: a cloud


@pytest.mark.parametrize("suffix", [".npy", ".bin", ".ply", ".pcd"])
def test_a_cloud_of_identical_points_is_refused(tmp_path, suffix):
    points = np.tile(np.float32([[1.5, -2.0, 0.25]]), (500, 1))
    path = tmp_path / f"same{suffix}"
    if suffix in (".ply", ".pcd"):
        o3d = _import_open3d()
        cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points.astype(np.float64)))
        o3d.io.write_point_cloud(str(path), cloud)
    elif suffix == ".npy":
        np.save(path, points)
    else:
        points.tofile(path)
    with pytest.raises(ValueError, match=r"same\.\w+: all 500 points are the same point \(1\.5, -2, 0\.25\)"):
        read_point_cloud(path)


def test_complex_and_object_arrays_are_refused_by_what_they_hold(tmp_path, cloud):
    import warnings

    points, _ = cloud
    np.save(tmp_path / "complex.npy", points.astype(np.complex64) * 1j + points)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(ValueError, match=r"complex\.npy: holds complex numbers \(complex64\)"):
            read_point_cloud(tmp_path / "complex.npy")
    np.save(tmp_path / "object.npy", np.array([[1, 2, 3], [4, 5, "x"]], dtype=object), allow_pickle=True)
    with pytest.raises(ValueError, match=r"object\.npy: holds pickled Python objects \(dtype object\)") as err:
        read_point_cloud(tmp_path / "object.npy")
    assert "damaged" not in str(err.value)
    np.savez(tmp_path / "object.npz", points=np.array([[1, 2, 3]], dtype=object))
    with pytest.raises(ValueError, match=r"object\.npz: its array 'points' holds pickled Python objects"):
        read_point_cloud(tmp_path / "object.npz")


def test_bad_ply_headers_and_rows_are_named(tmp_path):
    head = "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\n"
    cases = {
        "format": (head.replace("ascii", "binary_middle_endian") + "end_header\n", r"unsupported PLY format"),
        "count": (head.replace("vertex 2", "vertex 1e8") + "end_header\n", r"bad element count '1e8'"),
        "twice": (head + "property float x\nend_header\n", r"PLY element 'vertex' declares property 'x' twice"),
        "list": (head + "property list uchar int idx\nend_header\n", r"list properties in the PLY vertex element"),
        "no_end": (head, r"not a PLY file \(no 'end_header'"),
        "short_row": (head + "end_header\n1 2 3\n1 2\n", r"bad ascii PLY vertex data \(the number of columns changed "
                      r"from 3 to 2 at row 2\)$"),
        "wide": (head + "end_header\n1 2 3 4\n1 2 3 4\n", r"ascii PLY vertex rows have 4 values, the header declares 3"),
        "int_colours": (head + "property int red\nproperty int green\nproperty int blue\nend_header\n"
                        "1 2 3 1 1 1\n1 2 4 1 1 1\n", r"PLY colours of type int32 are not supported"),
    }
    for name, (text, message) in cases.items():
        (tmp_path / f"{name}.ply").write_text(text)
        with pytest.raises(ValueError, match=rf"{name}\.ply: {message}"):
            read_point_cloud(tmp_path / f"{name}.ply")
