"""The post-impact output correction (LocalGains.impact_correction, OutputZeroingController): the basis,
the law's three regimes (first call of a step, inside the window, beyond it), its memory, the gain
parameter, its exact linearization against central differences, and the walk it saves."""

from pathlib import Path

import numpy as np
import pytest

from biped_core.closed_loop import decentralized_controller
from biped_core.controllers import OutputZeroingController, correction_basis
from biped_core.errors import ParameterError
from biped_core.gains import LocalGains
from biped_core.gains_io import load_gains_yaml
from biped_core.layout import NQ, PROSTHESIS, Stance
from biped_core.measurements import measure_prosthesis
from biped_core.poincare import jacobian, xi_of
from biped_core.poincare_check import fd_jacobian, fd_sensitivity_error

TUNED = Path(__file__).resolve().parents[2] / "ros2_ws" / "config" / "tuned.yaml"
BETA = 0.5
#: A vs central differences of the nonlinear map, dA/dxi vs central differences of A: the bound of
#: tests/biped_core/test_poincare.py (the FD references are good to ~1e-7).
JACOBIAN_REL_TOL = 1e-4


def _with_beta(gains: LocalGains, beta: float) -> LocalGains:
    return gains.with_changes(impact_correction=beta)


@pytest.fixture(scope="module")
def tuned():
    return load_gains_yaml(TUNED)


def test_basis_values_slopes_and_curvatures_at_the_ends():
    b = np.array(correction_basis(0.0))
    np.testing.assert_array_equal(b, [1.0, 0.0, 0.0, 1.0, 0.0, 0.0])  # h = e0, h' = v0, h'' = 0 at s = 0
    end = np.array(correction_basis(1.0 - 1e-12))
    assert np.abs(end).max() < 1e-9  # value, slope and curvature all vanish at s = 1 (C2 hand-over)
    assert correction_basis(1.0) == (0.0,) * 6 and correction_basis(3.0) == (0.0,) * 6
    assert correction_basis(-0.2) == (1.0, -0.2, 0.0, 1.0, 0.0, 0.0)  # linear extension behind theta+
    # the derivatives are those of the values (central differences, error ~ eps^2 * b''' ~ 1e-9)
    eps = 1e-5
    for s in (0.1, 0.37, 0.8):
        lo, hi, mid = (np.array(correction_basis(v)) for v in (s - eps, s + eps, s))
        np.testing.assert_allclose((hi[:2] - lo[:2]) / (2 * eps), mid[2:4], atol=1e-8)
        np.testing.assert_allclose((hi[2:4] - lo[2:4]) / (2 * eps), mid[4:6], atol=1e-7)


def test_the_gain_parameter_is_validated_and_round_trips(tuned):
    p = tuned[1]
    assert p.impact_correction == 0.0  # files written before it existed load as the paper's law
    q = _with_beta(p, 0.4)
    assert q.to_parameters()["impact_correction"] == 0.4
    assert LocalGains.from_parameters("prosthesis", q.to_parameters()).impact_correction == 0.4
    for bad in (-0.1, 1.5, float("nan"), 1e-300, 0.005):  # out of range, or a window too short to blend
        with pytest.raises(ParameterError, match="impact_correction"):
            _with_beta(p, bad)
    assert _with_beta(p, 0.01).impact_correction == 0.01


def _off_orbit_measurement(model, ws, gait, stance=Stance.RIGHT, idx=5, scale=0.03):
    rng = np.random.default_rng(4)
    x = gait.x_samples[int(stance)][idx] + np.concatenate([rng.normal(0, scale, NQ), rng.normal(0, 10 * scale, NQ)])
    return x, measure_prosthesis(model, ws, x, stance)


def test_first_call_of_a_step_commands_the_feedforward(model, ws, gait, decoupling, tuned):
    """At the first call h = e and h' dtheta = de, h'' = 0: the feedback term is zero and the command is
    u*(theta) exactly (up to round-off), while the paper's law answers the same error with a large torque."""
    plain = OutputZeroingController(PROSTHESIS, tuned[1], gait, decoupling)
    corr = OutputZeroingController(PROSTHESIS, _with_beta(tuned[1], BETA), gait, decoupling)
    x, meas = _off_orbit_measurement(model, ws, gait)
    u_ff = gait.phases[Stance.RIGHT].u_d(meas.phase.theta)[list(PROSTHESIS.u_idx)]
    u = corr.command(meas)
    np.testing.assert_allclose(u, u_ff, rtol=0, atol=1e-9 * max(1.0, np.abs(u_ff).max()))
    assert np.abs(plain.command(meas) - u_ff).max() > 10.0  # N m: the error the correction absorbs


