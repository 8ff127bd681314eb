"""The robust gains (ros2_ws/config/robust.yaml, ``bmi-tune --robust``) in the 3-process graph: parameters
loaded and validated like the tuned ones, a lockstep walk from the paper's perturbation (-2 deg/s on the
torso roll rate) that equals the offline sampled simulation with the same gains."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from biped_core.gains_io import load_gains_yaml
from biped_core.layout import COORDINATE_NAMES, NQ
from biped_core.simulate import simulate_sampled

from .offline import controllers_for, sampled_controller
from .test_tuned_walk import STEPS, TOL, biped_run

pytestmark = pytest.mark.ros

REPO = Path(__file__).resolve().parents[2]
ROBUST = REPO / "ros2_ws" / "config" / "robust.yaml"


def test_robust_gains_walk_in_lockstep_from_the_paper_perturbation(ros_env, tmp_path, model):
    assert ROBUST.is_file(), "ros2_ws/config/robust.yaml is missing: run bmi-tune --robust"
    proc, s = biped_run(ros_env, tmp_path, "--gains", "robust")
    assert s.status == "completed" and s.steps_walked == STEPS
    assert "gains at the start: robust" in proc.out
    want = np.zeros(NQ)
    want[COORDINATE_NAMES.index("torso_roll")] = -2.0
    np.testing.assert_array_equal(s.perturbation_deg_s, want)
    x0 = np.asarray(s.initial_state).copy()
    x0[NQ:] += np.deg2rad(want)
    gains = load_gains_yaml(ROBUST)
    ref = simulate_sampled(model, x0, sampled_controller(model, *controllers_for(gains)), STEPS, dt=s.control_period)
    assert ref.n_steps == STEPS
    err = np.abs(s.impact_states - ref.impact_states).max()
    print(f"\nrobust gains, {STEPS} steps: max |x+_ros - x+_simulate_sampled| = {err:.3g}; deviation per step {s.deviations}")
    assert err <= TOL
    # the robust gains are not the tuned ones (the run really used the other file)
    tuned = load_gains_yaml(REPO / "ros2_ws" / "config" / "tuned.yaml")
    assert not np.allclose(gains[1].right_stance.H_imu, tuned[1].right_stance.H_imu)
