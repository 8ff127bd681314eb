"""The tuned gains in the 3-process graph, through ``biped-run``: a short default run (tuned gains, the
paper's -2 deg/s on the torso roll rate) reproduces the offline sampled simulation, and ``--tune-after``
changes the gains at the impact that ends step N -- the run then equals the offline loop that switches
controllers at that impact.

Each run is 4 steps (~2 s of sim time) in lockstep, without a bag."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from biped_core.gains_io import load_gains_yaml
from biped_core.gains import initial_gains
from biped_core.layout import COORDINATE_NAMES, NQ, Stance
from biped_core.simulate import simulate_sampled

from .offline import controllers_for, offline_lockstep, sampled_controller

pytestmark = pytest.mark.ros

REPO = Path(__file__).resolve().parents[2]
TUNED = REPO / "ros2_ws" / "config" / "tuned.yaml"
STEPS = 4
#: The ROS run against the offline loops: the conversions are exact and the core calls the same, so
#: the difference is round-off at most; 1e-9 is the requirement.
TOL = 1e-9


def biped_run(env, tmp_path, *args, timeout=180, during=None):
    """Run ``biped-run`` to the end (``during(proc)`` is polled while it runs); return (proc, summary)."""
    from biped_ros.summary import RunSummary

    summary = tmp_path / "summary.json"
    proc = subprocess.Popen(
        [sys.executable, "-m", "biped_ros.run_walking", "--steps", str(STEPS), "--no-bag", "--summary", str(summary),
         "--log-dir", str(tmp_path / "logs"), *args],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO,
    )  # fmt: skip
    deadline = time.monotonic() + timeout
    while proc.poll() is None and time.monotonic() < deadline:
        if during is not None:
            during(proc)
        time.sleep(0.02)
    out, err = proc.communicate(timeout=30)
    logs = {p.name: p.read_text() for p in (tmp_path / "logs").glob("*.log")}
    proc.out, proc.err, proc.logs = out, err, logs
    assert proc.returncode == 0, (out, err, logs)
    return proc, RunSummary.read(str(summary))


def assert_walk_matches_offline(s, model, gains, label: str) -> None:
    """A completed run of the paper's default perturbation (-2 deg/s on the torso roll rate, reading (a))
    equals the core's offline sampled simulation with ``gains``: impact states to :data:`TOL`, impact
    times to 1e-12 s."""
    assert s.status == "completed" and s.steps_walked == STEPS
    want = np.zeros(NQ)
    want[COORDINATE_NAMES.index("torso_roll")] = -2.0
    np.testing.assert_array_equal(s.perturbation_deg_s, want)
    x0 = np.asarray(s.initial_state).copy()
    x0[NQ:] += np.deg2rad(want)
    ref = simulate_sampled(model, x0, sampled_controller(model, *controllers_for(gains)), STEPS, dt=s.control_period)
    assert ref.n_steps == STEPS
    err = np.abs(s.impact_states - ref.impact_states).max()
    print(f"\n{label} gains, {STEPS} steps: max |x+_ros - x+_simulate_sampled| = {err:.3g}; deviation per step {s.deviations}")
    assert err <= TOL
    np.testing.assert_allclose([imp["t_impact"] for imp in s.impacts], [r.t_impact for r in ref.steps], rtol=0, atol=1e-12)


def test_default_run_walks_with_the_tuned_gains_and_matches_the_offline_sampled_simulation(ros_env, tmp_path, model):
    """Defaults: tuned gains (ros2_ws/config/tuned.yaml), -2 deg/s on the torso roll rate (reading (a))."""
    proc, s = biped_run(ros_env, tmp_path)
    assert "gains at the start: tuned" in proc.out
    assert "initial perturbation: -2 deg/s on d torso_roll (one velocity component: reading (a)" in proc.out
    assert_walk_matches_offline(s, model, load_gains_yaml(TUNED), "tuned")


CORRECTED = REPO / "ros2_ws" / "config" / "corrected.yaml"


@pytest.mark.parametrize("pushed", [TUNED, CORRECTED], ids=["tuned", "corrected"])
def test_tune_after_changes_the_gains_at_the_impact_that_ends_step_n(ros_env, tmp_path, model, ros_context, pushed):
    """``--gains initial --tune-after 2 [--tune-gains FILE]``: the tuner pushes during step 2, both
    controllers accept and apply the pushed gains at the impact ending step 2; the run equals the offline
    loop that switches there. ``corrected.yaml`` carries the post-impact correction (impact_correction
    0.5), which is pushed and applied with the other gains.
    The tuner subscribes to /gait/phase only (read from the graph while it runs). Unperturbed start:
    from -2 deg/s no hand-over converges (see the README, `bench/handover.py`)."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from biped_core.layout import TUNER_SUBSCRIPTIONS
    from biped_ros.graph import subscriptions_of_node
    from biped_ros.topics import TUNER_NODE

    from biped_ros.topics import GRAPH_PUBLISHED, message_class

    allowed = TUNER_SUBSCRIPTIONS[TUNER_NODE]
    probe = rclpy.create_node("tuner_probe", context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(probe)
    seen, gate = [], []

    def watch(_proc):
        # The simulator holds tick 0 until the node "gate" hears every topic (--wait-for gate), and the
        # gate opens only once the probe has seen the tuner's subscription: on a loaded machine the probe's
        # discovery can take longer than step 1, and the tuner drops its subscription when step 2 begins.
        for _ in range(50):  # drain what the gate's readers hold (they must ack the run's tail)
            executor.spin_once(timeout_sec=0.0)
        subs = subscriptions_of_node(probe, TUNER_NODE)
        if not seen or subs != seen[-1]:
            seen.append(subs)
        if not gate and set(allowed) <= subs:
            gate.append(rclpy.create_node("gate", context=ros_context))
            for t in GRAPH_PUBLISHED:
                gate[0].create_subscription(message_class(t.msg_type), t.name, lambda _m: None, 10)
            executor.add_node(gate[0])

    try:
        proc, s = biped_run(ros_env, tmp_path, "--gains", "initial", "--tune-after", "2", "--perturb-deg-s", "0",
                            "--tune-gains", str(pushed), "--wait-for", "gate", during=watch)
    finally:
        for node in (probe, *gate):
            node.destroy_node()
    assert s.status == "completed" and s.steps_walked == STEPS
    assert set(allowed) in seen, f"never saw the tuner's subscription: {seen}"
    assert all(subs <= allowed for subs in seen), seen
    assert "initial perturbation: none" in proc.out

    # the summary: pushed in step 2, accepted by both, applied at the impact ending step 2
    assert "bmi_tuner pushed the tuned gains" in proc.out and " in step 2 (t = " in proc.out, proc.out
    assert "human_controller accepted, prosthesis_controller accepted" in proc.out
    for node in ("human_controller", "prosthesis_controller"):
        assert f"{node} applied new gains at t = " in proc.out and "(the impact ending step 2)" in proc.out, proc.out
        stats = json.loads((tmp_path / "logs" / f"{node}.stats.json").read_text())
        (applied,) = stats["gains_applied"]
        if pushed == CORRECTED:
            assert "impact_correction 0 -> 0.5" in applied["changes"], applied
        first_tick_after = np.ceil(s.impacts[1]["t_impact"] / s.control_period) * s.control_period
        assert applied["t"] == pytest.approx(first_tick_after, abs=1e-9)
    assert "bmi_tuner" in proc.logs["bmi_tuner.log"] and "accepted the tuned gains" in proc.logs["bmi_tuner.log"]

    initial = controllers_for(initial_gains())
    gains = load_gains_yaml(pushed)
    assert [g.impact_correction for g in gains] == ([0.5, 0.5] if pushed == CORRECTED else [0.0, 0.0])
    tuned = controllers_for(gains)
    x0 = np.asarray(s.initial_state)
    _, impacts, reason = offline_lockstep(model, x0, Stance.RIGHT, *initial, steps=STEPS, switch=(2, *tuned))
    assert reason == ""
    err = np.abs(s.impact_states - np.array([r.x_plus for r in impacts])).max()
    print(f"\n--tune-after 2: max |x+_ros - x+_offline (switch at impact 1)| = {err:.3g}; deviation per step {s.deviations}")
    assert err <= TOL
