"""Robustness helpers: the IMU noise has the stated level and touches only psi/dpsi, the noisy closed loop
equals the exact one without noise, ground steps land where they say, section metrics."""

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from biped_core.closed_loop import decentralized_controller
from biped_core.errors import ParameterError
from biped_core.gains import initial_gains
from biped_core.gains_io import load_gains_yaml
from biped_core.layout import HUMAN, NQ, NX, PROSTHESIS, Stance
from biped_core.measurements import measure_prosthesis
from biped_core.perturbations import (
    DelayedCommand,
    ImuAngleNoise,
    NoisyProsthesisImu,
    first_affected_stride,
    ground_step,
    impact_section_states,
    stride_differences,
)
from biped_core.simulate import SimOptions, simulate

#: Relative error of a sample standard deviation from 4000 draws: 1/sqrt(2 * 4000) = 1.1 %; 5 % is > 4 sigma.
STD_REL_TOL = 0.05
TUNED = Path(__file__).resolve().parents[2] / "ros2_ws" / "config" / "tuned.yaml"


@pytest.fixture(scope="module")
def ctrl(model, gait, decoupling):
    h, p = initial_gains()
    return decentralized_controller(model, gait, h, p, decoupling=decoupling)


@pytest.fixture(scope="module")
def tuned_ctrl(model, gait, decoupling):
    """The tuned gains weigh the IMU errors (the initial ones have H_imu = 0: their prosthesis ignores psi)."""
    h, p = load_gains_yaml(TUNED)
    return decentralized_controller(model, gait, h, p, decoupling=decoupling)


@pytest.mark.parametrize("bad", [-1e-3, float("nan"), float("inf")])
def test_noise_rejects_bad_levels(bad):
    with pytest.raises(ParameterError, match="angle_std"):
        ImuAngleNoise(angle_std=bad)
    with pytest.raises(ParameterError, match="rate_std"):
        ImuAngleNoise(rate_std=bad)


def test_noise_level_and_only_psi_changes(model, ws, gait):
    noise = ImuAngleNoise.from_degrees(0.5, 0.5, seed=3)
    assert noise.angle_std == pytest.approx(np.radians(0.5))
    meas = measure_prosthesis(model, ws, gait.x_star, Stance.RIGHT)
    rng = np.random.default_rng(noise.seed)
    draws = [noise.corrupt(meas, rng) for _ in range(1000)]  # 4 angles x 1000 = 4000 draws per quantity
    dpsi = np.array([d.psi - meas.psi for d in draws])
    drate = np.array([d.dpsi - meas.dpsi for d in draws])
    assert np.std(dpsi) == pytest.approx(noise.angle_std, rel=STD_REL_TOL)
    assert np.std(drate) == pytest.approx(noise.rate_std, rel=STD_REL_TOL)
    assert abs(np.mean(dpsi)) < 4 * noise.angle_std / np.sqrt(dpsi.size)
    for d in draws[:5]:
        assert np.array_equal(d.q, meas.q) and np.array_equal(d.dq, meas.dq) and d.phase == meas.phase


def test_noisy_loop_without_noise_equals_the_exact_loop(tuned_ctrl, gait, rng):
    ctrl = tuned_ctrl
    exact = NoisyProsthesisImu(ctrl, ImuAngleNoise())
    noisy = NoisyProsthesisImu(ctrl, ImuAngleNoise.from_degrees(0.5, 0.5, seed=1))
    for _ in range(5):
        x = gait.x_star + np.concatenate([rng.normal(0, 0.01, NQ), rng.normal(0, 0.05, NQ)])
        u = ctrl(0.0, x, Stance.RIGHT)
        assert np.array_equal(exact(0.0, x, Stance.RIGHT), u)
        un = noisy(0.0, x, Stance.RIGHT)
        assert np.array_equal(un[:3], u[:3])  # the human sees no IMU
        assert not np.allclose(un[3:], u[3:])
    assert noisy.calls == 5


