"""Scenario files and channel weights of ``bmi-tune --robust`` (no biped linearization needed)."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from biped_core.disturbances import CHANNEL_NAMES, N_CHANNELS
from bmi_tuner.errors import BMIOptionError
from bmi_tuner.robust_biped import SCENARIO_KEYS, channel_weights, load_scenarios

REPO = Path(__file__).resolve().parents[2]


def test_weights_by_channel_and_by_kind():
    w = channel_weights({"torque": 0.0, "imu_bias_left_thigh_yaw": 2.0, "ground_1": 0.5})
    assert w.shape == (N_CHANNELS,)
    for name, value in zip(CHANNEL_NAMES, w):
        want = 0.0 if name.startswith("torque_") else 2.0 if name == "imu_bias_left_thigh_yaw" else 0.5 if name == "ground_1" else 1.0
        assert value == want, name
    np.testing.assert_array_equal(channel_weights(None), np.ones(N_CHANNELS))


@pytest.mark.parametrize("weights,match", [({"gravel": 1}, "unknown disturbance channel"), ({"ground_0": -1}, ">= 0"),
                                           ({"ground_0": "x"}, "number"), ({n: 0 for n in CHANNEL_NAMES}, "every channel")])
def test_bad_weights_name_the_problem(weights, match):
    with pytest.raises(BMIOptionError, match=match):
        channel_weights(weights)


def test_shipped_scenario_file_loads_and_bad_files_are_rejected(tmp_path):
    data = load_scenarios(REPO / "ros2_ws" / "config" / "robust_scenarios.yaml")
    assert set(data) <= set(SCENARIO_KEYS) and data["rho_max"] == 0.5
    bad = tmp_path / "bad.yaml"
    bad.write_text("weights: {ground_0: 1}\nspeed: 3\n")
    with pytest.raises(BMIOptionError, match="unknown key"):
        load_scenarios(bad)
    with pytest.raises(FileNotFoundError, match="--scenarios"):
        load_scenarios(tmp_path / "missing.yaml")


def test_cli_reports_a_missing_scenario_file_before_any_work(tmp_path):
    r = subprocess.run([sys.executable, "-m", "bmi_tuner.cli", "--robust", "--scenarios", str(tmp_path / "nope.yaml")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "not found" in r.stderr
    assert not (tmp_path / "robust.yaml").exists()
