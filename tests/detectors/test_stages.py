"""Each stage of the detector graph on hand-built TensorDicts, against values worked out by hand."""

import math

import pytest
import torch
from tensordict import TensorDict
from torch import nn

from eon.geometry.box_coder import BoxCoder
from eon.geometry.group import group_matrices, wrap_angle
from eon.stages.postprocess import PostProcess
from eon.stages.resumption import Resumption
from eon.stages.suspension import Suspension
from eon.models.votenet.voting import Voting
from eon.stages.orientation import region_orientation_mode
from eon.stages.suspension import orientation_weights

C, G = 3, 4


class Fixed(nn.Module):
    """Ignores its input and returns the given outputs (stands in for a learned head)."""

    def __init__(self, *outputs):
        super().__init__()
        self.outputs = outputs

    def forward(self, _):
        return self.outputs if len(self.outputs) > 1 else self.outputs[0]


def _seed_td(features_eqv):
    batch, seeds = features_eqv.shape[:2]
    return TensorDict({"seed": {"features_eqv": features_eqv, "xyz": torch.zeros(batch, seeds, 3)}}, batch_size=[batch])


def _suspension(mode, foreground_logits, orientation_logits):
    stage = Suspension(C, G, mode=mode, hidden=(4,))
    stage.heads = Fixed(foreground_logits, orientation_logits)
    return stage


# two seeds: seed 0 foreground (p = sigmoid(2)), seed 1 background (p = sigmoid(-2)); g~ = 2 and 1
FEATURES = torch.arange(2 * C * G, dtype=torch.float32).reshape(1, 2, C, G).remainder(7.0)
FG_LOGITS = torch.tensor([[2.0, -2.0]])
ORIENT_LOGITS = torch.tensor([[[0.1, 0.3, 0.9, -1.0], [0.0, 2.0, 1.0, 0.5]]])


def test_hard_suspension_picks_the_orientation_branch_for_foreground_and_the_max_for_background():
    out = _suspension("hard", FG_LOGITS, ORIENT_LOGITS)(_seed_td(FEATURES.clone()))
    assert torch.equal(out["seed", "orientation"], torch.tensor([[2, 1]]))
    assert torch.equal(out["seed", "foreground_prob"], torch.tensor([[1.0, 0.0]]))
    assert torch.equal(out["seed", "features"][0, 0], FEATURES[0, 0, :, 2])
    assert torch.equal(out["seed", "features"][0, 1], FEATURES[0, 1].amax(dim=-1))


def test_soft_suspension_blends_by_the_foreground_probability():
    out = _suspension("soft", FG_LOGITS, ORIENT_LOGITS)(_seed_td(FEATURES.clone()))
    p = torch.sigmoid(FG_LOGITS)[0]
    for s, g in enumerate([2, 1]):
        expected = p[s] * FEATURES[0, s, :, g] + (1 - p[s]) * FEATURES[0, s].amax(dim=-1)
        torch.testing.assert_close(out["seed", "features"][0, s], expected, rtol=0, atol=1e-6)


def test_exact_ties_give_uniform_weights_and_average_the_tied_branches():
    logits = torch.tensor([[1.0, 3.0, 3.0, 0.0], [2.0, 2.0, 2.0, 2.0], [0.0, 1.0, 0.0, 0.0]])
    expected = torch.tensor([[0, 0.5, 0.5, 0], [0.25, 0.25, 0.25, 0.25], [0, 1.0, 0, 0]])
    assert torch.equal(orientation_weights(logits), expected)
    out = _suspension("hard", torch.tensor([[5.0, 5.0]]), logits[None, :2])(_seed_td(FEATURES.clone()))
    torch.testing.assert_close(out["seed", "features"][0, 0], FEATURES[0, 0, :, 1:3].mean(dim=-1))
    torch.testing.assert_close(out["seed", "features"][0, 1], FEATURES[0, 1].mean(dim=-1))


