"""bench/claims.py: the summary of the paper's claims reads each verdict off the numbers."""

import json

from bench.claims import CLAIMS, Claims


def result(val, unusual=None):
    unusual = val if unusual is None else unusual
    return {"val": {"mAP@0.25": val, "mAP@0.5": val / 2}, "unusual": {"mAP@0.25": unusual, "mAP@0.5": unusual / 2}}


def rows(claims):
    return {line.split(" | ")[0].lstrip("| "): line for line in claims.table().splitlines()[2:]}


def test_every_claim_has_a_row_and_the_unmeasured_say_why():
    table = rows(Claims())
    assert len(table) == len(CLAIMS)
    assert all("not measured" in line for line in table.values())
    assert "issue 31" in table["EON-PointRCNN helps pedestrians most, cars little (KITTI)"]


def test_seed_by_seed_main_verdicts_and_the_spread_they_set_for_one_seed_rows():
    claims = Claims()
    claims.main({"VoteNet": [result(0.70, 0.50), result(0.72, 0.60), result(0.71, 0.55)],
                 "EON-VoteNet": [result(0.84, 0.58), result(0.86, 0.56), result(0.85, 0.57)]})
    table = rows(claims)
    assert "85.0 vs 71.0 (+14.0, 3 seeds) | holds |" in table["EON-VoteNet beats VoteNet (Table 1)"]
    assert "mixed (2 of 3 seeds)" in table["EON-VoteNet beats VoteNet on unusual object orientations"]
    assert abs(claims.spread - 1.0) < 1e-9  # the std of EON's val mAP over the seeds
    eon = result(0.85)
    claims.pairs({"EON-VoteNet": eon, "ION-VoteNet": result(0.80), "PreEON-VoteNet": result(0.84),
                  "FullEON-VoteNet": result(0.90), "VoteNet+NOCS": result(0.86),
                  **{f"EON-VoteNet N={n}": result(v) for n, v in ((1, 0.7), (2, 0.8), (4, 0.85), (6, 0.849), (8, 0.8))},
                  "Oracle (ori.)": result(0.9), "Oracle (seg.)": result(0.92), "Oracle (ori. and seg.)": result(0.95)})
    table = rows(claims)
    assert "| 85.0 vs 80.0 | holds |" in table["Suspension beats invariant pooling: EON > ION (supplement)"]
    assert "PreEON: within seed noise (gap under 2x the seed std, 2.0); FullEON: does not hold" in \
        table["Suspend at the seeds: EON > PreEON and > FullEON (Table 4)"]
    assert "holds (best N = 4; the runner-up within seed noise)" in table["N = 4 orientation bins is best (supplement)"]
    assert "within seed noise" in table["EON-VoteNet beats VoteNet + NOCS pose (supplement)"]
    assert "90.0 / 92.0 / 95.0 vs 85.0 | holds" in table["Oracle orientation / segmentation / both raise EON-VoteNet (Table 5)"]
    assert "not measured" in table["Object-rotation augmentation hurts both detectors (supplement)"]  # its runs missing


def test_cost_reads_the_speed_block_and_figure1_the_turned_objects_curves(tmp_path):
    claims = Claims()
    claims.cost("| VoteNet (scan2cad_votenet) | 0.91M | 40000 | 1 | 174 (159-185) | 1.1 |\n"
                "| EON-VoteNet (scan2cad_eon_votenet) | 1.08M | 40000 | 1 | 245 (219-260) | 3.9 |\n")
    (tmp_path / "turned_objects.json").write_text(json.dumps({
        "VoteNet": {"angles_deg": [0, 45, 90], "iou": [0.54, 0.47, 0.5], "rate": [1, 1, 1]},
        "EON-VoteNet": {"angles_deg": [0, 45, 90], "iou": [0.61, 0.50, 0.6], "rate": [1, 1, 1]}}))
    claims.turned_objects(tmp_path)
    table = rows(claims)
    assert "245 vs 174 ms (1.41x, CPU, 40k points), 1.08M vs 0.91M (1.19x)" in \
        table["EON-VoteNet costs little more than VoteNet (supplement)"]
    assert "EON-VoteNet matched IoU 0.61 -> 0.50 (45 deg) | does not hold" in \
        table["An object turned in place keeps EON's detection (Figure 1)"]
