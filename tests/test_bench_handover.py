"""bench/handover.py: the hand-over of the sampled loop from xi0 to several gain sets, one short run."""

from __future__ import annotations

import json
from pathlib import Path

from tests.bench_modules import load_bench

import pytest

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / "ros2_ws" / "config"


@pytest.fixture(scope="module")
def ho():
    return load_bench("handover")


def test_bad_gain_sets_are_named(ho):
    with pytest.raises(SystemExit, match="no such parameter file"):
        ho.parse_gain_sets(["x=/no/such.yaml"])
    with pytest.raises(SystemExit, match="label 'tuned' given twice"):
        ho.parse_gain_sets([str(CONFIG / "tuned.yaml"), f"tuned={CONFIG / 'robust.yaml'}"])
    assert list(ho.parse_gain_sets([str(CONFIG / "tuned.yaml"), f"c={CONFIG / 'corrected.yaml'}"])) == ["tuned", "c"]


def test_two_gain_sets_side_by_side(ho, tmp_path, capsys):
    """3 steps from x*, hand-over after step 1: both sets start from the same state (the same deviation at
    the hand-over), the initial-gains row is computed per set and equal, and the table has a column each."""
    js, md = tmp_path / "h.json", tmp_path / "h.md"
    assert ho.main(["--steps", "3", "--max-n", "1", "--starts", "xstar", "--no-scan", "--gains", f"tuned={CONFIG / 'tuned.yaml'}",
                    f"corrected={CONFIG / 'corrected.yaml'}", "--json", str(js), "--markdown", str(md)]) == 0
    doc = json.loads(js.read_text())
    rows = {(r["gains"], r["n_switch"]): r for r in doc["rows"]}
    assert set(rows) == {("tuned", None), ("tuned", 1), ("corrected", None), ("corrected", 1)}
    assert rows["tuned", None]["per_step"] == rows["corrected", None]["per_step"]  # xi0 alone: the same walk
    assert rows["tuned", 1]["deviation_at_switch"] == rows["corrected", 1]["deviation_at_switch"]
    assert rows["tuned", 1]["per_step"][1:] != rows["corrected", 1]["per_step"][1:]  # the corrected law differs after it
    assert all(r["status"] == "completed" and r["steps"] == 3 for r in doc["rows"])
    table = md.read_text()
    assert "| start | hand-over after step | deviation at hand-over | tuned | corrected |" in table
    assert f"@ {doc['meta']['git_commit'][:10]}" in table and "bench/handover.py --steps 3" in table


def test_the_feedback_torque_limit_is_checked_and_recorded(ho, tmp_path, capsys):
    """``--feedback-torque-limit``: a bad value is refused by name; a valid one is recorded in the results."""
    with pytest.raises(SystemExit):
        ho.main(["--feedback-torque-limit", "0.5", "--no-scan"])
    assert "--feedback-torque-limit: feedback_torque_limit = 0.5 N m must be 0 (off)" in capsys.readouterr().err
    js = tmp_path / "h.json"
    assert ho.main(["--steps", "2", "--max-n", "1", "--starts", "xstar", "--no-scan", "--feedback-torque-limit", "100",
                    "--json", str(js)]) == 0
    assert json.loads(js.read_text())["feedback_torque_limit"] == 100.0
