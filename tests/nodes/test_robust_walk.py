"""The robust gains (ros2_ws/config/robust.yaml, ``bmi-tune --robust``) in the 3-process graph: parameters
loaded and validated like the tuned ones, a lockstep walk from the paper's perturbation (-2 deg/s on the
torso roll rate) that equals the offline sampled simulation with the same gains."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from biped_core.gains_io import load_gains_yaml

from .test_tuned_walk import assert_walk_matches_offline, biped_run

pytestmark = pytest.mark.ros

REPO = Path(__file__).resolve().parents[2]
ROBUST = REPO / "ros2_ws" / "config" / "robust.yaml"


def test_robust_gains_walk_in_lockstep_from_the_paper_perturbation(ros_env, tmp_path, model):
    assert ROBUST.is_file(), "ros2_ws/config/robust.yaml is missing: run bmi-tune --robust"
    proc, s = biped_run(ros_env, tmp_path, "--gains", "robust")
    assert "gains at the start: robust" in proc.out
    gains = load_gains_yaml(ROBUST)
    assert_walk_matches_offline(s, model, gains, "robust")
    # the robust gains are not the tuned ones (the run really used the other file)
    tuned = load_gains_yaml(REPO / "ros2_ws" / "config" / "tuned.yaml")
    assert not np.allclose(gains[1].right_stance.H_imu, tuned[1].right_stance.H_imu)


@pytest.mark.slow  # a second graph launch (~15 s): the suite's default run stays within its 5 minutes
def test_the_prosthesis_filters_its_imu_angles_in_the_graph_as_offline(ros_env, tmp_path, model):
    """``--imu-filter-tau 0.1``: the prosthesis node runs its thigh-IMU angles through the complementary
    filter (biped_core.estimation) and the lockstep run equals the offline sampled simulation whose
    prosthesis is wrapped in FilteredProsthesis with the same filter (to TOL); the unfiltered offline run
    is farther away than 100 TOL, so the comparison can tell the two apart."""
    from biped_core.estimation import ComplementaryFilter, FilteredProsthesis
    from biped_core.layout import COORDINATE_NAMES, NQ
    from biped_core.simulate import simulate_sampled

    from .offline import controllers_for, sampled_controller
    from .test_tuned_walk import STEPS, TOL, TUNED

    proc, s = biped_run(ros_env, tmp_path, "--imu-filter-tau", "0.1")
    assert "thigh-IMU angles filtered: complementary filter, tau = 0.1 s" in proc.logs["prosthesis_controller.log"]
    assert s.status == "completed" and s.steps_walked == STEPS
    x0 = np.asarray(s.initial_state).copy()
    x0[NQ + COORDINATE_NAMES.index("torso_roll")] += np.deg2rad(-2.0)
    human, prosthesis = controllers_for(load_gains_yaml(TUNED))
    filtered = FilteredProsthesis(prosthesis, ComplementaryFilter(0.1, s.control_period))
    ref = simulate_sampled(model, x0, sampled_controller(model, human, filtered), STEPS, dt=s.control_period)
    raw = simulate_sampled(model, x0, sampled_controller(model, human, prosthesis), STEPS, dt=s.control_period)
    err = np.abs(s.impact_states - ref.impact_states).max()
    gap = np.abs(s.impact_states - raw.impact_states).max()
    print(f"\nfiltered IMU angles, {STEPS} steps: |ros - offline filtered| = {err:.3g}, |ros - offline raw| = {gap:.3g}")
    assert err <= TOL
    assert gap > 100 * TOL


@pytest.mark.slow  # a third graph launch, like the one above
def test_gains_with_the_impact_correction_walk_in_the_graph_as_offline(ros_env, tmp_path, model):
    """A gain file with ``impact_correction: 0.5`` (the tuned xi): both controller nodes run the corrected
    law (the parameter is part of the gain set) and the lockstep run from the paper's perturbation equals
    the offline sampled simulation of the same gains (to TOL); the uncorrected law is farther away."""
    from biped_core.gains_io import write_gains_yaml

    from .test_tuned_walk import STEPS, TOL, TUNED

    h, p = load_gains_yaml(TUNED)
    gains = (h.with_changes(impact_correction=0.5), p.with_changes(impact_correction=0.5))
    path = write_gains_yaml(tmp_path / "corrected.yaml", *gains, "tuned xi, impact correction 0.5")
    proc, s = biped_run(ros_env, tmp_path, "--gains", str(path))
    assert_walk_matches_offline(s, model, gains, "tuned + impact correction")
    from biped_core.layout import COORDINATE_NAMES, NQ
    from biped_core.simulate import simulate_sampled

    from .offline import controllers_for, sampled_controller

    x0 = np.asarray(s.initial_state).copy()
    x0[NQ + COORDINATE_NAMES.index("torso_roll")] += np.deg2rad(-2.0)
    raw = simulate_sampled(model, x0, sampled_controller(model, *controllers_for((h, p))), STEPS, dt=s.control_period)
    assert np.abs(s.impact_states - raw.impact_states).max() > 100 * TOL


@pytest.mark.slow  # a fourth graph launch, like the ones above
def test_the_feedback_torque_limit_runs_in_the_graph_as_offline(ros_env, tmp_path, model):
    """``--feedback-torque-limit 20``: both controller nodes clip each joint's feedback torque at 20 N m (their
    read-only ``feedback_torque_limit``) and the lockstep run from the paper's perturbation equals the offline
    sampled simulation with the same limit (to TOL); the unlimited offline run is farther away than 100 TOL
    (at 20 N m the limit is reached in the first step after the perturbation)."""
    from biped_core.layout import COORDINATE_NAMES, NQ
    from biped_core.simulate import simulate_sampled
    from biped_ros.controller_factory import ControllerSettings

    from .offline import controllers_for, sampled_controller
    from .test_tuned_walk import STEPS, TOL, TUNED

    proc, s = biped_run(ros_env, tmp_path, "--feedback-torque-limit", "20")
    assert s.status == "completed" and s.steps_walked == STEPS
    x0 = np.asarray(s.initial_state).copy()
    x0[NQ + COORDINATE_NAMES.index("torso_roll")] += np.deg2rad(-2.0)
    gains = load_gains_yaml(TUNED)
    runs = {}
    for lim in (20.0, 0.0):
        human, prosthesis = controllers_for(gains, ControllerSettings(control_period=s.control_period, feedback_torque_limit=lim))
        runs[lim] = simulate_sampled(model, x0, sampled_controller(model, human, prosthesis), STEPS, dt=s.control_period)
    err = np.abs(s.impact_states - runs[20.0].impact_states).max()
    gap = np.abs(s.impact_states - runs[0.0].impact_states).max()
    print(f"\nfeedback torque limit 20 N m, {STEPS} steps: |ros - offline limited| = {err:.3g}, |ros - offline unlimited| = {gap:.3g}")
    assert err <= TOL
    assert gap > 100 * TOL