def test_noisy_loop_is_repeatable(tuned_ctrl, gait):
    ctrl = tuned_ctrl
    a = NoisyProsthesisImu(ctrl, ImuAngleNoise.from_degrees(0.5, 0.5, seed=7))
    b = NoisyProsthesisImu(ctrl, ImuAngleNoise.from_degrees(0.5, 0.5, seed=7))
    assert np.array_equal(a(0.0, gait.x_star, Stance.RIGHT), b(0.0, gait.x_star, Stance.RIGHT))


def test_initial_gains_ignore_the_imus(ctrl, gait):
    """H_imu = 0 in xi0: the noise cannot reach the initial prosthesis controller's torques."""
    noisy = NoisyProsthesisImu(ctrl, ImuAngleNoise.from_degrees(5.0, 5.0, seed=2))
    assert np.array_equal(noisy(0.0, gait.x_star, Stance.RIGHT), ctrl(0.0, gait.x_star, Stance.RIGHT))


def test_noise_wrapper_rejects_a_wrong_noise(ctrl):
    with pytest.raises(TypeError, match="ImuAngleNoise"):
        NoisyProsthesisImu(ctrl, 0.5)


def test_delayed_command_delays_only_its_subsystem():
    calls = iter(range(100))

    def ramp(t, x, stance):  # u_k = k on every joint
        return np.full(6, float(next(calls)))

    d = DelayedCommand(ramp, PROSTHESIS, 2)
    out = np.array([d(0.0, None, Stance.RIGHT) for _ in range(5)])
    assert out[:, 0].tolist() == [0, 1, 2, 3, 4]  # human on time
    assert out[:, 3].tolist() == [0, 0, 0, 1, 2]  # prosthesis 2 ticks late, first command until then
    zero = DelayedCommand(lambda t, x, s: np.arange(6.0), HUMAN, 0)
    assert np.array_equal(zero(0.0, None, Stance.RIGHT), np.arange(6.0))
    with pytest.raises(ParameterError):
        DelayedCommand(ramp, PROSTHESIS, -1)
    with pytest.raises(ParameterError):
        DelayedCommand(ramp, "prosthesis", 1)


def test_ground_step_heights():
    assert ground_step(0, 0.01) == (0.01,)
    assert ground_step(3, -0.02) == (0.0, 0.0, 0.0, -0.02)
    assert SimOptions(ground_heights=ground_step(3, -0.02)).ground(4) == 0.0
    with pytest.raises(ParameterError):
        ground_step(-1, 0.01)
    with pytest.raises(ParameterError):
        ground_step(2, float("nan"))


def test_ground_step_first_affects_the_stride_it_names(model, gait, tuned_ctrl):
    """A 1 cm step at step 2 leaves section state 1 alone and changes section state 2 (=
    first_affected_stride(2)); ground steps are relative, so on x* both walks start the same."""
    opts = dict(rtol=1e-8, atol=1e-8)
    flat = simulate(model, gait.x_star, tuned_ctrl, 4, options=SimOptions(**opts))
    step = simulate(model, gait.x_star, tuned_ctrl, 4, options=SimOptions(ground_heights=ground_step(2, 0.01), **opts))
    s_flat = impact_section_states(flat.steps, gait.x_star)
    s_step = impact_section_states(step.steps, gait.x_star)
    k = first_affected_stride(2)
    assert k == 2 and s_flat.shape == s_step.shape == (3, NX)
    assert np.array_equal(s_flat[:k], s_step[:k])
    assert np.linalg.norm(s_flat[k] - s_step[k]) > 1e-3


def test_section_states_and_stride_differences():
    x0 = np.zeros(NX)
    steps = [SimpleNamespace(stance=Stance.RIGHT, x_plus=np.full(NX, 9.0)),
             SimpleNamespace(stance=Stance.LEFT, x_plus=np.full(NX, 1.0)),
             SimpleNamespace(stance=Stance.RIGHT, x_plus=np.full(NX, 9.0)),
             SimpleNamespace(stance=Stance.LEFT, x_plus=np.full(NX, 3.0))]
    states = impact_section_states(steps, x0)
    assert states.shape == (3, NX) and states[1, 0] == 1.0 and states[2, 0] == 3.0
    assert impact_section_states(steps).shape == (2, NX)
    assert np.allclose(stride_differences(states), [np.sqrt(NX), 2 * np.sqrt(NX)])
    assert stride_differences(states[:1]).shape == (0,)
