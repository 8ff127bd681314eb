"""Disturbance channels E(xi) of the stride map: against central differences of the full nonlinear map
(ground, mass, IMU bias, torque), exact mass derivatives against finite differences of rebuilt models,
dE/dxi against central differences of E, and the section projection."""

from pathlib import Path

import numpy as np
import pytest

from biped_core.disturbances import (
    CHANNEL_NAMES,
    N_CHANNELS,
    fd_disturbance_columns,
    linearize_disturbances,
    mass_scale_acceleration,
    mass_scale_impact,
    stride_disturbances,
)
from biped_core.dynamics import stance_acceleration
from biped_core.impact import impact
from biped_core.layout import NX, Stance
from biped_core.model import BodyParameters, build_model

REPO = Path(__file__).resolve().parents[2]
XI = np.load(REPO / "ros2_ws" / "config" / "tuned.xi.npy")
#: E against central differences of the nonlinear two-step map (max |error| / max |column|). Measured
#: errors are 2e-10 .. 7e-9 (the DOP853 tolerance 1e-13 over the FD steps, and the RK4 grid of the
#: linearization, ~1e-8 relative); 1e-6 leaves room and still fails for any wrong term (a missing
#: saltation or impact term is O(1)).
E_FD_RTOL = 1e-6
#: dE/dxi against central differences of E in xi: the same RK4 scheme differentiated exactly, so only
#: the FD truncation (step 1e-6) and round-off remain.
DE_FD_RTOL = 1e-5
#: The mass derivatives are exact; central differences of models rebuilt at 1 +- 1e-4 have O(h^2) ~ 1e-8.
MASS_FD_RTOL = 1e-6


@pytest.fixture(scope="module")
def dlin(model, orbit_lin):
    return linearize_disturbances(model, orbit_lin)


@pytest.fixture(scope="module")
def SD(dlin):
    return stride_disturbances(dlin, XI, sensitivity=True)


def test_flow_direction_is_the_kernel_of_A(dlin, SD):
    """A f0 = 0: a shift along the orbit at the section is a phase change that the next stride removes."""
    assert np.abs(SD.A @ dlin.f0).max() < 1e-10 * np.abs(SD.A).max() * np.abs(dlin.f0).max()


def test_section_form_is_the_oblique_projection_along_f0(dlin, SD):
    V = dlin.basis
    b = np.linalg.lstsq(dlin.f0[:, None], SD.E - V @ SD.E_section, rcond=None)[0]
    np.testing.assert_allclose(V @ SD.E_section + dlin.f0[:, None] @ b, SD.E, atol=1e-9 * np.abs(SD.E).max())
    # and the next stride sees only the section part
    np.testing.assert_allclose(SD.A @ SD.E, SD.A @ V @ SD.E_section, atol=1e-8 * np.abs(SD.A @ SD.E).max())


@pytest.mark.parametrize("which,param", [("prosthesis", "prosthesis_mass_scale"), ("human", "human_mass_scale")])
def test_mass_derivatives_match_rebuilt_models(model, gait, which, param):
    h = 1e-4
    plus, minus = build_model(BodyParameters(**{param: 1 + h})), build_model(BodyParameters(**{param: 1 - h}))
    ws, wp, wm = model.create_workspace(), plus.create_workspace(), minus.create_workspace()
    from biped_core.closed_loop import decentralized_controller

    ctrl = decentralized_controller(model, gait)
    rng = np.random.default_rng(3)
    for stance in (Stance.RIGHT, Stance.LEFT):
        x = gait.x_star + 0.01 * rng.normal(size=NX)
        u = ctrl(0.0, x, stance)
        fd = (stance_acceleration(plus, wp, x, u, stance) - stance_acceleration(minus, wm, x, u, stance)) / (2 * h)
        ex = mass_scale_acceleration(model, ws, x, u, stance, which)
        assert np.abs(ex - fd).max() <= MASS_FD_RTOL * np.abs(fd).max()
        fd_i = (impact(plus, wp, x, stance).x_plus - impact(minus, wm, x, stance).x_plus) / (2 * h)
        ex_i = mass_scale_impact(model, ws, x, stance, which)
        assert np.abs(ex_i - fd_i).max() <= MASS_FD_RTOL * np.abs(fd_i).max()


@pytest.mark.slow
def test_ground_column_matches_the_nonlinear_map(model, gait, SD):
    """The guard-offset saltation: the landing height of the impact that ends the stride (2 two-step
    runs at rtol 1e-13: ~10 s idle, 90 s at load 10)."""
    c = CHANNEL_NAMES.index("ground_1")
    fd = fd_disturbance_columns(model, gait, XI, [c])[:, 0]
    assert np.abs(SD.E[:, c] - fd).max() < E_FD_RTOL * np.abs(fd).max()


@pytest.mark.slow
def test_every_channel_matches_the_nonlinear_map(model, gait, SD):
    """All channels (2 two-step runs at rtol 1e-13 each; several minutes)."""
    fd = fd_disturbance_columns(model, gait, XI)
    errs = {}
    for c in range(N_CHANNELS):
        errs[CHANNEL_NAMES[c]] = np.abs(SD.E[:, c] - fd[:, c]).max() / np.abs(fd[:, c]).max()
        print(f"\n{CHANNEL_NAMES[c]:28s} max|E - E_fd| / max|E_fd| = {errs[CHANNEL_NAMES[c]]:.2e}", end="")
    bad = {k: e for k, e in errs.items() if not e < E_FD_RTOL}
    assert not bad, bad


def test_dE_matches_central_differences_in_xi(dlin, SD):
    rng = np.random.default_rng(0)
    params = [3, 33, 60] + list(rng.choice(78, 1, replace=False))  # both stances, both subsystems
    step = 1e-6
    num = den = 0.0
    for k in params:
        e = np.zeros(78)
        e[k] = step
        d = (stride_disturbances(dlin, XI + e).E - stride_disturbances(dlin, XI - e).E) / (2 * step)
        num = max(num, float(np.abs(SD.dE[k] - d).max()))
        den = max(den, float(np.abs(d).max()))
    assert den > 0 and num / den < DE_FD_RTOL


def test_bad_xi_is_rejected(dlin):
    from biped_core.errors import ParameterError

    with pytest.raises(ParameterError, match="shape"):
        stride_disturbances(dlin, np.zeros(5))
    with pytest.raises(ParameterError, match="finite"):
        stride_disturbances(dlin, np.full(78, np.nan))
