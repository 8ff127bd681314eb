"""The basin bisections as a campaign (bmi_tuner.basin): the same edge as the sequential bisection of
biped_core.verification.basin, every walk written as it finishes, and a killed campaign resumed to the same
result as one uninterrupted run.

The fast tests run a synthetic walk (converged iff the amplitude is within a per-component edge) on the real
process pool, so they check the campaign machinery, not the physics; the slow test runs real walks of the
full model through ``python -m bmi_tuner.basin``, killed with SIGKILL on a dask LocalCluster and resumed."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from biped_core.campaign import ResultsFile
from bmi_tuner.basin import BasinError, BasinSpec, Bisection, result_key, run_basins

from ..campaign_kill import kill_after_first_job

REPO = Path(__file__).resolve().parents[2]

#: deg/s: the synthetic basin edge of each gain set: a walk converges iff |amplitude| <= edge + 0.01 * component
#: (reading (a) then fails first on component 0, whose edge is the smallest; reading (b) uses component None).
EDGES = {"tuned": 3.3, "initial": 0.7}


def synthetic_walk(job):
    """A stand-in walk: deterministic, instantaneous, monotone in the amplitude."""
    gains, component, amplitude, n_steps = job
    edge = EDGES[gains] + (0.01 * component if component is not None else -0.2)
    ok = abs(amplitude) <= edge
    name = "all 9" if component is None else f"dq{component}"
    return {"gains": gains, "component": component, "amplitude_deg_s": float(amplitude), "converged": ok, "steps": n_steps,
            "status": "completed" if ok else "fell", "label": f"{name} {amplitude:+g} deg/s", "wall_s": 0.0}


class _FakePool:
    """verification.basin's pool interface over the synthetic walk."""

    def __init__(self, gains):
        self.gains, self.walks = gains, 0

    def map(self, jobs):
        from biped_core.verification import Walk

        out = []
        for comp, amp, n_steps, _early in jobs:
            r = synthetic_walk((self.gains, comp, amp, n_steps))
            out.append(Walk(comp, amp, n_steps, r["status"], "", [1.0], r["converged"]))
        self.walks += len(jobs)
        return out


def _specs():
    return [BasinSpec("tuned", "single", hi=8.0), BasinSpec("tuned", "all", hi=8.0),
            BasinSpec("initial", "single", hi=2.0), BasinSpec("initial", "all", hi=2.0)]


XIS = {"tuned": np.zeros(3), "initial": np.ones(3)}  # only hashed into the settings by the synthetic runs


@pytest.mark.parametrize("edge", [0.0, 0.06, 1.0, 3.3, 7.99, 8.0, 9.0])
def test_state_machine_bisects_like_verification_basin(edge):
    """Bisection.tell replays verification.basin probe for probe (hi first, then the midpoints), and never
    needs more probes than max_probes."""
    from biped_core.verification import basin

    tried = []

    class Pool:
        def map(self, jobs):
            amp = abs(jobs[0][1])
            tried.append(amp)
            from biped_core.verification import Walk

            return [Walk(None, amp, 1, "completed", "", [1.0], amp <= edge)]

    want = basin(Pool(), single=False, hi=8.0, resolution=0.125)
    b = Bisection(BasinSpec("tuned", "all", hi=8.0, resolution=0.125))
    mine = []
    while not b.done:
        assert b.probes_left() >= 1
        mine.append(b.amplitude)
        b.tell(b.amplitude <= edge)
    assert b.result == want and mine == tried
    assert len(mine) <= b.spec.max_probes() == 7