def _voting_td(weights):
    seeds = weights.shape[1]
    return TensorDict({"seed": {
        "xyz": torch.tensor([[[1.0, 2.0, 3.0]]]).expand(1, seeds, 3).clone(),
        "features": torch.ones(1, seeds, C),
        "orientation_weights": weights,
    }}, batch_size=[1])


def test_voting_rotates_the_object_frame_offset_back_by_the_seed_orientation():
    stage = Voting(C, G)
    offset = torch.tensor([0.5, 0.25, -1.0])
    stage.generator = Fixed(offset.expand(1, 3, 3), torch.zeros(1, 3, C))
    weights = torch.tensor([[[0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0], [0.5, 0.0, 0.5, 0.0]]])
    out = stage(_voting_td(weights))
    seed = torch.tensor([1.0, 2.0, 3.0])
    # g~ = 1: +90 deg about z maps (x, y, z) to (-y, x, z); g~ = 3: -90 deg maps to (y, -x, z)
    assert torch.equal(out["vote", "xyz"][0, 0], seed + torch.tensor([-0.25, 0.5, -1.0]))
    assert torch.equal(out["vote", "xyz"][0, 1], seed + torch.tensor([0.25, -0.5, -1.0]))
    # a tie between opposite frames averages their offsets: the xy parts cancel
    assert torch.equal(out["vote", "xyz"][0, 2], seed + torch.tensor([0.0, 0.0, -1.0]))
    torch.testing.assert_close(out["vote", "features"].norm(dim=-1), torch.ones(1, 3))


def _mode(bins, logits, weight=None):
    votes = torch.nn.functional.one_hot(torch.tensor(bins), G).float()[None, None]
    logits = torch.tensor(logits)[None, None]
    weight = torch.ones(1, 1, len(bins), dtype=torch.bool) if weight is None else torch.tensor(weight)[None, None]
    return int(region_orientation_mode(votes, weight, logits)[0, 0])


def _roll(bins, logits, m):
    return [(b + m) % G for b in bins], torch.roll(torch.tensor(logits), m, dims=-1).tolist()


UNIFORM = [0.25, 0.25, 0.25, 0.25]


def test_region_orientation_mode_majority_wins_over_probabilities():
    probs = [[0.0, 0.4, 0.6, 0.0], [0.0, 0.4, 0.6, 0.0], [0.0, 0.0, 1.0, 0.0]]
    assert _mode([1, 1, 2], probs) == 1


def test_region_orientation_count_tie_is_broken_by_summed_logits_and_rolls_with_the_group():
    # bins 1 and 3 each get one vote; bin 3 has the larger summed logit (not the first index)
    probs = [[0.0, 0.5, 0.0, 0.5], [0.0, 0.1, 0.0, 0.9]]
    assert _mode([1, 3], probs) == 3
    for m in range(G):
        assert _mode(*_roll([1, 3], probs, m)) == (3 + m) % G


def test_region_orientation_exact_tie_of_adjacent_bins_takes_the_run_start_and_rolls_with_the_group():
    # bins 0 and 1 tie in votes and in summed logits: the first bin of the cyclic run {0, 1}
    logits = [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]]
    assert _mode([0, 1], logits) == 0
    for m in range(G):  # rolled by 3 the run is {3, 0}: its start is 3, not the lowest index 0
        assert _mode(*_roll([0, 1], logits, m)) == m % G


def test_region_orientation_opposite_tie_is_broken_by_where_the_members_lie_and_rolls_with_the_group():
    from eon.geometry.group import rotate_points_by_element

    # bins 0 and 2 tie in votes and summed logits (the members' logits are each other's turn by
    # pi); the members lie on the -x side of the centre, i.e. ahead in bin 2's frame
    logits = [[0.3, 0.1, 0.7, 0.2], [0.7, 0.2, 0.3, 0.1]]
    offsets = torch.tensor([[-0.2, 0.05, 0.0], [-0.1, -0.02, 0.1]])
    weight = torch.ones(1, 1, 2, dtype=torch.bool)
    for m in range(G):
        bins, rolled = _roll([0, 2], logits, m)
        votes = torch.nn.functional.one_hot(torch.tensor(bins), G).float()[None, None]
        turned = rotate_points_by_element(offsets[None], m, G)[None]
        assert int(region_orientation_mode(votes, weight, torch.tensor(rolled)[None, None], turned)[0, 0]) == (2 + m) % G


