"""bench/learning_curve.py: which run folders the study's curves are drawn from."""

from bench.learning_curve import study_run_dirs


def test_a_continued_run_is_drawn_from_its_continuation_once(tmp_path):
    for name in ("procedural_votenet_s0", "procedural_votenet_s0_to88", "procedural_votenet_s1",
                 "procedural_votenet_s1_to88",  # a continuation still training: no result yet
                 "procedural_votenet_e24_s0", "procedural_eon_votenet_s0", "procedural_eon_votenet_s1"):
        (tmp_path / name).mkdir()
        if name not in ("procedural_votenet_s1_to88", "procedural_eon_votenet_s1"):  # those two are training
            (tmp_path / name / "study_eval.json").write_text("{}")
    found = study_run_dirs(tmp_path, 66, 88)
    assert [d.name for d in found["VoteNet"]] == ["procedural_votenet_s0_to88", "procedural_votenet_s1"]
    assert [d.name for d in found["EON-VoteNet"]] == ["procedural_eon_votenet_s0"]
    assert [d.name for d in study_run_dirs(tmp_path, 24, 88)["VoteNet"]] == ["procedural_votenet_e24_s0"]
