"""bench/robustness.py's bookkeeping (no walks): conditions, jobs, section metrics and the tables, on
synthetic section states with a known contraction."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from tests.bench_modules import load_bench

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def rb():
    return load_bench("robustness")


def geometric_states(rho, n, offset=0.0, jitter=0.0, seed=0):
    """Section states x_k = x* + offset e_0 + 0.5 rho^k e_1 (+ jitter on e_2)."""
    rng = np.random.default_rng(seed)
    x = np.zeros((n, 18))
    x[:, 0] = offset
    x[:, 1] = 0.5 * rho ** np.arange(n)
    x[:, 2] = jitter * rng.standard_normal(n)
    return x


def test_conditions_are_the_issues(rb):
    names = {c.name for c in rb.CONDITIONS}
    for want in ("nominal", "prosthesis_mass_+20", "prosthesis_mass_-20", "human_mass_+10", "human_mass_-10",
                 "ground_+1cm", "ground_-1cm", "ground_+2cm", "ground_-2cm", "imu_noise_0.5",
                 "latency_1ms", "latency_2ms", "latency_5ms", "control_500Hz"):
        assert want in names
    c = rb.CONDITION_BY_NAME
    assert c["nominal"].exact_orbit and c["ground_+2cm"].exact_orbit
    assert not c["prosthesis_mass_+20"].exact_orbit and not c["latency_1ms"].exact_orbit
    assert c["ground_-1cm"].first_stride == rb.GROUND_STEP_INDEX // 2 + 1 and c["nominal"].first_stride == 0
    assert c["control_500Hz"].dt == 2e-3 and c["imu_noise_0.5"].sampled


def test_jobs_cover_the_readings(rb):
    conds = [rb.CONDITION_BY_NAME["nominal"]]
    jobs = rb.make_jobs(conds, ["tuned", "initial"], ["a", "b", "c"], range(9), 50)
    assert len(jobs) == 2 * (18 + 1 + 1)
    a = [j for j in jobs if j[1] == "tuned" and j[2] == "a"]
    assert sorted((j[3], j[4]) for j in a) == sorted((c, s * 2.0) for c in range(9) for s in (-1, 1))
    assert len({j[6] for j in jobs if j[1] == "tuned"}) == 20  # a distinct noise seed per walk


def test_exact_orbit_rate_is_the_deviation_decay(rb):
    x = geometric_states(0.3, 26)
    m = rb.section_metrics(x, np.zeros(18), rb.CONDITION_BY_NAME["nominal"])
    assert m["rate_of"] == "d" and m["rate"] == pytest.approx(0.3, rel=1e-9)
    assert m["fit_s"]["rate"] == pytest.approx(0.3, rel=1e-9)  # s_k decays at the same rate


def test_mismatch_rate_is_the_stride_difference_decay(rb):
    """A walk converging at 0.5 to a periodic walk 0.01 away from x*: rho_s finds 0.5, d_K the offset."""
    x = geometric_states(0.5, 26, offset=0.01)
    m = rb.section_metrics(x, np.zeros(18), rb.CONDITION_BY_NAME["prosthesis_mass_+20"])
    assert m["rate_of"] == "s" and m["fit_d"] is None
    assert m["rate"] == pytest.approx(0.5, rel=1e-6)
    assert m["final_deviation"] == pytest.approx(0.01, rel=1e-4)


def test_sampled_floor_is_the_tail(rb):
    """With jitter (the hold, noise) the fit stops above TAIL_FLOOR_FACTOR x the tail's median."""
    x = geometric_states(0.4, 26, offset=0.01, jitter=1e-4)
    m = rb.section_metrics(x, np.zeros(18), rb.CONDITION_BY_NAME["sampled_1kHz"])
    s = np.array(m["stride_difference"])
    assert m["s_floor"] == pytest.approx(np.median(s[-rb.TAIL:]))
    assert m["fit_s"]["rate"] == pytest.approx(0.4, rel=0.1)
    last = m["fit_s"]["last_stride"]
    assert s[last] > rb.TAIL_FLOOR_FACTOR * m["s_floor"]


