"""World-frame geometry (two FK paths agree), trajectories from results and from samples, npz storage."""

import numpy as np
import pinocchio as pin
import pytest

from biped_core.errors import StateShapeError
from biped_core.kinematics import frame_positions, rot_zxy
from biped_core.layout import NQ, NX, Stance
from biped_core.simulate import simulate, simulate_sampled
from biped_core.visual import (
    POINT_NAMES,
    SEGMENTS,
    TrajectoryFileError,
    head_length,
    load_trajectory,
    robot_geometry,
    save_trajectory,
    stance_foot_positions,
    trajectory_from_result,
)

from .helpers import PosturePD, lifted_state, random_state

#: Two computations of the same rigid-body positions (one FK pass + shift vs. FK with the pelvis
#: placed, or vs. frame_positions): they differ by round-off only.
FK_TOL = 1e-9


@pytest.fixture(scope="module")
def walk(model):
    """Two steps of the posture PD (then it falls): 432 samples at 1 kHz with two impacts."""
    res = simulate_sampled(model, lifted_state(), PosturePD(), 3, dt=1e-3, raise_on_fall=False)
    assert res.n_steps == 2, res.reason
    return res


def _states(rng, n=4):
    return [lifted_state()] + [random_state(rng, q_scale=0.3) for _ in range(n - 1)]


@pytest.mark.parametrize("stance", list(Stance))
def test_points_match_pinocchio_fk_with_the_pelvis_placed(model, ws, rng, stance):
    """Placing the stance foot by shifting equals FK with q_pin = (p_pelvis, q), and frame_positions."""
    pm = model.pin_model
    data = pm.createData()
    for x in _states(rng):
        foot_world = rng.normal(0, 2, 3)
        g = robot_geometry(model, ws, x, stance, foot_world)
        rel = frame_positions(model, ws, x[:NQ])
        leg = stance.name.lower()
        p_pelvis = foot_world - rel[f"{leg}_foot"]
        pin.framesForwardKinematics(pm, data, np.concatenate([p_pelvis, x[:NQ]]))
        assert np.allclose(g.stance_foot, foot_world, atol=FK_TOL, rtol=0)
        assert np.allclose(g.pelvis, p_pelvis, atol=FK_TOL, rtol=0)
        for side in (Stance.RIGHT, Stance.LEFT):
            name = side.name.lower()
            assert np.allclose(g[f"{name}_foot"], data.oMf[model.foot_frame[side]].translation, atol=FK_TOL, rtol=0)
            assert np.allclose(g[f"{name}_hip"], data.oMf[model.hip_frame[side]].translation, atol=FK_TOL, rtol=0)
            assert np.allclose(g[f"{name}_knee"], data.oMi[model.knee_joint[side]].translation, atol=FK_TOL, rtol=0)
            assert np.allclose(g[f"{name}_foot"], rel[f"{name}_foot"] + p_pelvis, atol=FK_TOL, rtol=0)
            assert np.allclose(g[f"{name}_hip"], rel[f"{name}_hip"] + p_pelvis, atol=FK_TOL, rtol=0)
        # the head and neck from the torso Euler angles (independent rotation code)
        R = rot_zxy(*x[:3])
        l_trunk = np.linalg.norm(g["neck"] - g["pelvis"])
        assert np.allclose(g["neck"], p_pelvis + R @ [0, 0, l_trunk], atol=FK_TOL, rtol=0)
        assert np.allclose(g["head"], p_pelvis + R @ [0, 0, l_trunk + head_length(model)], atol=FK_TOL, rtol=0)


def test_segment_lengths_are_the_model_lengths(model, ws, rng):
    segs = model.segments
    expected = {
        "thigh": segs["thigh"].length,
        "shank": segs["foot_depth"],
        "pelvis": 0.5 * segs["hip_separation"],
        "head": head_length(model),
    }
    for x in _states(rng, 6):
        g = robot_geometry(model, ws, x, Stance.LEFT, np.zeros(3))
        ends = g.segment_endpoints()
        assert ends.shape == (len(SEGMENTS), 2, 3)
        for (name, _a, _b), (p0, p1) in zip(SEGMENTS, ends):
            part = name.split("_")[-1]
            if part in expected:
                assert np.linalg.norm(p1 - p0) == pytest.approx(expected[part], abs=1e-12), name
        assert sorted(g.as_dict()) == sorted(POINT_NAMES)


