"""scripts/eval_checkpoints.py (checkpoint discovery, curve plot) and
scripts/language_separability.py (evaluation sentences against our paraphrases, offline MiniLM)."""

import pytest
from script_loader import load_script

from gym_calvin.language import EVAL_SENTENCES, TRAIN_SENTENCES


def test_checkpoints_are_found_by_step_and_plotted(tmp_path):
    curve_script = load_script("eval_checkpoints")
    for name in ("10000", "2000", "last", "4000"):
        (tmp_path / "checkpoints" / name / "pretrained_model").mkdir(parents=True)
    (tmp_path / "checkpoints" / "6000").mkdir()  # no pretrained_model: not a checkpoint
    found = curve_script.checkpoints(tmp_path)
    assert [step for step, _ in found] == [2000, 4000, 10000]
    assert found[0][1] == tmp_path / "checkpoints" / "2000" / "pretrained_model"
    curve = [{"step": s, "chains": 10, "sr1": 0.1 * i, "avg_len": 0.2 * i} for i, (s, _) in enumerate(found)]
    curve_script.plot_curve(curve, tmp_path / "curve.png")
    assert (tmp_path / "curve.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_checkpoints_of_an_empty_run_is_a_clear_error(tmp_path):
    (tmp_path / "checkpoints").mkdir()
    with pytest.raises(SystemExit, match="no checkpoints"):
        load_script("eval_checkpoints").checkpoints(tmp_path)


def test_language_separability_compares_each_evaluation_sentence_with_the_paraphrases():
    rows = load_script("language_separability").separability()
    assert [row["task"] for row in rows] == list(TRAIN_SENTENCES)
    assert set(TRAIN_SENTENCES) == set(EVAL_SENTENCES)
    for row in rows:
        assert -1.0 <= row["other"] <= 1.0 and -1.0 <= row["own"] <= 1.0
        assert row["nearest_other"] != row["task"]
    # Opposite light switches share every word but one; the drawer's sentences are far from the rest.
    by_task = {row["task"]: row for row in rows}
    assert by_task["close_drawer"]["own"] > by_task["close_drawer"]["other"]
    assert by_task["turn_on_led"]["nearest_other"] == "turn_off_led"
