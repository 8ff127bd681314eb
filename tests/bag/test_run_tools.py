"""biped-analyze and biped-animate on bags: a synthetic bag (the project's writer) with a known geometric
decay, and a short real lockstep run recorded by the recorder (markers included)."""

from __future__ import annotations

import json
import os
import signal
import sys
import time

import numpy as np
import pytest

from tests.domains import fresh_domain
from rclpy.serialization import serialize_message

from biped_core.layout import HUMAN, NQ, NX, PROSTHESIS, Stance
from biped_core.measurements import PhaseMeasurement
from biped_bag.bag import open_bag
from biped_bag.format import PARAMETER_EVENT_TYPE, PARAMETER_SNAPSHOT_TOPIC
from biped_bag.writer import BagWriter
from biped_ros.conversions import effort_command_to_msg, phase_to_msg, state_to_msg
from biped_ros.topics import BIPED_MARKERS, BIPED_STATE, COMMAND_TOPIC, GAIT_PHASE, PROSTHESIS_NODE

from .conftest import REPO

pytestmark = pytest.mark.ros

T_EPOCH = 1_700_000_000_000_000_000
RHO, D0, STRIDES, TICKS_PER_STEP = 0.8, 0.05, 8, 4
#: the lifted posture of the controllers' baseline: swing foot well above the ground, so no impact
#: can be reproduced from the synthetic states (the section falls back to the sampled state)
X_STAR = np.concatenate([[0.0, 0.0, 0.05, 0.0, 0.15, 0.05, 0.0, -0.35, 0.6], np.zeros(NQ)])


def write_synthetic_run(bag_dir):
    """STRIDES strides of 2 x TICKS_PER_STEP ticks at 1 kHz; in stride k every state is
    x* + D0 RHO^k e; a k0 change of the prosthesis controller received at tick 19."""
    from rcl_interfaces.msg import Parameter, ParameterEvent, ParameterType, ParameterValue

    e = np.random.default_rng(1).normal(size=NX)
    e /= np.linalg.norm(e)
    w = BagWriter(bag_dir)
    keys = {t: w.add_topic(t, "sensor_msgs/msg/JointState") for t in (BIPED_STATE.name, GAIT_PHASE.name)}
    for t in COMMAND_TOPIC.values():
        keys[t.name] = w.add_topic(t.name, t.msg_type)
    snap = w.add_topic(PARAMETER_SNAPSHOT_TOPIC, PARAMETER_EVENT_TYPE)
    events = w.add_topic("/parameter_events", PARAMETER_EVENT_TYPE)

    def k0_event(value, snapshot):
        p = Parameter(name="k0", value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=value))
        kw = {"new_parameters": [p]} if snapshot else {"changed_parameters": [p]}
        return serialize_message(ParameterEvent(node=f"/{PROSTHESIS_NODE}", **kw))

    w.write(snap, T_EPOCH - 1000, k0_event(100.0, True))
    tick = 0
    for k in range(STRIDES):
        x = X_STAR + D0 * RHO**k * e
        for stance in (Stance.RIGHT, Stance.LEFT):
            for _ in range(TICKS_PER_STEP):
                ns, log = tick * 1_000_000, T_EPOCH + tick * 1_000_000
                w.write(keys[BIPED_STATE.name], log, serialize_message(state_to_msg(x, stance, stamp_ns=ns)))
                ph = PhaseMeasurement(0.01 * tick, 1.0, stance)
                w.write(keys[GAIT_PHASE.name], log, serialize_message(phase_to_msg(ph, stamp_ns=ns)))
                uh = np.array([0.1 * tick, -2.0, 3.0])
                up = np.array([1.0, -7.5 if tick == 13 else 0.5, 0.0])
                for sub, u in ((HUMAN, uh), (PROSTHESIS, up)):
                    msg = effort_command_to_msg(sub, u, stamp_ns=ns)
                    w.write(keys[COMMAND_TOPIC[sub.name].name], log + 500, serialize_message(msg))
                if tick == 19:
                    w.write(events, log + 700, k0_event(150.0, False))
                tick += 1
    w.close()
    return tick


