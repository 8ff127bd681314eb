"""The simulator's measurement step: ideal by default, repeatable noise and bias when asked."""

from __future__ import annotations

import numpy as np
import pytest

from biped_core.errors import ParameterError
from biped_core.layout import NQ, Stance
from biped_core.simulate import HybridState
from biped_ros.controller_factory import INITIAL_POSTURE
from biped_ros.sensors import ImuNoise, sense


@pytest.fixture()
def state():
    return HybridState(0.0, np.concatenate([INITIAL_POSTURE, np.linspace(-1, 1, NQ)]), Stance.RIGHT)


def test_default_noise_is_ideal(model, ws, state):
    a = sense(model, ws, state, np.zeros(6))
    b = sense(model, ws, state, np.zeros(6), ImuNoise(), np.random.default_rng(0))
    for leg in Stance:
        assert a.imu[leg].quaternion_xyzw.tobytes() == b.imu[leg].quaternion_xyzw.tobytes()
        assert a.imu[leg].angular_velocity.tobytes() == b.imu[leg].angular_velocity.tobytes()


def test_noise_and_bias_are_applied_and_repeatable(model, ws, state):
    ideal = sense(model, ws, state, np.zeros(6))
    noise = ImuNoise(orientation_std=1e-3, gyro_std=1e-2, gyro_bias=(0.1, 0.0, 0.0), accel_std=0.1, seed=7)
    a = sense(model, ws, state, np.zeros(6), noise, np.random.default_rng(noise.seed))
    b = sense(model, ws, state, np.zeros(6), noise, np.random.default_rng(noise.seed))
    for leg in Stance:
        d = a.imu[leg].angular_velocity - ideal.imu[leg].angular_velocity
        assert 0.05 < d[0] < 0.15 and np.all(np.abs(d[1:]) < 0.06)  # bias 0.1 + noise 0.01
        assert np.isclose(np.linalg.norm(a.imu[leg].quaternion_xyzw), 1.0)
        angle = 2 * np.arccos(min(1.0, abs(a.imu[leg].quaternion_xyzw @ ideal.imu[leg].quaternion_xyzw)))
        assert 0 < angle < 1e-2
        np.testing.assert_array_equal(a.imu[leg].angular_velocity, b.imu[leg].angular_velocity)
    np.testing.assert_array_equal(a.x, ideal.x)  # the ground truth is never corrupted


def test_noise_parameters_are_validated(model, ws):
    with pytest.raises(ParameterError, match="gyro_std"):
        ImuNoise(gyro_std=-1.0)
    with pytest.raises(ParameterError, match="gyro_bias"):
        ImuNoise(gyro_bias=(0.0, 1.0))
    with pytest.raises(ValueError, match="no random generator"):
        sense(model, ws, HybridState(0.0, np.zeros(18), Stance.RIGHT), np.zeros(6), ImuNoise(gyro_std=1.0))