def test_beyond_the_window_it_is_the_papers_law_and_reset_forgets_the_step(model, ws, gait, decoupling, tuned):
    plain = OutputZeroingController(PROSTHESIS, tuned[1], gait, decoupling)
    corr = OutputZeroingController(PROSTHESIS, _with_beta(tuned[1], BETA), gait, decoupling)
    _, first = _off_orbit_measurement(model, ws, gait, idx=2)
    corr.command(first)  # records the step
    late_idx = len(gait.t_samples) - 5  # theta near theta_end: s > 1 for beta = 0.5
    _, late = _off_orbit_measurement(model, ws, gait, idx=late_idx)
    np.testing.assert_array_equal(corr.command(late), plain.command(late))
    # inside the window it differs; after reset the same call starts a step (the feedforward again)
    _, mid = _off_orbit_measurement(model, ws, gait, idx=len(gait.t_samples) // 8)
    assert np.abs(corr.command(mid) - plain.command(mid)).max() > 1.0
    corr.reset()
    u_ff = gait.phases[Stance.RIGHT].u_d(mid.phase.theta)[list(PROSTHESIS.u_idx)]
    np.testing.assert_allclose(corr.command(mid), u_ff, atol=1e-8)


def test_a_new_stance_starts_a_new_step(model, ws, gait, decoupling, tuned):
    corr = OutputZeroingController(PROSTHESIS, _with_beta(tuned[1], BETA), gait, decoupling)
    _, right = _off_orbit_measurement(model, ws, gait, Stance.RIGHT, idx=40)
    _, left = _off_orbit_measurement(model, ws, gait, Stance.LEFT, idx=3)
    corr.command(right)
    u_ff = gait.phases[Stance.LEFT].u_d(left.phase.theta)[list(PROSTHESIS.u_idx)]
    np.testing.assert_allclose(corr.command(left), u_ff, atol=1e-8)


@pytest.fixture(scope="module")
def J_beta(orbit_lin, tuned):
    return jacobian(orbit_lin, xi_of(*tuned), sensitivity=True, impact_correction=BETA)


def test_linearization_keeps_the_phase_shift_kernel_and_changes_the_map(model, ws, gait, decoupling, orbit_lin, tuned, J_beta):
    """A f0 = 0 still, f0 = f(x*) (on the orbit e = de = 0 at every start, so a shift along it is not
    corrected), and the correction moves the spectrum (rho 0.05 -> 0.46 at the tuned gains: it delays the
    removal of a post-impact error)."""
    from biped_core.dynamics import stance_rhs

    ctrl = decentralized_controller(model, gait, *tuned, decoupling=decoupling)
    f0 = stance_rhs(model, ws, gait.x_star, ctrl(0.0, gait.x_star, Stance.RIGHT), Stance.RIGHT)
    assert np.abs(J_beta.A @ f0).max() < 1e-9 * np.abs(J_beta.A).max() * np.abs(f0).max()
    plain = jacobian(orbit_lin, xi_of(*tuned))
    assert plain.spectral_radius < 0.1 and 0.3 < J_beta.spectral_radius < 0.6


def test_sensitivity_with_the_correction_matches_central_differences_in_xi(orbit_lin, tuned, J_beta):
    rng = np.random.default_rng(3)
    params = list(range(1, 78, 7)) + list(rng.choice(78, 5, replace=False))
    err = fd_sensitivity_error(orbit_lin, xi_of(*tuned), J_beta.dA, params=params, impact_correction=BETA)
    assert err < JACOBIAN_REL_TOL


@pytest.mark.slow
def test_linearization_matches_central_differences_of_the_nonlinear_map(model, gait, tuned, J_beta):
    """36 two-step simulations of the corrected law (each records its own first step after the reset the
    simulator does); measured 1.4e-7, against 0.26 for the uncorrected A (negative control)."""
    A_fd = fd_jacobian(model, gait, xi_of(*tuned), impact_correction=BETA, step=1e-5, rtol=1e-11)
    err = np.abs(J_beta.A - A_fd).max() / np.abs(A_fd).max()
    assert err < JACOBIAN_REL_TOL
    assert np.abs(np.linalg.eigvals(A_fd)).max() == pytest.approx(J_beta.spectral_radius, rel=1e-4)


@pytest.mark.slow
def test_a_two_centimetre_step_down_falls_without_and_walks_with_the_correction(model, gait, decoupling, tuned):
    """Step 0 lands 2 cm lower: the paper's law answers the late landing's error with torque spikes and
    the stance foot lifts off in the next step; with beta = 0.5 the walk goes on (8 steps)."""
    from biped_core.simulate import SimOptions, simulate

    opts = SimOptions(rtol=1e-9, atol=1e-9, ground_heights=(-0.02,))
    plain = decentralized_controller(model, gait, *tuned, decoupling=decoupling)
    corr = decentralized_controller(model, gait, _with_beta(tuned[0], BETA), _with_beta(tuned[1], BETA), decoupling=decoupling)
    a = simulate(model, gait.x_star.copy(), plain, 8, options=opts, raise_on_fall=False)
    b = simulate(model, gait.x_star.copy(), corr, 8, options=opts, raise_on_fall=False)
    assert a.status == "fell" and "lift off" in a.reason
    assert b.status == "completed" and b.n_steps == 8


@pytest.fixture(scope="module")
def SD_beta(model, orbit_lin, tuned):
    from biped_core.disturbances import linearize_disturbances, stride_disturbances

    dlin = linearize_disturbances(model, orbit_lin)
    return dlin, stride_disturbances(dlin, xi_of(*tuned), sensitivity=True, impact_correction=BETA)


def test_disturbance_channels_with_the_correction_have_exact_xi_derivatives(tuned, SD_beta):
    """dE/dxi against central differences of E in xi (the IMU bias column carries the correction's own
    term, -B D^-1 L (k0 - c_0) S; the others change through the left step's map)."""
    from biped_core.disturbances import stride_disturbances

    dlin, SD = SD_beta
    xi = xi_of(*tuned)
    step, num, den = 1e-6, 0.0, 0.0
    for k in (3, 33, 60, 71):  # both stances, both subsystems, an IMU weight
        e = np.zeros(78)
        e[k] = step
        d = (stride_disturbances(dlin, xi + e, impact_correction=BETA).E - stride_disturbances(dlin, xi - e, impact_correction=BETA).E) / (2 * step)
        num, den = max(num, float(np.abs(SD.dE[k] - d).max())), max(den, float(np.abs(d).max()))
    assert num / den < 1e-5  # the bound of tests/biped_core/test_disturbances.py
    plain = stride_disturbances(dlin, xi)
    from biped_core.disturbances import CHANNEL_NAMES

    c = CHANNEL_NAMES.index("imu_bias_left_thigh_yaw")
    assert np.abs(plain.E[:, c] - SD.E[:, c]).max() > 0.1 * np.abs(plain.E[:, c]).max()  # the term is not negligible


@pytest.mark.slow
def test_disturbance_channels_with_the_correction_match_the_nonlinear_map(model, gait, tuned, SD_beta):
    """Three channels of E (ground at the stride's end, an IMU bias, a prosthesis torque) against central
    differences of the disturbed nonlinear map run with the corrected law (2 runs each)."""
    from biped_core.disturbances import CHANNEL_NAMES, fd_disturbance_columns

    _, SD = SD_beta
    cols = [CHANNEL_NAMES.index(n) for n in ("ground_1", "imu_bias_left_thigh_yaw", "torque_left_knee")]
    fd = fd_disturbance_columns(model, gait, xi_of(*tuned), cols, impact_correction=BETA, rtol=1e-12)
    for j, c in enumerate(cols):
        err = np.abs(SD.E[:, c] - fd[:, j]).max() / np.abs(fd[:, j]).max()
        print(f"\n{CHANNEL_NAMES[c]}: {err:.2e}", end="")
        assert err < 1e-5, CHANNEL_NAMES[c]


def test_the_proof_walks_and_the_basins_run_the_corrected_law(model, gait, decoupling, tuned):
    """``verification.walk(impact_correction=)`` (bmi-tune's proof and the basin bisections) walks the
    corrected law: the same deviations as a simulation with the corrected controllers, not the paper's;
    the basin settings record beta only when it is on (files of the paper's law keep their settings)."""
    from biped_core.verification import walk
    from bmi_tuner.basin import settings_of

    xi = xi_of(*tuned)
    corr = decentralized_controller(model, gait, _with_beta(tuned[0], BETA), _with_beta(tuned[1], BETA), decoupling=decoupling)
    a = walk(model, gait, xi, 1, -2.0, n_steps=2, impact_correction=BETA)
    b = walk(model, gait, xi, 1, -2.0, n_steps=2, controller=corr)
    c = walk(model, gait, xi, 1, -2.0, n_steps=2)
    assert a.deviation == b.deviation and a.deviation != c.deviation
    base = settings_of({"tuned": xi}, n_steps=50, gait_path=None, subject_path=None, k0=900.0, k1=60.0)
    assert "impact_correction" not in base
    assert settings_of({"tuned": xi}, n_steps=50, gait_path=None, subject_path=None, k0=900.0, k1=60.0,
                       impact_correction=BETA)["impact_correction"] == BETA