@pytest.fixture(scope="module")
def synthetic_bag(tmp_path_factory):
    path = tmp_path_factory.mktemp("synthetic") / "run"
    n = write_synthetic_run(path)
    return path, n


def _analyze(args, capsys):
    from biped_ros.analyze import main

    code = main(args)
    out = capsys.readouterr()
    return code, out.out, out.err


def test_analysis_recovers_the_geometric_decay_of_a_synthetic_bag(synthetic_bag, capsys, tmp_path):
    path, n_ticks = synthetic_bag
    x_star = ",".join(repr(float(v)) for v in X_STAR)
    code, out, err = _analyze([str(path), "--json", "--x-star", x_star, "--transient", "0", "--plots", str(tmp_path / "plots")], capsys)
    assert code == 0, err
    r = json.loads(out)
    for key in ("steps", "deviation_per_stride", "contraction_rate", "gain_changes", "contraction_fit", "peak_torques",
                "poincare_states", "predicted_rho", "x_star_source"):
        assert key in r, key
    assert r["ticks"] == n_ticks and r["steps"] == 2 * STRIDES - 1 and r["strides"] == STRIDES
    assert r["section_methods"] == ["initial"] + ["sample"] * (STRIDES - 1)  # no impact to reproduce
    assert np.allclose(r["deviation_per_stride"], D0 * RHO ** np.arange(STRIDES), rtol=1e-12)
    assert r["contraction_rate"] == pytest.approx(RHO, abs=1e-6)
    fit = r["contraction_fit"]
    assert fit["r_squared"] == pytest.approx(1.0, abs=1e-9) and fit["n_strides"] == STRIDES
    assert r["predicted_rho"] is None and r["x_star_source"] == "--x-star"
    # the gains: k0 = 100 at the start, 150 received at tick 19, applied at the impact of tick 20,
    # so stride 3 (from tick 24) is the first one run with it entirely
    assert r["gains_at_start"] == {f"/{PROSTHESIS_NODE}": {"k0": 100.0}}
    (chg,) = r["gain_changes"]
    assert (chg["node"], chg["name"], chg["value"]) == (f"/{PROSTHESIS_NODE}", "k0", 150.0)
    assert chg["sim_time_s"] == pytest.approx(0.019) and chg["applied_at_impact_s"] == pytest.approx(0.020)
    assert chg["first_full_stride"] == 3
    peaks = r["peak_torques"]
    assert set(peaks) == set(HUMAN.input_names) | set(PROSTHESIS.input_names)
    assert peaks["right_hip_roll"] == pytest.approx(0.1 * (n_ticks - 1)) and peaks["left_hip_pitch"] == 7.5
    for name in ("torso_phase_portraits.png", "deviation_per_stride.png", "joint_torques.png"):
        assert (tmp_path / "plots" / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    # the default transient (1 stride) and the predicted-rho hook
    code, out, _ = _analyze([str(path), "--json", "--x-star", x_star, "--predicted-rho", "0.75"], capsys)
    r = json.loads(out)
    assert r["contraction_rate"] == pytest.approx(RHO, abs=1e-6) and r["contraction_fit"]["first_stride"] == 1
    assert r["predicted_rho"] == 0.75 and r["rate_over_predicted"] == pytest.approx(RHO / 0.75, abs=1e-6)
    code, out, _ = _analyze([str(path), "--x-star", x_star], capsys)  # the text summary
    assert code == 0 and f"contraction rate of |x_k - x*|: {RHO:.6f} per stride" in out and "gain change: /prosthesis_controller k0" in out


def test_default_x_star_is_the_shipped_gaits(synthetic_bag, capsys):
    from biped_core.gait import Gait, default_gait_path

    code, out, err = _analyze([str(synthetic_bag[0]), "--json"], capsys)
    assert code == 0, err
    r = json.loads(out)
    if default_gait_path().is_file():
        assert r["x_star"] == Gait.load().x_star.tolist() and r["x_star_source"].startswith("gait file")
    else:  # until the gait file lands: everything but the deviations, and a warning saying why
        assert r["x_star"] is None and r["deviation_per_stride"] is None and r["contraction_rate"] is None
        assert "warning: no x*" in err and "--x-star" in err
        assert r["steps"] == 2 * STRIDES - 1 and r["gain_changes"]


def test_fast_joint_state_parser_equals_the_generic_decoder(synthetic_bag):
    from biped_bag.cdr import decode_joint_state
    from biped_bag.run_reader import joint_state_tuple

    bag = open_bag(synthetic_bag[0])
    topics = [BIPED_STATE.name, GAIT_PHASE.name] + [t.name for t in COMMAND_TOPIC.values()]
    raw = list(bag.messages(topics, raw=True))
    decoded = list(bag.messages(topics))
    assert len(raw) == len(decoded) > 0
    for (_, _, data), (_, _, msg) in zip(raw, decoded):
        a, b = joint_state_tuple(decode_joint_state(data)), joint_state_tuple(msg)
        assert a[:3] == b[:3]
        for x, y in zip(a[3:], b[3:]):
            assert x.tobytes() == y.tobytes()


def test_analysis_errors_name_the_bag(tmp_path, capsys, synthetic_bag):
    code, _, err = _analyze([str(tmp_path / "missing")], capsys)
    assert code == 2 and "missing" in err and "BagNotFoundError" in err
    w = BagWriter(tmp_path / "empty")
    w.add_topic("/clock", "rosgraph_msgs/msg/Clock")
    w.close()
    code, _, err = _analyze([str(tmp_path / "empty")], capsys)
    assert code == 2 and "RunDataError" in err and "no /biped/state messages" in err and "empty" in err
    code, _, err = _analyze([str(synthetic_bag[0]), "--x-star", "1,2,3"], capsys)
    assert code == 2 and "--x-star must be 18 finite numbers" in err
    code, _, err = _analyze([str(synthetic_bag[0]), "--gait", str(tmp_path / "no_gait.npz")], capsys)
    assert code == 2 and "GaitFileError" in err and "no_gait.npz" in err
    (tmp_path / "cut").mkdir()
    (tmp_path / "cut" / "cut_0.mcap").write_bytes((synthetic_bag[0] / "run_0.mcap").read_bytes()[:4000])
    code, _, err = _analyze([str(tmp_path / "cut")], capsys)
    assert code == 2 and "biped-bag recover" in err


def test_animation_of_a_synthetic_bag_has_the_expected_frames(synthetic_bag, tmp_path, capsys):
    from PIL import Image

    from biped_ros.animate import main

    path, n_ticks = synthetic_bag
    out = tmp_path / "walk.gif"
    fps, speed = 25.0, 0.1
    assert main([str(path), "--out", str(out), "--fps", str(fps), "--speed", str(speed)]) == 0
    expected = int(np.floor((n_ticks - 1) * 1e-3 * fps / speed + 1e-9)) + 1
    assert f"{expected} frames" in capsys.readouterr().out
    with Image.open(out) as im:
        assert im.n_frames == expected and im.size == (640, 336)
    assert main(["--npz", str(tmp_path / "nope.npz"), "--out", str(out)]) == 2
    assert "nope.npz" in capsys.readouterr().err
    assert main([str(path), "--out", str(tmp_path / "walk.avi")]) == 2
    assert "use .gif or .mp4" in capsys.readouterr().err
    from biped_core.animation import ffmpeg_available

    if not ffmpeg_available():
        assert main([str(path), "--out", str(tmp_path / "walk.mp4")]) == 2
        assert "no ffmpeg found" in capsys.readouterr().err


def test_animation_of_an_offline_result_via_npz(model, tmp_path, capsys):
    from PIL import Image

    from biped_core.animation import animate
    from biped_core.simulate import simulate_sampled
    from biped_core.visual import save_trajectory
    from biped_ros.animate import main

    from tests.biped_core.helpers import PosturePD, lifted_state

    res = simulate_sampled(model, lifted_state(), PosturePD(), 3, raise_on_fall=False)
    npz = save_trajectory(res, tmp_path / "result.npz")
    assert main(["--npz", str(npz), "--out", str(tmp_path / "a.gif"), "--fps", "10"]) == 0
    info = animate(res, tmp_path / "b.gif", fps=10, model=model)  # the API the offline scripts call
    assert info.n_frames == int(np.floor(res.t[-1] * 10 + 1e-9)) + 1
    with Image.open(tmp_path / "a.gif") as a, Image.open(tmp_path / "b.gif") as b:
        assert a.n_frames == b.n_frames == info.n_frames


# --- a real recorded run ---------------------------------------------------------------------------------------


#: Recording attempts: a recording is used only if it holds every tick of the simulator's topics and
#: the controllers' command of every tick. The graph's writers keep 1000 samples, resend what a loaded
#: reader missed within 0.1 s (prompt heartbeats) and wait for the recorder's acknowledgements at exit,
#: and the recorder records what its readers hold when it stops; the retry is for what is left of
#: discovery timing on 2 shared cores with 4 node processes.
RECORDING_ATTEMPTS = 3


def _record_one_step(tmp, attempt):
    from biped_ros.launcher import ProcessGroup
    from biped_ros.run_walking import NODE_MODULES
    from biped_ros.summary import RunSummary
    from biped_ros.topics import HUMAN_NODE, SIM_NODE

    env = dict(os.environ, ROS_DOMAIN_ID=str(fresh_domain()),
               ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1")  # fmt: skip
    bag_dir, summary_file = tmp / f"bag{attempt}", tmp / f"summary{attempt}.json"
    group = ProcessGroup(env, grace=5.0)
    try:
        rec = group.start("recorder", [sys.executable, "-m", "biped_bag.recorder", "--bag", str(bag_dir)], log_path=str(tmp / "rec.log"))
        controllers = []
        for name in (HUMAN_NODE, PROSTHESIS_NODE):
            controllers.append(group.start(name, [sys.executable, "-m", NODE_MODULES[name]], log_path=str(tmp / f"{name}.log")))
        sim = group.start(
            SIM_NODE,
            [
                sys.executable, "-m", NODE_MODULES[SIM_NODE], "--ros-args",
                "-p", "steps:=1", "-p", "perturb_deg_s:=[-2.0]",
                "-p", f"summary_file:={summary_file}", "-p", "wait_for_nodes:=['recorder']", "-p", "startup_timeout:=40.0",
            ],
            log_path=str(tmp / "sim.log"),
        )  # fmt: skip
        sim.process.wait(timeout=90)
        assert sim.returncode == 0, (tmp / "sim.log").read_text()
        for child in controllers:  # as biped-run: the controllers first (each flushes to the recorder), then the recorder
            group.stop(child)
        rec.process.send_signal(signal.SIGINT)
        rec.process.wait(timeout=30)
        assert rec.returncode == 0, (tmp / "rec.log").read_text()
    finally:
        group.stop_all()
    return bag_dir, RunSummary.read(str(summary_file))


@pytest.fixture(scope="module")
def recorded_run(tmp_path_factory):
    """Recorder + the three nodes in lockstep: one step of the output-zeroing controllers (default,
    initial gains) from the gait's x* (right stance, -2 deg/s on every rate); the run stops right after
    the impact. Returns (bag, summary, x*)."""
    tmp = tmp_path_factory.mktemp("recorded")
    counts = []
    for attempt in range(RECORDING_ATTEMPTS):
        bag_dir, summary = _record_one_step(tmp, attempt)
        bag = open_bag(bag_dir)
        got = {t.name: t.message_count for t in bag.info.topics}
        want = {BIPED_STATE.name: summary.ticks + 1, GAIT_PHASE.name: summary.ticks,
                BIPED_MARKERS.name: len(range(0, summary.ticks, 20)) + 1}  # fmt: skip
        # the commands of ticks 0 .. ticks-1 (that of the final state too if the controller answered it)
        answered = {t.name: {m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for _, _, m in bag.messages([t.name])}
                    for t in COMMAND_TOPIC.values()}  # fmt: skip
        ticks_answered = {k: sum(i * 1_000_000 in v for i in range(summary.ticks)) for k, v in answered.items()}
        counts.append({**{k: (got.get(k, 0), v) for k, v in want.items()}, **{k: (n, summary.ticks) for k, n in ticks_answered.items()}})
        if all(got.get(k) == v for k, v in want.items()) and all(n == summary.ticks for n in ticks_answered.values()):
            return bag_dir, summary, np.asarray(summary.initial_state)
    raise AssertionError(f"no complete recording in {RECORDING_ATTEMPTS} attempts: (recorded, published) {counts}")


def test_real_run_analysis(recorded_run, capsys):
    bag_dir, summary, x0 = recorded_run
    assert summary.status == "completed" and summary.steps_walked == 1
    x_star = ",".join(repr(float(v)) for v in x0)
    code, out, err = _analyze([str(bag_dir), "--json", "--x-star", x_star, "--normal-force"], capsys)
    assert code == 0, err
    r = json.loads(out)
    # one section point: the initial state (right stance), 2 deg/s off x0 in each of the 9 rates
    assert r["steps"] == 1 and r["strides"] == 1 and r["section_methods"] == ["initial"]
    assert r["deviation_per_stride"][0] == pytest.approx(np.deg2rad(2.0) * 3.0, rel=1e-12)
    assert r["ticks"] == summary.ticks + 1  # every tick, plus the final state
    assert r["contraction_rate"] is None and "a fit needs" in r["contraction_fit"]["reason"]
    assert r["gain_changes"] == []
    assert set(r["gains_at_start"]) == {"/human_controller", "/prosthesis_controller"}
    assert all("k0" in g for g in r["gains_at_start"].values())
    assert set(r["peak_torques"]) == set(HUMAN.input_names) | set(PROSTHESIS.input_names)
    assert r["min_normal_force"]["value_n"] > 0 and r["min_normal_force"]["ticks_evaluated"] == summary.ticks


def test_real_run_impact_is_reproduced_from_the_recorded_tick_and_commands(recorded_run, model):
    """The impact method on recorded data: x+ of the simulator's impact (here onto the left foot) from
    the last right-stance tick and its commands, to round-off."""
    from biped_core.stride_analysis import section_states
    from biped_bag.run_reader import read_run

    bag_dir, summary, _ = recorded_run
    tk = read_run(bag_dir, parameters=False).ticks()
    sec = section_states(tk.t, tk.x, tk.stance, tk.u, model=model, section_stance=Stance.LEFT, include_initial=False)
    assert sec.method == ("impact",)
    assert np.abs(sec.x[0] - summary.impacts[0]["x_plus"]).max() < 1e-9
    assert sec.t[0] == pytest.approx(summary.impacts[0]["t_impact"], abs=1e-12)


def test_real_run_markers_are_recorded_at_their_rate(recorded_run, model):
    from biped_core.visual import stance_foot_positions
    from biped_ros.markers import NAMESPACES, SPHERE_POINTS
    from biped_bag.run_reader import read_run

    bag_dir, summary, _ = recorded_run
    bag = open_bag(bag_dir)
    msgs = list(bag.messages([BIPED_MARKERS.name]))
    ticks = summary.ticks  # ticks 0 .. ticks-1 published, then the final state at tick `ticks`
    assert len(msgs) == len(range(0, ticks, 20)) + 1
    stamps = [m.markers[0].header.stamp.sec * 10**9 + m.markers[0].header.stamp.nanosec for _, _, m in msgs]
    assert stamps == [k * 1_000_000 for k in range(0, ticks, 20)] + [ticks * 1_000_000]
    last = msgs[-1][2]
    assert [m.ns for m in last.markers] == list(NAMESPACES) and all(m.header.frame_id == "world" for m in last.markers)
    # the simulator's exact stance foot (world) vs. the one reconstructed from /biped/state
    run = read_run(bag_dir, parameters=False)
    tk = run.ticks()
    feet = stance_foot_positions(model, model.create_workspace(), tk.t, tk.x, tk.stance)
    joints = last.markers[list(NAMESPACES).index("joints")]
    right_foot = joints.points[SPHERE_POINTS.index("right_foot")]
    left_foot = joints.points[SPHERE_POINTS.index("left_foot")]
    assert np.allclose([left_foot.x, left_foot.y, left_foot.z], feet[-1], atol=1e-4)
    # the first stance foot, lifting off since the impact (less than one tick ago)
    assert np.allclose([right_foot.x, right_foot.y, right_foot.z], 0.0, atol=1e-4)
    assert tk.stance[-1] == Stance.LEFT and np.linalg.norm(feet[-1]) > 0.05


def test_real_run_animation_has_the_expected_frames(recorded_run, tmp_path, capsys):
    from PIL import Image

    from biped_ros.animate import main

    bag_dir, summary, _ = recorded_run
    out = tmp_path / "walk.gif"
    assert main([str(bag_dir), "--out", str(out), "--fps", "25", "--speed", "0.5"]) == 0, capsys.readouterr().err
    expected = int(np.floor(summary.ticks * 1e-3 * 25 / 0.5 + 1e-9)) + 1
    with Image.open(out) as im:
        assert im.n_frames == expected


def test_analysis_of_a_walk_settling_next_to_x_star_matches_the_offline_analysis(tmp_path, capsys):
    """A sampled walk converges to a periodic walk 1e-2 away from x* (at 0.5 per stride, with 1e-6 jitter, as
    the hold leaves): biped-analyze reports "settled at the floor" instead of fitting d_k into the plateau,
    and its rate is the one bench/robustness.py computes offline from the same section states."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("bench_robustness", REPO / "bench" / "robustness.py")
    rb = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = rb
    spec.loader.exec_module(rb)

    strides, rho, offset = 26, 0.5, 1e-2
    rng = np.random.default_rng(3)
    e1, e2 = np.eye(NX)[0], np.eye(NX)[NQ + 1]
    states = np.array([X_STAR + offset * e1 + 0.03 * rho**k * e2 + 1e-6 * rng.standard_normal(NX) for k in range(strides)])
    w = BagWriter(tmp_path / "settle")
    keys = {t: w.add_topic(t, "sensor_msgs/msg/JointState") for t in (BIPED_STATE.name, GAIT_PHASE.name)}
    tick = 0
    for x in states:
        for stance in (Stance.RIGHT, Stance.LEFT):
            for _ in range(TICKS_PER_STEP):
                ns = tick * 1_000_000
                w.write(keys[BIPED_STATE.name], ns, serialize_message(state_to_msg(x, stance, stamp_ns=ns)))
                w.write(keys[GAIT_PHASE.name], ns, serialize_message(phase_to_msg(PhaseMeasurement(0.01 * tick, 1.0, stance), stamp_ns=ns)))
                tick += 1
    w.close()
    star = ",".join(repr(float(v)) for v in X_STAR)
    code, out, err = _analyze([str(tmp_path / "settle"), "--json", "--x-star", star, "--section", "sample",
                               "--transient", str(rb.TRANSIENT)], capsys)
    assert code == 0, err
    r = json.loads(out)
    offline = rb.section_metrics(states, X_STAR, rb.CONDITION_BY_NAME["sampled_1kHz"])
    assert r["contraction_of"] == "stride_difference"
    assert r["settled"]["level"] == pytest.approx(np.median(offline["deviation"][-rb.TAIL:]), rel=1e-12)
    assert r["settled"]["s_floor"] == pytest.approx(offline["s_floor"], rel=1e-12)
    assert r["contraction_rate"] == pytest.approx(offline["fit_s"]["rate"], rel=1e-12)
    assert r["contraction_rate"] == pytest.approx(rho, rel=0.05)  # the walk's own contraction, not the plateau's ~1
    assert 5 <= r["settled"]["after_strides"] <= 15  # 0.03 * 0.5^k reaches 3 x 1e-6 jitter near k = 13
    code, out, _ = _analyze([str(tmp_path / "settle"), "--x-star", star, "--section", "sample", "--transient", str(rb.TRANSIENT)], capsys)
    assert f"settled at the floor |x_k - x*| = {r['settled']['level']:.3e} after {r['settled']['after_strides']} strides" in out
    assert f"contraction rate of |x_k+1 - x_k|: {r['contraction_rate']:.6f} per stride" in out
