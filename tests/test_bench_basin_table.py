"""bench/basin_table.py on a synthetic bmi_tuner.basin results file: basins, the edge and its reason, labels."""

from __future__ import annotations

import json
from pathlib import Path

from tests.bench_modules import load_bench

REPO = Path(__file__).resolve().parents[1]


def _module():
    return load_bench("basin_table")


def _walk(component, amp, converged, reason="converged early", status="completed"):
    label = "all 9" if component is None else f"dc{component}"
    return {"gains": "g", "component": component, "amplitude_deg_s": amp, "converged": converged, "status": status,
            "reason": reason, "label": f"{label} {amp:+g} deg/s", "steps": 10, "deviation": [], "wall_s": 1.0}


def test_table_gives_basins_edges_and_provenance(tmp_path, capsys):
    doc = {
        "meta": {"tool": "bmi_tuner.basin", "complete": True, "git_commit": "abcdef0123456789", "host": "h", "command": "python -m bmi_tuner.basin X",
                 "settings": {"steps": 50, "period_s": 0.001, "impact_correction": 0.5}},
        "walks": [_walk(0, 2.0, True), _walk(0, -2.0, True), _walk(0, 4.0, False, "normal force < 0 (-3 N): lift off at t = 1.2 s (step 3)", "fell"),
                  _walk(None, 1.0, True), _walk(None, -2.0, False, "converged early")],
        "basins": [{"gains": "g", "reading": "single", "lo": 0, "hi": 4.0, "resolution": 2.0, "basin_deg_s": 2.0,
                    "probes": [{"amplitude_deg_s": 4.0, "converges": False}, {"amplitude_deg_s": 2.0, "converges": True}]},
                   {"gains": "g", "reading": "all", "lo": 0, "hi": 2.0, "resolution": 1.0, "basin_deg_s": 1.0,
                    "probes": [{"amplitude_deg_s": 2.0, "converges": False}, {"amplitude_deg_s": 1.0, "converges": True}]}],
    }
    f = tmp_path / "b.json"
    f.write_text(json.dumps(doc))
    md = tmp_path / "t.md"
    assert _module().main([str(f), "--markdown", str(md)]) == 0
    text = md.read_text()
    assert "| g (correction 0.5) | ZOH 1 ms | 2 | 4 (dc0 +4 deg/s: normal force < 0 (-3 N): lift off) | 1 | 2 (all 9 -2 deg/s: completed, not converged) | 5 |" in text
    assert "From: python -m bmi_tuner.basin X @ abcdef0123 on h" in text
    doc["meta"]["settings"] = {"steps": 50, "feedback_torque_limit": 100.0}  # continuous, the limit on
    f.write_text(json.dumps(doc))
    assert _module().main([str(f), "--markdown", str(md)]) == 0
    assert "| g (feedback torque limit 100 N m) | continuous | 2 |" in md.read_text()
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"meta": {"tool": "other"}}))
    assert _module().main([str(bad)]) == 2 and "not a finished bmi_tuner.basin results file" in capsys.readouterr().err