def test_geometry_rejects_bad_inputs(model, ws):
    with pytest.raises(StateShapeError, match="stance_foot_world"):
        robot_geometry(model, ws, lifted_state(), Stance.RIGHT, np.zeros(2))
    with pytest.raises(StateShapeError, match="configuration q"):
        robot_geometry(model, ws, np.zeros(17), Stance.RIGHT, np.zeros(3))


def test_trajectory_of_a_result_uses_the_exact_step_records(model, walk):
    traj = trajectory_from_result(walk)
    # the sampled run stopped at its fall, right at the second impact: one stance change in the samples
    assert len(traj) == walk.t.size and traj.n_steps == 1
    k = traj.step_index
    for s in range(traj.n_steps + 1):
        assert np.array_equal(traj.stance_foot_world[k == s], np.broadcast_to(walk.steps[s].stance_foot_world, ((k == s).sum(), 3)))
    # the stance foot stays on its world position through each stance phase: its geometry agrees
    ws = model.create_workspace()
    for i in range(0, len(traj), 37):
        assert np.allclose(traj.geometry(model, ws, i).stance_foot, traj.stance_foot_world[i], atol=1e-12)


def test_samples_after_the_last_impact_stand_on_the_new_foot(model):
    res = simulate(model, lifted_state(), PosturePD(), 1)  # ends with a sample at the start of step 2
    traj = trajectory_from_result(res)
    assert traj.n_steps == 1 and traj.stance[-1] == Stance.LEFT
    assert np.array_equal(traj.stance_foot_world[-1], res.steps[0].stance_foot_world + res.steps[0].step_vector)
    ws = model.create_workspace()
    assert np.allclose(traj.geometry(model, ws, len(traj) - 1)["left_foot"], traj.stance_foot_world[-1], atol=1e-12)
    assert np.allclose(traj.geometry(model, ws, len(traj) - 2)["left_foot"], traj.stance_foot_world[-1], atol=1e-12)


def test_foot_positions_reconstructed_from_samples_match_the_step_records(model, walk):
    """What a recorded /biped/state gives (1 kHz samples, no positions): within 1e-5 m of the exact feet."""
    exact = trajectory_from_result(walk).stance_foot_world
    ws = model.create_workspace()
    rec = stance_foot_positions(model, ws, walk.t, walk.x, walk.stance)
    err = np.abs(rec - exact).max()
    assert err < 1e-5, err  # measured 5e-7 m
    assert np.abs(exact[-1]).max() > 0.05  # the robot did move


def test_trajectory_npz_round_trip_is_bit_exact(walk, tmp_path):
    path = save_trajectory(walk, tmp_path / "sub" / "walk.npz")
    back = load_trajectory(path)
    ref = trajectory_from_result(walk)
    for name in ("t", "x", "stance", "stance_foot_world"):
        assert np.array_equal(getattr(back, name), getattr(ref, name)), name
    save_trajectory(back, tmp_path / "again.npz")  # a Trajectory is accepted too
    assert np.array_equal(load_trajectory(tmp_path / "again.npz").x, ref.x)


def test_trajectory_file_errors_name_the_file(tmp_path):
    with pytest.raises(TrajectoryFileError, match="does not exist"):
        load_trajectory(tmp_path / "nope.npz")
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip file")
    with pytest.raises(TrajectoryFileError, match="bad.npz"):
        load_trajectory(bad)
    old = tmp_path / "old.npz"
    np.savez(old, format_version=np.array(0), t=np.zeros(1))
    with pytest.raises(TrajectoryFileError, match="format version 0"):
        load_trajectory(old)
    partial = tmp_path / "partial.npz"
    np.savez(partial, format_version=np.array(1), t=np.zeros(2), x=np.zeros((2, NX)))
    with pytest.raises(TrajectoryFileError, match="missing the arrays"):
        load_trajectory(partial)
    shapes = tmp_path / "shapes.npz"
    np.savez(shapes, format_version=np.array(1), t=np.zeros(2), x=np.zeros((3, NX)), stance=np.zeros(2), stance_foot_world=np.zeros((2, 3)))
    with pytest.raises(TrajectoryFileError, match="Trajectory.x has shape"):
        load_trajectory(shapes)