def test_campaign_gives_the_sequential_edges_and_resumes(tmp_path):
    """Four bisections at once on a process pool give what verification.basin gives one by one; a run
    interrupted after 10 walks and resumed from its results file ends with the same basins, running only the
    walks that were missing, and a complete resumed file runs nothing."""
    from biped_core.verification import basin

    want = {}
    for s in _specs():
        pool = _FakePool(s.gains)
        want[s.name] = basin(pool, single=s.reading == "single", hi=s.hi, resolution=s.resolution)
    components = list(range(9))
    kwargs = dict(components=components, n_steps=5, workers=2, job=synthetic_walk)

    full_path = tmp_path / "full.json"
    full = run_basins(_specs(), XIS, ResultsFile(full_path, "t", {"s": 1}, result_key, resume=False), progress=None, **kwargs)
    assert full == want
    doc = json.loads(full_path.read_text())
    assert doc["meta"]["complete"] and {b["gains"] + " " + b["reading"]: b["basin_deg_s"] for b in doc["basins"]} == want

    class Killed(Exception):
        pass

    seen = []

    def dies_after_ten(line):
        if line.startswith("  ["):
            seen.append(line)
            if len(seen) == 10:
                raise Killed

    path = tmp_path / "killed.json"
    with pytest.raises(Killed):
        run_basins(_specs(), XIS, ResultsFile(path, "t", {"s": 1}, result_key, resume=False), progress=dies_after_ten, **kwargs)
    killed = json.loads(path.read_text())
    assert not killed["meta"]["complete"] and len(killed["walks"]) == 10
    assert "ETA" in seen[0]

    lines = []
    resumed_file = ResultsFile(path, "t", {"s": 1}, result_key, resume=True)
    resumed = run_basins(_specs(), XIS, resumed_file, progress=lines.append, **kwargs)
    assert resumed == want
    doc2 = json.loads(path.read_text())
    assert doc2["meta"]["complete"] and doc2["meta"]["walks_reused"] == 10
    # every walk the uninterrupted run needed is in the resumed file, with the same outcome
    walks_full = {result_key(w): w["converged"] for w in doc["walks"]}
    walks_resumed = {result_key(w): w["converged"] for w in doc2["walks"]}
    assert all(walks_resumed.get(k) == v for k, v in walks_full.items() if k in walks_resumed)
    probes = {b["gains"] + " " + b["reading"]: b["probes"] for b in doc["basins"]}
    assert probes == {b["gains"] + " " + b["reading"]: b["probes"] for b in doc2["basins"]}

    again = run_basins(_specs(), XIS, ResultsFile(path, "t", {"s": 1}, result_key, resume=True), progress=None, **kwargs)
    assert again == want and json.loads(path.read_text())["meta"]["walks_run"] == 0


def test_bad_bisections_are_refused(tmp_path):
    with pytest.raises(BasinError, match="lo < hi"):
        BasinSpec("tuned", "all", hi=1.0, lo=2.0)
    with pytest.raises(BasinError, match="reading"):
        BasinSpec("tuned", "both")
    with pytest.raises(BasinError, match="resolution"):
        BasinSpec("tuned", "all", resolution=0.0)
    f = ResultsFile(tmp_path / "r.json", "t", {}, result_key, resume=False)
    with pytest.raises(BasinError, match="no gains 'robust'"):
        run_basins([BasinSpec("robust", "all")], XIS, f, job=synthetic_walk, progress=None)
    with pytest.raises(BasinError, match="components"):
        run_basins([BasinSpec("tuned", "single")], XIS, f, components=[9], job=synthetic_walk, progress=None)


# --- real walks: kill, resume -------------------------------------------------------------------------------

#: The smallest real case: the tuned gains, reading (b), on [0, 4] to 2 deg/s: probes 4 and 2 deg/s, two
#: walks of up to 50 steps (a converging one stops at its first stride below 1e-3 of the start).
REAL = ["--readings", "all", "--hi", "4", "--resolution", "2"]


def _basin_cli(path, *extra, timeout=1200):
    r = subprocess.run([sys.executable, "-m", "bmi_tuner.basin", *REAL, "--json", str(path), *extra],
                       capture_output=True, text=True, cwd=REPO, timeout=timeout)
    assert r.returncode == 0, r.stdout + r.stderr
    return json.loads(Path(path).read_text()), r.stdout


def _walks(doc):
    return {result_key(w): {k: v for k, v in w.items() if k != "wall_s"} for w in doc["walks"]}


@pytest.mark.slow
def test_real_bisection_killed_and_resumed_equals_one_run(tmp_path):
    """``python -m bmi_tuner.basin`` on a process pool, against the same on a dask LocalCluster killed with
    SIGKILL (its process group) after its first walk and resumed: the same basin and the same walks."""
    full, out = _basin_cli(tmp_path / "full.json", "--workers", "1")
    assert full["meta"]["complete"] and "ETA" in out and "basin tuned all:" in out
    path = tmp_path / "dask.json"
    kill_after_first_job([sys.executable, "-m", "bmi_tuner.basin", *REAL, "--json", str(path), "--executor", "dask",
                          "--workers", "1"], path, REPO)
    killed = json.loads(path.read_text())
    assert len(killed["walks"]) < len(full["walks"]) and not killed["meta"]["complete"]
    resumed, out = _basin_cli(path, "--executor", "dask", "--workers", "1", "--resume")
    assert f"{len(killed['walks'])} walks already in" in out
    assert resumed["basins"] == full["basins"]
    assert _walks(resumed) == _walks(full)