def test_region_orientation_of_a_symmetric_region_is_broken_by_where_it_lies_in_the_scene():
    from eon.geometry.group import rotate_points_by_element

    # one member at the centre whose logits tie bins 0 and 2 exactly (a 2-fold symmetric
    # neighbourhood): nothing in the region tells them apart; the region lies on the scene's -x side
    logits = [[0.4, 0.1, 0.4, 0.2]]
    weight = torch.ones(1, 1, 1, dtype=torch.bool)
    zero = torch.zeros(1, 1, 1, 3)
    where = torch.tensor([[-1.5, 0.25, 0.3]])
    for m in range(G):
        bins, rolled = _roll([0], logits, m)
        votes = torch.tensor([[0.5, 0.0, 0.5, 0.0]]).roll(m, dims=-1)[None, None]
        turned = rotate_points_by_element(where[None], m, G)
        got = region_orientation_mode(votes, weight, torch.tensor(rolled)[None, None], zero, turned)
        assert int(got[0, 0]) == (2 + m) % G


def test_region_orientation_ignores_non_voting_members_unless_none_votes():
    probs = [UNIFORM, UNIFORM, UNIFORM]
    assert _mode([2, 0, 0], probs, [True, False, False]) == 2
    assert _mode([2, 0, 0], probs, [False, False, False]) == 0


MEAN_SIZES = torch.tensor([[0.5, 0.5, 0.9], [1.3, 0.8, 0.7]])


def _encode_region_frame(coder, box, size_class, region_xyz, orientation, num_rotations):
    """The proposal-head outputs (region frame) that decode to the scene-frame ``box``."""
    angle = 2 * math.pi * orientation / num_rotations
    inverse = group_matrices(num_rotations)[orientation].T
    heading_bin, heading_res = coder.encode_heading(wrap_angle(box[6] - angle))
    nh, ns = coder.num_heading_bins, coder.num_size_classes
    heading_logits = torch.zeros(nh)
    heading_logits[heading_bin] = 5.0
    heading_residuals = torch.zeros(nh)
    heading_residuals[heading_bin] = heading_res
    size_logits = torch.zeros(ns)
    size_logits[size_class] = 5.0
    size_residuals = torch.zeros(ns, 3)
    size_residuals[size_class] = coder.encode_size(box[3:6], torch.tensor(size_class))
    proposal = {
        "center_offset": inverse @ (box[:3] - region_xyz), "heading_logits": heading_logits,
        "heading_residuals": heading_residuals, "size_logits": size_logits, "size_residuals": size_residuals,
        "objectness_logits": torch.tensor([0.0, 1.0]), "class_logits": torch.zeros(ns),
    }
    return {k: v[None, None] for k, v in proposal.items()}


@pytest.mark.parametrize("num_rotations,orientation", [(4, 0), (4, 3), (6, 2), (6, 5)])
def test_resumption_inverts_the_region_frame_transform(num_rotations, orientation):
    coder = BoxCoder(12, MEAN_SIZES)
    box = torch.tensor([1.5, -2.0, 0.4, 1.1, 0.7, 0.8, 2.9])
    region_xyz = torch.tensor([1.2, -1.7, 0.5])
    proposal = _encode_region_frame(coder, box, 1, region_xyz, orientation, num_rotations)
    td = TensorDict({
        "region": {"xyz": region_xyz[None, None], "orientation": torch.tensor([[orientation]])},
        "proposal": proposal,
    }, batch_size=[1])
    out = Resumption(coder, num_rotations)(td)
    got = out["proposal", "boxes"][0, 0]
    torch.testing.assert_close(got[:6], box[:6], rtol=0, atol=1e-5)
    assert abs(float(wrap_angle(got[6] - box[6]))) < 1e-5
    torch.testing.assert_close(out["proposal", "objectness"], torch.sigmoid(torch.tensor([[1.0]])))


