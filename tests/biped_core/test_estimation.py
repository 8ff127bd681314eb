"""The thigh-IMU complementary filter (biped_core.estimation): exact without noise (second order in dt),
the stated noise reduction, bias passes, bad input is refused without touching the state, and in the
closed loop it is what lets the prosthesis walk through 2 deg of white IMU noise."""

import dataclasses
import math

import numpy as np
import pytest

from biped_core.closed_loop import decentralized_controller
from biped_core.errors import NonFiniteError, ParameterError, StateShapeError
from biped_core.estimation import ComplementaryFilter, FilteredProsthesis
from biped_core.gains_io import load_gains_yaml
from biped_core.measurements import measure_prosthesis
from biped_core.perturbations import ImuAngleNoise, NoisyProsthesisImu
from biped_core.simulate import simulate_sampled

from .test_perturbations import TUNED

#: Sinusoidal test signal: psi = A sin(w t + phase) per channel, rad and rad/s.
AMP, OMEGA = np.array([0.1, 0.2, 0.05, 0.3]), np.array([6.0, 9.0, 12.0, 4.0])
PHASE = np.array([0.0, 0.3, 1.0, 2.0])


def _signal(t):
    return AMP * np.sin(OMEGA * t + PHASE), AMP * OMEGA * np.cos(OMEGA * t + PHASE)


def _run(filt, n, meas=_signal):
    state, err = None, []
    for k in range(n):
        psi, dpsi = meas(k * filt.dt)
        state = filt.update(state, psi, dpsi)
        err.append(state.psi - _signal(k * filt.dt)[0])
    return np.array(err)


def test_tau_zero_is_the_raw_measurement():
    f = ComplementaryFilter(tau=0.0)
    assert f.alpha == 1.0
    rng = np.random.default_rng(0)
    state = None
    for _ in range(5):
        psi, dpsi = rng.normal(size=4), rng.normal(size=4)
        state = f.update(state, psi, dpsi)
        assert np.array_equal(state.psi, psi)