def test_tables(rb):
    conds = [rb.CONDITION_BY_NAME["nominal"], rb.CONDITION_BY_NAME["latency_5ms"]]
    walks = []
    for c in conds:
        for j in rb.make_jobs([c], ["tuned"], ["a", "b", "c"], [0], 50):
            m = rb.section_metrics(geometric_states(0.3, 26, offset=0.0 if c.exact_orbit else 0.01), np.zeros(18), c)
            fell = j[2] == "b"
            walks.append({"condition": c.name, "gains": "tuned", "reading": j[2], "component": j[3], "amplitude_deg_s": j[4],
                          "steps": 2 if fell else 50, "completed": not fell, "status": "fell" if fell else "completed",
                          "reason": "", **m})
    rows = rb.summarize(walks, conds, ["tuned"])
    assert rows[0]["a"]["completed"] == 2 and rows[0]["b"]["completed"] is False
    md = rb.markdown_tables(rows, 50, 2)
    assert "| nominal | continuous | 2/2 | 50 | 0.30 / 0.30 | **2** (fell) |" in md
    assert "| latency 5 ms (both) | ZOH 1000 Hz |" in md


@pytest.fixture(scope="module")
def pr():
    return load_bench("plot_robustness")


def test_plot_robustness_names_a_missing_or_foreign_file(pr, tmp_path):
    with pytest.raises(pr.ResultsFileError, match="no such file; run `python bench/robustness.py`"):
        pr.load(str(tmp_path / "none.json"))
    bad = tmp_path / "bad.json"
    bad.write_text('{"meta": {}}')
    with pytest.raises(pr.ResultsFileError, match="no 'conditions' entry"):
        pr.load(str(bad))
    assert pr.main(["--json", str(tmp_path / "none.json")]) == 2


def test_plot_robustness_steps_matrix_places_every_walk(pr):
    conditions = [{"name": "nominal", "label": "nominal"}, {"name": "x", "label": "x"}]
    walks = [{"condition": n, "gains": "tuned", "reading": "a", "component": c, "amplitude_deg_s": a, "steps": 10 * i + c}
             for i, n in enumerate(("nominal", "x")) for c in range(9) for a in (-2.0, 2.0)]
    walks += [{"condition": "x", "gains": "tuned", "reading": "c", "component": None, "amplitude_deg_s": 0.0, "steps": 50}]
    m, rows, cols = pr.steps_matrix({"conditions": conditions, "walks": walks}, "tuned")
    assert rows == ["nominal", "x"] and len(cols) == 19 and cols[-1] == ("c", None, 0.0)
    assert m[1, cols.index(("a", 4, 2.0))] == 14 and m[1, -1] == 50 and np.isnan(m[0, -1])


# --- campaigns: identity seeds, the results file as it grows, resume, dask ----------------------------------


def test_seeds_derive_from_the_walk_not_its_position(rb):
    """A walk draws the same seed in any job list that contains it (subset runs reproduce the full run)."""
    conds = [rb.CONDITION_BY_NAME["imu_noise_0.5"], rb.CONDITION_BY_NAME["imu_noise_2"]]
    full = {j[:5]: j[6] for j in rb.make_jobs(conds, ["tuned", "initial"], ["a", "b", "c"], range(9), 50)}
    sub = rb.make_jobs(conds[1:], ["initial"], ["c"], [], 10)
    assert len(sub) == 1 and full[sub[0][:5]] == sub[0][6]
    assert len(set(full.values())) == len(full)  # and distinct walks draw distinct seeds
    from campaign import identity_seed, job_key

    assert identity_seed(job_key(("imu_noise_2", "initial", "c", None, 0.0))) == sub[0][6]


def test_results_file_resume_checks_the_settings(rb, tmp_path):
    from campaign import CampaignError, ResultsFile

    path = tmp_path / "r.json"
    f = ResultsFile(path, "tool", {"steps": 4}, lambda r: r["k"], resume=False)
    f.add({"k": "a", "v": 1})
    f.add({"k": "b", "v": 2})
    again = ResultsFile(path, "tool", {"steps": 4}, lambda r: r["k"], resume=True)
    assert set(again.results) == {"a", "b"} and "a" in again
    with pytest.raises(CampaignError, match="other settings.*steps"):
        ResultsFile(path, "tool", {"steps": 5}, lambda r: r["k"], resume=True)
    with pytest.raises(CampaignError, match="not a other results file"):
        ResultsFile(path, "other", {"steps": 4}, lambda r: r["k"], resume=True)
    path.write_text("{not json")
    with pytest.raises(CampaignError, match="cannot read"):
        ResultsFile(path, "tool", {"steps": 4}, lambda r: r["k"], resume=True)