def _postprocess_td():
    boxes = torch.tensor([
        [0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 0.0],  # A: class 0, objectness 0.9
        [0.05, 0.0, 0.0, 1.0, 1.0, 1.0, 0.0],  # B: overlaps A, same class, lower score -> suppressed
        [0.0, 0.05, 0.0, 1.0, 1.0, 1.0, 0.0],  # C: overlaps A but class 1 -> kept (class-aware NMS)
        [5.0, 5.0, 0.0, 1.0, 1.0, 1.0, 0.0],  # D: alone, objectness too low for the threshold
    ])
    objectness = torch.tensor([0.9, 0.8, 0.7, 0.1])
    probs = torch.tensor([[0.8, 0.2], [0.9, 0.1], [0.25, 0.75], [0.6, 0.4]])
    return TensorDict({"proposal": {"boxes": boxes[None], "objectness": objectness[None], "class_probs": probs[None]}},
                      batch_size=[1])


def test_postprocess_per_class_keeps_and_drops_and_thresholds_the_objectness():
    out = PostProcess(conf_threshold=0.05, nms_iou=0.25, per_class_proposals=True)(_postprocess_td())
    mask = out["detection", "mask"][0]
    assert mask.shape == (8,)  # R * C slots
    scores = out["detection", "scores"][0][mask]
    labels = out["detection", "labels"][0][mask]
    boxes = out["detection", "boxes"][0][mask]
    # kept: A (0.9*0.8 = 0.72 class 0, 0.18 class 1), C (0.525 class 1, 0.175 class 0), D
    # (objectness 0.1 passes 0.05: both copies, 0.06 and 0.04 - VoteNet thresholds the objectness,
    # not the per-class score); B suppressed
    torch.testing.assert_close(scores, torch.tensor([0.72, 0.525, 0.18, 0.175, 0.06, 0.04]))
    assert labels.tolist() == [0, 1, 1, 0, 0, 1]
    assert torch.equal(boxes[:, 1], torch.tensor([0.0, 0.05, 0.0, 0.05, 5.0, 5.0]))
    assert not mask[6:].any()
    # a threshold above D's objectness drops both of its copies
    out = PostProcess(conf_threshold=0.2, nms_iou=0.25, per_class_proposals=True)(_postprocess_td())
    assert int(out["detection", "mask"][0].sum()) == 4


def test_postprocess_per_class_sizes_gives_each_copy_its_class_size():
    td = _postprocess_td()
    sizes = torch.tensor([[1.0, 1.0, 1.0], [2.0, 3.0, 0.5]])  # class 0 cluster, class 1 cluster
    td.set(("proposal", "cluster_sizes"), sizes.expand(1, 4, 2, 3).clone())
    out = PostProcess(conf_threshold=0.05, per_class_proposals=True, per_class_sizes=True)(td)
    mask = out["detection", "mask"][0]
    labels = out["detection", "labels"][0][mask]
    boxes = out["detection", "boxes"][0][mask]
    torch.testing.assert_close(boxes[:, 3:6], sizes[labels])
    with pytest.raises(ValueError, match="per_class_proposals"):
        PostProcess(per_class_proposals=False, per_class_sizes=True)


def test_postprocess_without_per_class_emits_one_labelled_box_each():
    out = PostProcess(conf_threshold=0.5, nms_iou=0.25, per_class_proposals=False)(_postprocess_td())
    mask = out["detection", "mask"][0]
    assert mask.shape == (4,)
    torch.testing.assert_close(out["detection", "scores"][0][mask], torch.tensor([0.9, 0.7]))
    assert out["detection", "labels"][0][mask].tolist() == [0, 1]