def test_noise_free_error_is_second_order_in_dt_and_below_the_bound():
    """Error bound tau dt^2 max|psi'''| / 12 (module docstring); halving dt divides the error by ~4."""
    tau = 0.1
    worst = []
    for dt in (2e-3, 1e-3):
        f = ComplementaryFilter(tau=tau, dt=dt)
        n = int(round(1.0 / dt))
        err = np.abs(_run(f, n))[n // 2:]  # after the start (where the estimate starts exact anyway)
        bound = tau * dt**2 * np.max(AMP * OMEGA**3) / 12
        assert err.max() <= bound * 1.05  # 5 %: the bound is the stationary one, reached from below
        worst.append(err.max())
    assert 3.5 < worst[0] / worst[1] < 4.5  # second order: 4 up to the O(dt^3) terms


def test_white_angle_noise_is_reduced_by_the_stated_factor():
    """Stationary std = sigma sqrt(alpha / (2 - alpha)); 40000 ticks x 4 channels with correlation time
    ~tau/dt = 100 ticks give ~1600 independent samples, so the sample std is within 2 % (1 sigma); 8 %."""
    f = ComplementaryFilter(tau=0.1, dt=1e-3)
    sigma = math.radians(2.0)
    rng = np.random.default_rng(11)
    zero = np.zeros(4)
    state, est = None, []
    for _ in range(40000):
        state = f.update(state, rng.normal(0.0, sigma, 4), zero)
        est.append(state.psi)
    est = np.array(est)[1000:]  # 10 tau of burn-in: the first estimate is one raw draw
    assert f.noise_factor == pytest.approx(0.0705, abs=5e-4)
    assert np.std(est) == pytest.approx(sigma * f.noise_factor, rel=0.08)
    assert np.std(est) < 0.1 * sigma  # the point of the filter: x 0.07 on the noise


def test_a_constant_angle_bias_passes_unchanged():
    f = ComplementaryFilter(tau=0.1, dt=1e-3)
    bias = np.array([0.02, -0.01, 0.0, 0.03])
    err = _run(f, 2000, lambda t: (_signal(t)[0] + bias, _signal(t)[1]))
    # after 20 tau the start has decayed by e^-20; what is left is the bias plus the O(dt^2) error
    assert np.allclose(err[-1], bias, atol=1e-6)


def test_bad_input_is_refused_and_the_state_kept():
    f = ComplementaryFilter()
    s0 = f.update(None, np.zeros(4), np.zeros(4))
    with pytest.raises(NonFiniteError, match="psi"):
        f.update(s0, [0.0, np.nan, 0.0, 0.0], np.zeros(4))
    with pytest.raises(StateShapeError, match="dpsi"):
        f.update(s0, np.zeros(4), np.zeros(3))
    assert np.array_equal(s0.psi, np.zeros(4))  # frozen: nothing was half-updated
    for bad in (-0.1, float("nan"), 11.0):
        with pytest.raises(ParameterError, match="tau"):
            ComplementaryFilter(tau=bad)
    with pytest.raises(ParameterError, match="dt"):
        ComplementaryFilter(dt=0.0)
    with pytest.raises(TypeError, match="ComplementaryFilter"):
        FilteredProsthesis(object(), 0.1)


@pytest.fixture(scope="module")
def tuned(model, gait, decoupling):
    h, p = load_gains_yaml(TUNED)
    return decentralized_controller(model, gait, h, p, decoupling=decoupling)


def _filtered(ctrl, tau=0.1):
    return dataclasses.replace(ctrl, prosthesis=FilteredProsthesis(ctrl.prosthesis, ComplementaryFilter(tau, 1e-3)))


def test_wrapper_keeps_the_controller_and_tracks_the_orbit_through_an_impact(model, ws, gait, tuned):
    """On the noise-free sampled walk (two steps, one impact) the estimate follows the true psi: within
    1e-6 rad before the impact (the smooth bound is ~1e-7), at the impact tick within dt |jump of dpsi| / 2
    (the rates jump, the angles do not: the trapezoid is off by at most that), and that error decays by
    exp(-1) per tau afterwards."""
    ctrl = _filtered(tuned)
    assert ctrl.prosthesis.gains is tuned.prosthesis.gains  # delegated attribute
    err, rates = [], []

    def controller(t, x, stance):
        u = ctrl(t, x, stance)
        meas = measure_prosthesis(model, ws, x, stance)
        err.append(np.abs(ctrl.prosthesis.state.psi - meas.psi).max())
        rates.append(meas.dpsi)
        return u

    res = simulate_sampled(model, gait.x_star.copy(), controller, 2)
    assert res.status == "completed" and len(err) > 900
    err, jumps = np.array(err), np.abs(np.diff(np.array(rates), axis=0)).max(axis=1)
    k = int(np.argmax(jumps)) + 1  # the first tick after the impact
    assert err[0] == 0.0 and err[:k].max() < 1e-6
    assert 1e-6 < err[k] <= 0.5e-3 * jumps[k - 1] + 1e-6
    later = k + 300  # 3 tau
    assert later < err.size and err[later] < np.exp(-3) * err[k] * 1.1 + 1e-6


@pytest.mark.slow
def test_two_degrees_of_imu_noise_falls_raw_and_walks_filtered(model, gait, tuned):
    """The closed-loop point (docs/robust.md): 2 deg / 2 deg/s of white thigh-IMU noise at 1 kHz pulls
    the stance foot off the ground within a few steps with the raw angles; with tau = 0.1 s the same
    noise (same seed) walks 6 steps."""
    noise = ImuAngleNoise.from_degrees(2.0, 2.0, seed=1)
    raw = simulate_sampled(model, gait.x_star.copy(), NoisyProsthesisImu(tuned, noise), 6, raise_on_fall=False)
    filt = simulate_sampled(model, gait.x_star.copy(), NoisyProsthesisImu(_filtered(tuned), noise), 6, raise_on_fall=False)
    assert raw.status == "fell" and "lift off" in raw.reason
    assert filt.status == "completed" and filt.n_steps == 6
