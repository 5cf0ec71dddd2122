"""Greedy oriented 3D NMS: hand-built cases, class awareness, and a brute-force reference."""

import math

import pytest
import torch

from eon.geometry.iou import box_iou_3d, box_iou_bev
from eon.geometry.nms import batched_nms_3d, nms_3d


def _box(x, y=0.0, z=0.0, size=(1.0, 1.0, 1.0), yaw=0.0):
    return [x, y, z, *size, yaw]


def test_keeps_best_of_a_cluster_and_isolated_boxes():
    boxes = torch.tensor(
        [
            _box(0.0),  # cluster around x=0
            _box(0.1),
            _box(-0.1, yaw=0.2),
            _box(5.0),  # alone
            _box(0.0, z=3.0),  # above the cluster, no 3D overlap
        ]
    )
    scores = torch.tensor([0.6, 0.9, 0.7, 0.1, 0.3])
    keep = nms_3d(boxes, scores, iou_threshold=0.25)
    assert keep.dtype == torch.long
    assert keep.tolist() == [1, 4, 3]  # descending score
    assert nms_3d(boxes, scores, iou_threshold=0.25, bev=True).tolist() == [1, 3]  # bev: 4 lies over 1


def test_threshold_is_strict_and_greedy():
    # a-b IoU = 1/3 (half overlap), b-c IoU = 1/3, a-c disjoint: greedy keeps a and c
    boxes = torch.tensor([_box(0.0), _box(0.5), _box(1.0)])
    scores = torch.tensor([0.9, 0.8, 0.7])
    assert nms_3d(boxes, scores, 0.3).tolist() == [0, 2]
    assert nms_3d(boxes, scores, 0.34).tolist() == [0, 1, 2]
    assert nms_3d(boxes, torch.tensor([0.5, 0.9, 0.7]), 0.3).tolist() == [1]


def test_rotated_thin_boxes_crossing():
    # two thin boards crossing like a plus sign: small IoU, both survive
    boards = torch.tensor([_box(0, size=(2.0, 0.1, 1.0)), _box(0, size=(2.0, 0.1, 1.0), yaw=math.pi / 2)])
    assert nms_3d(boards, torch.tensor([0.9, 0.8]), 0.25).tolist() == [0, 1]
    # the same board described with swapped sizes and yaw + pi/2 is a duplicate
    dup = torch.tensor([_box(0, size=(2.0, 0.1, 1.0)), _box(0, size=(0.1, 2.0, 1.0), yaw=math.pi / 2)])
    assert nms_3d(dup, torch.tensor([0.8, 0.9]), 0.25).tolist() == [1]


def test_class_aware():
    big = _box(0.0, size=(10.0, 10.0, 3.0))
    small_inside = _box(0.2, size=(9.0, 9.0, 3.0))
    boxes = torch.tensor([big, small_inside, _box(0.3, size=(9.5, 9.5, 3.0))])
    scores = torch.tensor([0.9, 0.8, 0.7])
    assert nms_3d(boxes, scores, 0.25).tolist() == [0]
    assert batched_nms_3d(boxes, scores, torch.tensor([0, 1, 0]), 0.25).tolist() == [0, 1]
    assert batched_nms_3d(boxes, scores, torch.tensor([0, 1, 2]), 0.25).tolist() == [0, 1, 2]


def _reference_nms(boxes, scores, labels, threshold, bev=False):
    """Plain greedy NMS over Python lists, in the original box order, from the full IoU matrix."""
    iou = (box_iou_bev if bev else box_iou_3d)(boxes, boxes).tolist()
    labels, scores = labels.tolist(), scores.tolist()
    order = sorted(range(len(scores)), key=lambda i: (-scores[i], i))
    kept = []
    for i in order:
        if all(labels[i] != labels[j] or iou[i][j] <= threshold for j in kept):
            kept.append(i)
    return kept