#: The small campaign: IMU noise (the walks whose result depends on the seed), readings (a) on one
#: component and (c), 2 steps each: 3 walks.
CAMPAIGN = ["--conditions", "imu_noise_0.5", "--gains", "tuned", "--readings", "a", "c", "--components", "0",
            "--steps", "2", "--no-linear"]


def _campaign(tmp_path, name, *extra, timeout=900):
    import subprocess

    out = tmp_path / f"{name}.json"
    r = subprocess.run([sys.executable, str(REPO / "bench" / "robustness.py"), *CAMPAIGN, "--json", str(out), *extra],
                       capture_output=True, text=True, cwd=REPO, timeout=timeout)
    assert r.returncode == 0, r.stdout + r.stderr
    return json.loads(out.read_text()), r.stdout


def _walks(doc):
    """Every walk without its wall time (the only field that may differ between runs), by identity."""
    return {(w["condition"], w["gains"], w["reading"], w["component"], w["amplitude_deg_s"]): {k: v for k, v in w.items() if k != "wall_s"}
            for w in doc["walks"]}


@pytest.mark.slow
def test_campaign_on_a_local_cluster_killed_and_resumed_equals_one_run(tmp_path):
    """An uninterrupted run (process pool) against a dask LocalCluster run killed (SIGKILL of the whole process
    group) after its first finished walk and resumed: the same walks, bit for bit; the killed run's file held the
    finished walks. A subset run (reading (c) alone) reproduces its walk of the full run (same noise)."""
    from .campaign_kill import kill_after_first_job

    full, out = _campaign(tmp_path, "full", "--workers", "2")
    assert full["meta"]["complete"] and len(full["walks"]) == 3 and "ETA" in out

    path = tmp_path / "dask.json"
    kill_after_first_job([sys.executable, str(REPO / "bench" / "robustness.py"), *CAMPAIGN, "--json", str(path),
                          "--executor", "dask", "--workers", "1"], path, REPO, timeout=600)
    killed = json.loads(path.read_text())
    assert 1 <= len(killed["walks"]) < 3 and not killed["meta"]["complete"]
    done_before = len(killed["walks"])

    resumed, out = _campaign(tmp_path, "dask", "--executor", "dask", "--workers", "1", "--resume")
    assert f"({done_before} already in" in out
    assert resumed["meta"]["complete"] and resumed["meta"]["resumed_walks"] == done_before
    assert _walks(resumed) == _walks(full)

    sub, _ = _campaign(tmp_path, "subset", "--readings", "c")
    ((key, walk),) = _walks(sub).items()
    assert walk == _walks(full)[key]


def test_feedback_torque_limit_is_checked_and_recorded(tmp_path):
    """``--feedback-torque-limit``: a bad value stops the bench before any walk, naming the flag; a valid one
    runs every walk's controllers with it and is recorded in the settings and in each walk (one 2-step walk
    from x*, where the limit is never reached: the walk is the paper's law's)."""
    import subprocess

    bad = subprocess.run([sys.executable, str(REPO / "bench" / "robustness.py"), "--feedback-torque-limit", "-1",
                          "--json", str(tmp_path / "bad.json")], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert bad.returncode == 2 and "--feedback-torque-limit: feedback_torque_limit = -1.0 N m must be 0 (off)" in bad.stderr
    assert not (tmp_path / "bad.json").exists()
    args = ["--conditions", "nominal", "--gains", "tuned", "--readings", "c", "--steps", "2", "--no-linear"]
    docs = {}
    for name, extra in (("limited", ["--feedback-torque-limit", "100"]), ("paper", [])):
        out = tmp_path / f"{name}.json"
        r = subprocess.run([sys.executable, str(REPO / "bench" / "robustness.py"), *args, "--json", str(out), *extra],
                           capture_output=True, text=True, cwd=REPO, timeout=600)
        assert r.returncode == 0, r.stdout + r.stderr
        docs[name] = json.loads(out.read_text())
    (lim,), (paper,) = docs["limited"]["walks"], docs["paper"]["walks"]
    assert docs["limited"]["meta"]["settings"]["feedback_torque_limit"] == 100.0 and lim["feedback_torque_limit"] == 100.0
    assert "feedback_torque_limit" not in docs["paper"]["meta"]["settings"] and paper["feedback_torque_limit"] == 0.0
    assert lim["completed"] and lim["final_deviation"] == paper["final_deviation"]
