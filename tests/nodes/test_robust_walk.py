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