def test_matches_reference_on_random_boxes():
    gen = torch.Generator().manual_seed(0)
    n = 60
    boxes = torch.cat(
        [
            torch.rand(n, 3, generator=gen) * 3,
            torch.rand(n, 3, generator=gen) + 0.3,
            (torch.rand(n, 1, generator=gen) * 2 - 1) * math.pi,
        ],
        -1,
    )
    scores = torch.rand(n, generator=gen)
    labels = torch.randint(0, 3, (n,), generator=gen)
    keep = batched_nms_3d(boxes, scores, labels, 0.25)
    assert keep.tolist() == _reference_nms(boxes, scores, labels, 0.25)
    assert 5 < len(keep) < n
    zeros = torch.zeros(n, dtype=torch.long)
    assert nms_3d(boxes, scores, 0.25).tolist() == _reference_nms(boxes, scores, zeros, 0.25)
    full = nms_3d(boxes, scores, 0.25)
    assert nms_3d(boxes, scores, 0.25, max_kept=4).tolist() == full[:4].tolist()
    assert batched_nms_3d(boxes, scores, labels, 0.25, max_kept=100).tolist() == keep.tolist()


def test_clustered_candidates_match_the_reference_in_bird_eye():
    """PointRCNN's case: hundreds of proposals on a few objects, BEV IoU, threshold 0.8."""
    gen = torch.Generator().manual_seed(1)
    centres = torch.tensor([[0.0, 0.0], [6.0, 1.0], [3.0, -5.0]])
    n = 300
    which = torch.randint(0, 3, (n,), generator=gen)
    boxes = torch.cat([centres[which] + 0.15 * torch.randn(n, 2, generator=gen), torch.zeros(n, 1),
                       torch.tensor([3.9, 1.6, 1.5]) * (1 + 0.05 * torch.randn(n, 3, generator=gen)),
                       0.1 * torch.randn(n, 1, generator=gen)], -1)
    scores = torch.rand(n, generator=gen)
    keep = nms_3d(boxes, scores, 0.8, bev=True)
    assert keep.tolist() == _reference_nms(boxes, scores, torch.zeros(n, dtype=torch.long), 0.8, bev=True)
    assert 3 < len(keep) < n


def test_empty_and_bad_inputs():
    assert nms_3d(torch.zeros(0, 7), torch.zeros(0), 0.5).tolist() == []
    boxes = torch.tensor([_box(0.0), _box(0.1)])
    with pytest.raises(ValueError, match="scores must have shape"):
        nms_3d(boxes, torch.zeros(3), 0.5)
    with pytest.raises(ValueError, match="scores contain NaN"):
        nms_3d(boxes, torch.tensor([0.1, float("nan")]), 0.5)
    with pytest.raises(ValueError, match="labels must have shape"):
        batched_nms_3d(boxes, torch.zeros(2), torch.zeros(3, dtype=torch.long), 0.5)
    with pytest.raises(ValueError, match="iou_threshold"):
        nms_3d(boxes, torch.zeros(2), 1.5)
    with pytest.raises(ValueError, match="boxes must have shape"):
        nms_3d(boxes[None], torch.zeros(2), 0.5)
    with pytest.raises(ValueError, match="max_kept must be >= 1"):
        nms_3d(boxes, torch.zeros(2), 0.5, max_kept=0)


def test_max_kept_matches_the_full_pass_across_block_sizes():
    # blocks shrink to the boxes still to keep; clustered boxes (heavy suppression) over several
    # blocks must give exactly the reference greedy result, for every max_kept
    gen = torch.Generator().manual_seed(7)
    n = 600
    centres = torch.rand(40, 3, generator=gen) * torch.tensor([20.0, 20.0, 1.0])
    boxes = torch.cat([centres[torch.randint(0, 40, (n,), generator=gen)] + 0.05 * torch.randn(n, 3, generator=gen),
                       torch.rand(n, 3, generator=gen) + 1.0, (torch.rand(n, 1, generator=gen) * 2 - 1) * math.pi], -1)
    scores = torch.rand(n, generator=gen)
    reference = _reference_nms(boxes, scores, torch.zeros(n, dtype=torch.long), 0.3)
    assert nms_3d(boxes, scores, 0.3).tolist() == reference and 20 < len(reference) < 300
    for k in (1, 5, 17, 64, 255, 257, len(reference), len(reference) + 10):
        assert nms_3d(boxes, scores, 0.3, max_kept=k).tolist() == reference[:k], k