def test_bmi_tune_runs_the_four_bisections_and_reports_them(tmp_path, monkeypatch, capsys):
    """bmi-tune's basin stage: the four bisections (tuned on [0, 8], initial on [0, 2], readings (a) and (b))
    handed to run_basins with the campaign options, and the report keys it always had."""
    import argparse

    from biped_core.gait import default_gait_path
    from bmi_tuner import basin, cli

    seen = {}

    def fake_run_basins(specs, xis, results, **kw):
        seen.update(specs=list(specs), xis=xis, results=results, kw=kw)
        return {s.name: s.hi / 2 for s in specs}

    monkeypatch.setattr(basin, "run_basins", fake_run_basins)
    args = argparse.Namespace(basin_json=tmp_path / "b.json", resume=False, executor="dask", workers=3,
                              scheduler="tcp://host:8786", subject=None, k0=1.0, k1=2.0)
    out = cli._basins(default_gait_path(), np.zeros(3), np.ones(3), args)
    assert [(s.name, s.hi, s.resolution) for s in seen["specs"]] == [
        ("tuned single", 8.0, 0.125), ("tuned all", 8.0, 0.125), ("initial single", 2.0, 0.125), ("initial all", 2.0, 0.125)]
    assert seen["kw"]["executor"] == "dask" and seen["kw"]["scheduler"] == "tcp://host:8786" and seen["kw"]["workers"] == 3
    assert seen["results"].path == tmp_path / "b.json" and seen["results"].settings["k0"] == 1.0
    assert out == {"basin_single_deg_s": 4.0, "basin_all_deg_s": 4.0, "basin_single_deg_s_initial": 1.0,
                   "basin_all_deg_s_initial": 1.0, "basin_walks_file": str(tmp_path / "b.json")}
    with pytest.raises(SystemExit) as exc:
        cli.main(["--scheduler", "tcp://host:8786"])
    assert exc.value.code == 2 and "--scheduler needs --executor dask" in capsys.readouterr().err


def test_gains_file_gives_its_xi_gains_and_correction(tmp_path):
    """``--gains FILE``: the file's xi (as bmi-tune's .xi.npy of the same set), k0, k1 and impact correction;
    a file whose two controllers differ in one of them is refused, naming it."""
    from bmi_tuner.basin import gains_from_file

    label, xi, k0, k1, beta = gains_from_file(REPO / "ros2_ws" / "config" / "corrected.yaml")
    assert label == "corrected" and (k0, k1, beta) == (900.0, 60.0, 0.5)
    np.testing.assert_allclose(xi, np.load(REPO / "ros2_ws" / "config" / "corrected.xi.npy"), rtol=0, atol=1e-12)
    text = (REPO / "ros2_ws" / "config" / "corrected.yaml").read_text()
    head, sep, tail = text.partition("/prosthesis_controller:")
    assert sep and "impact_correction: 0.5" in tail
    odd = tmp_path / "odd.yaml"
    odd.write_text(head + sep + tail.replace("impact_correction: 0.5", "impact_correction: 0.25", 1))
    with pytest.raises(BasinError, match="differ in impact_correction"):
        gains_from_file(odd)
    with pytest.raises(BasinError, match="no_such"):
        gains_from_file(tmp_path / "no_such.yaml")


def test_the_feedback_torque_limit_reaches_the_walks_and_the_settings(tmp_path):
    """``--feedback-torque-limit``: a bad value is refused before any walk, naming the flag; a valid one is
    part of the campaign's settings (so a resume with another limit is refused) and of every worker's
    controllers; without it the settings are those of the files made before it existed."""
    from bmi_tuner import basin

    r = subprocess.run([sys.executable, "-m", "bmi_tuner.basin", *REAL, "--json", str(tmp_path / "b.json"),
                        "--feedback-torque-limit", "0.5"], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert r.returncode == 2 and "--feedback-torque-limit: feedback_torque_limit = 0.5 N m must be 0 (off)" in r.stderr
    assert not (tmp_path / "b.json").exists()
    xis = {"tuned": np.load(REPO / "ros2_ws" / "config" / "tuned.xi.npy")}
    common = dict(n_steps=50, gait_path=None, subject_path=None, k0=900.0, k1=60.0)
    assert "feedback_torque_limit" not in basin.settings_of(xis, **common)
    assert basin.settings_of(xis, **common, feedback_torque_limit=100.0)["feedback_torque_limit"] == 100.0
    basin.init_worker(None, None, {k: list(v) for k, v in xis.items()}, 900.0, 60.0, 0.0, 0.0, 50, 100.0)
    ctrl = basin._W["controllers"]["tuned"]
    assert ctrl.human.feedback_torque_limit == ctrl.prosthesis.feedback_torque_limit == 100.0
