"""The closed-loop tick of biped_core.loop: the sensing (ideal by default, repeatable noise and bias when
asked) and the plant step that carries the accelerations of the held command to the next tick's sensors."""

from __future__ import annotations

import numpy as np
import pytest

from biped_core.errors import ParameterError
from biped_core.layout import NQ, Stance
from biped_core.simulate import HybridState
from biped_core.loop import ControllerPair, ImuNoise, Plant, combine_torques, sense
from biped_core.simulate import SimOptions, advance

#: A bent-knee posture near the gait's (rad), in layout order.
INITIAL_POSTURE = (0.0, 0.0, 0.05, 0.0, 0.15, 0.05, 0.0, -0.35, 0.6)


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


class _Constant:
    """A controller that answers every measurement with the same torques (N m)."""

    def __init__(self, u):
        self.u = np.asarray(u, dtype=float)

    def command(self, _measurement):
        return self.u


def test_plant_ticks_equal_advance_and_a_fresh_sensing_bit_for_bit(model, ws, state):
    """The plant carries ddq(x_k+1, u_k) from its step to the next tick's accelerometers: the frame must
    equal the one sensed from scratch (which evaluates the dynamics again), and the states must equal
    plain ``advance`` calls. Exact equality: the same functions on the same inputs."""
    pair = ControllerPair(_Constant([1.0, -2.0, 0.5]), _Constant([0.3, 0.0, -0.7]))
    plant = Plant(model, state, 1e-3)
    ref, ref_ws, u_held = state, model.create_workspace(), np.zeros(6)
    for _ in range(20):
        frame = plant.sense()
        fresh = sense(model, ref_ws, ref, u_held)
        for leg in Stance:
            assert frame.imu[leg].linear_acceleration.tobytes() == fresh.imu[leg].linear_acceleration.tobytes()
        u = pair.command(frame)
        r = plant.step(u)
        ref, _, reason = advance(model, ref_ws, ref, u, 1e-3, SimOptions())
        u_held = u
        assert r.fall_reason == reason == ""
        assert plant.state.x.tobytes() == ref.x.tobytes()


def test_accelerometers_see_the_held_command(model, ws, state):
    """The specific force depends on the torque held over the last period (zero at tick 0): after a step
    with a large knee torque the thigh accelerometers differ from the zero-torque reading at the same state."""
    plant = Plant(model, state, 1e-3)
    u = combine_torques(np.zeros(3), np.array([0.0, 0.0, 30.0]))
    plant.step(u)
    held = plant.sense()
    zero = sense(model, ws, plant.state, np.zeros(6))
    diff = max(np.abs(held.imu[leg].linear_acceleration - zero.imu[leg].linear_acceleration).max() for leg in Stance)
    assert diff > 1e-3  # m/s^2: 30 N m on a ~kg m^2 limb moves the thigh frames' acceleration visibly


def test_combine_torques_follows_the_layout():
    from biped_core.layout import HUMAN, PROSTHESIS

    u = combine_torques(np.array([1.0, 2.0, 3.0]), np.array([4.0, 5.0, 6.0]))
    np.testing.assert_array_equal(u[list(HUMAN.u_idx)], [1, 2, 3])
    np.testing.assert_array_equal(u[list(PROSTHESIS.u_idx)], [4, 5, 6])


def test_plant_rejects_a_bad_period(model, state):
    with pytest.raises(ParameterError, match="control period"):
        Plant(model, state, 0.0)
