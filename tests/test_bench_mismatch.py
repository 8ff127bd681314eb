"""bench/step_trace.py and bench/mismatch_orbits.py: a short trace, the edge summary, bad arguments."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.bench_modules import load_bench

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def st():
    return load_bench("step_trace")


@pytest.fixture(scope="module")
def mo():
    return load_bench("mismatch_orbits")


def test_step_trace_of_the_nominal_walk_is_the_gait(st, tmp_path, capsys):
    """Two steps from x*: each lasts the gait's 0.5 s and runs over the gait's whole phase range, 0.3 m
    forward, with a positive normal force; nothing falls."""
    js = tmp_path / "t.json"
    assert st.main(["--steps", "2", "--first", "0", "--json", str(js)]) == 0
    doc = json.loads(js.read_text())
    assert doc["status"] == "completed" and doc["steps_walked"] == 2 and len(doc["rows"]) == 2
    lo, hi = doc["theta_range"]
    for r in doc["rows"]:
        assert r["duration_s"] == pytest.approx(0.5, abs=1e-6)
        assert r["theta_start"] == pytest.approx(lo, abs=1e-3) and r["theta_end"] == pytest.approx(hi, abs=1e-3)
        assert r["step_vector_m"][0] == pytest.approx(0.3, abs=1e-6) and r["min_normal_force_n"] > 0 and not r["fell"]
        assert 0 < r["min_kinetic_energy_j"] < 20
    assert "completed after 2 steps" in capsys.readouterr().out


def test_step_trace_bad_arguments(st, capsys):
    assert st.main(["--gains", "/no/such.yaml"]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert st.main(["--feedback-torque-limit", "-3", "--steps", "1"]) == 2
    assert "feedback" in capsys.readouterr().err


def _point(level, status="converged", rho=0.5, force=300.0, eig=(0.5, 0.0), message=""):
    return {"level": level, "status": status, "rho": rho if status == "converged" else None,
            "eigenvalues": [list(eig)] if status == "converged" else None,
            "dominant_mode": [["dleft_knee", 0.7]],
            "margins": {"min_normal_force_n": force, "max_friction_ratio": 0.3, "max_abs_torque_nm": 80.0},
            "message": message}  # fmt: skip


def test_mismatch_summary_names_each_edge(mo):
    """A planted row: stable to 0.8, the normal force crosses zero at 0.75, rho passes 1 at 0.7 through a
    real negative eigenvalue (period doubling), and the orbit is lost at 0.65."""
    row = {"gains": "g", "row": "human_down", "parameter": "human_mass_scale", "levels": [0.9, 0.8, 0.7, 0.6],
           "points": [_point(0.9), _point(0.8, rho=0.8), _point(0.75, rho=0.9, force=-5.0),
                      _point(0.7, rho=1.2, force=-50.0, eig=(-1.2, 0.0)), _point(0.65, status="stalled", message="lost")]}  # fmt: skip
    s = mo.summarize(row)
    assert s["last_stable_level"] == 0.8 and s["last_stable_rho"] == 0.8
    assert s["lift_off_level"] == 0.75
    assert s["unstable_level"] == 0.7 and "period doubling" in s["unstable_kind"]
    assert s["lost_level"] == 0.65 and s["lost_message"] == "lost" and not s["reached_target"]
    text = mo.markdown([row])
    assert "human mass to -40.0 %" in text and "-20.0 % (0.800" in text and "-30.0 % (rho 1.200" in text


def test_mismatch_bad_arguments(mo, tmp_path, capsys):
    assert mo.main(["--gains", "tuned", "--tuned", str(tmp_path / "none.yaml")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert mo.main(["--feedback-torque-limit", "0.5"]) == 2
    assert "--feedback-torque-limit" in capsys.readouterr().err


def test_mismatch_page_from_a_results_file(mo, tmp_path, capsys):
    row = {"gains": "robust", "row": "prosthesis_down", "parameter": "prosthesis_mass_scale", "levels": [0.9, 0.6],
           "feedback_torque_limit": 0.0, "points": [_point(0.9), _point(0.6, rho=1.07, eig=(-1.07, 0.0))]}  # fmt: skip
    js, md = tmp_path / "m.json", tmp_path / "m.md"
    js.write_text(json.dumps({"meta": {"git_commit": "0123456789", "host": "box", "cpus": 2, "command": "python bench/mismatch_orbits.py"},
                              "wall_s": 12.0, "rows": [row]}))  # fmt: skip
    assert mo.main(["--from-json", str(js), "--markdown", str(md)]) == 0
    page = md.read_text()
    assert "commit 0123456 on box, 2 cores" in page and "**robust**" in page
    assert "prosthesis mass to -40.0 %" in page and "period doubling" in page
    doc = json.loads(js.read_text())
    js.write_text(json.dumps({**doc, "complete": False}))
    assert mo.main(["--from-json", str(js)]) == 0
    assert "**Incomplete**: the campaign was stopped after 1 rows" in capsys.readouterr().out
    assert mo.main(["--from-json", str(tmp_path / "missing.json")]) == 2
    assert "missing.json" in capsys.readouterr().err
