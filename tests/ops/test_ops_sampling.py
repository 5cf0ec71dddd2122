import numpy as np
import pytest
import torch
from ops_clouds import ALL_CLOUDS, duplicate_cloud, random_cloud, room_cloud

from eon.geometry.group import rotate_points_by_element
from eon.ops import farthest_point_sample


def reference_fps(points: np.ndarray, n: int) -> np.ndarray:
    """Plain float64 FPS of one cloud (first maximum wins)."""
    min_d = np.full(len(points), np.inf)
    picks = [0]
    for _ in range(n - 1):
        min_d = np.minimum(min_d, ((points - points[picks[-1]]) ** 2).sum(1))
        picks.append(int(np.argmax(min_d)))
    return np.array(picks)


@pytest.mark.parametrize("cloud", list(ALL_CLOUDS))
def test_torch_and_fast_paths_pick_identical_indices(cloud):
    xyz = ALL_CLOUDS[cloud]()
    n = min(400, xyz.shape[1])
    a = farthest_point_sample(xyz, n, backend="torch")
    b = farthest_point_sample(xyz, n, backend="fast")
    assert a.dtype == b.dtype == torch.long and a.shape == (xyz.shape[0], n)
    assert torch.equal(a, b)
    assert torch.equal(farthest_point_sample(xyz, n), b)  # auto on float32 CPU = fast


def test_agrees_with_float64_reference_and_starts_at_zero():
    xyz = random_cloud(batch=2, num=800)
    idx = farthest_point_sample(xyz, 100)
    for b in range(2):
        np.testing.assert_array_equal(idx[b].numpy(), reference_fps(xyz[b].double().numpy(), 100))
    assert (idx[:, 0] == 0).all()
    assert all(len(set(row.tolist())) == 100 for row in idx)


@pytest.mark.parametrize("backend", ["torch", "fast"])
@pytest.mark.parametrize("cloud", ["room", "grid", "duplicates"])
def test_same_indices_on_a_scene_rotated_by_c4(backend, cloud):
    xyz = ALL_CLOUDS[cloud]()
    idx = farthest_point_sample(xyz, 200, backend=backend)
    for k in (1, 2, 3):
        rotated = rotate_points_by_element(xyz, k, 4)
        assert torch.equal(farthest_point_sample(rotated, 200, backend=backend), idx)


@pytest.mark.parametrize("backend", ["torch", "fast"])
def test_duplicates_lowest_index_then_repeat_zero(backend):
    xyz = duplicate_cloud(batch=1, distinct=5, copies=3)
    idx = farthest_point_sample(xyz, 8, backend=backend)[0]
    assert idx[:5].max() < 5  # ties between copies go to the lowest index: the first copy
    assert sorted(idx[:5].tolist()) == list(range(5))
    assert idx[5:].tolist() == [0, 0, 0]  # every point at distance 0: argmax is index 0


def test_n_equal_p_is_a_permutation():
    xyz = room_cloud(batch=1, num=300)
    idx = farthest_point_sample(xyz, 300)
    assert sorted(idx[0].tolist()) == list(range(300))
    assert torch.equal(idx, farthest_point_sample(xyz, 300, backend="torch"))


def test_float64_uses_torch_path():
    xyz = random_cloud(batch=1, num=500)
    assert torch.equal(farthest_point_sample(xyz.double(), 50), farthest_point_sample(xyz, 50, backend="torch"))
    with pytest.raises(ValueError, match="float32 CPU"):
        farthest_point_sample(xyz.double(), 50, backend="fast")


@pytest.mark.parametrize(
    "xyz, n, message",
    [
        (torch.zeros(1, 0, 3), 1, "empty"),
        (torch.zeros(1, 10, 3), 11, "n <= P"),
        (torch.zeros(1, 10, 3), 0, "n <= P"),
        (torch.zeros(10, 3), 2, r"\[B,P,3\]"),
        (torch.zeros(1, 10, 3, dtype=torch.long), 2, "floating"),
        (torch.tensor([[[0.0, 0.0, 0.0], [float("nan"), 0.0, 0.0]]]), 1, "NaN or inf"),
        (torch.tensor([[[0.0, 0.0, 0.0], [float("inf"), 0.0, 0.0]]]), 1, "NaN or inf"),
    ],
)
def test_bad_input_raises(xyz, n, message):
    with pytest.raises(ValueError, match=message):
        farthest_point_sample(xyz, n)


def test_empty_batch():
    assert farthest_point_sample(torch.zeros(0, 10, 3), 4).shape == (0, 4)


def test_unknown_backend():
    with pytest.raises(ValueError, match="unknown backend"):
        farthest_point_sample(random_cloud(), 4, backend="cuda")
