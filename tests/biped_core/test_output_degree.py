"""Phase-scheduled output matrices (output degree D > 0): representation, YAML, the control law and the
Poincaré sensitivities of the Bezier coefficients."""

import numpy as np
import pytest

from biped_core.controllers import OutputZeroingController
from biped_core.errors import ParameterError
from biped_core.gains import (
    MAX_OUTPUT_DEGREE,
    N_XI,
    LocalGains,
    StanceGains,
    bernstein,
    degree_of_xi,
    elevate_xi,
    gains_from_xi,
    initial_gains,
    n_xi,
    xi_from_gains,
)
from biped_core.gains_io import load_gains_yaml, write_gains_yaml
from biped_core.layout import HUMAN, PROSTHESIS, Stance
from biped_core.measurements import measure_human, measure_prosthesis

XI0 = xi_from_gains(*initial_gains())

#: Constant Bezier coefficients reproduce the degree-0 law up to the rounding of sum_j B_j(s) = 1 and
#: of the reordered sums (a few ulps of entries ~1e3 N m in the law, ~1e3 in A).
ROUND_OFF_REL = 1e-12
#: dA/dxi vs central differences of A in xi (the bound of the degree-0 test, test_poincare.py).
JACOBIAN_REL_TOL = 1e-4
#: dy vs central differences of y(q + t dq) with step 1e-6: truncation ~1e-12 * |d3y|, rounding
#: ~1e-16 |y| / 1e-6; 1e-6 relative leaves room for both.
DY_REL_TOL = 1e-6


def random_xi(degree, rng, scale=0.1):
    """xi0 elevated to ``degree`` plus a random perturbation of every coefficient."""
    xi = elevate_xi(XI0, degree)
    return xi + scale * rng.standard_normal(xi.size)


# --- representation --------------------------------------------------------------------------------------


def test_sizes_and_degree_of_xi():
    assert n_xi(0) == N_XI == 78 and n_xi(3) == 312
    assert degree_of_xi(np.zeros(312)) == 3
    with pytest.raises(ParameterError, match=r"\(D \+ 1\) \* 78"):
        degree_of_xi(np.zeros(100))
    with pytest.raises(ParameterError, match="output_degree = -1"):
        n_xi(-1)


def test_xi_round_trip_and_layout(rng):
    xi = random_xi(3, rng)
    hum, pro = gains_from_xi(xi)
    assert hum.output_degree == pro.output_degree == 3
    assert hum.right_stance.H.shape == (4, 3, 6) and pro.left_stance.H_imu.shape == (4, 3, 4)
    np.testing.assert_array_equal(xi_from_gains(hum, pro), xi)
    # coefficient j of the degree-3 xi is a degree-0 xi in the paper's layout
    h1, p1 = gains_from_xi(xi[N_XI : 2 * N_XI])
    np.testing.assert_array_equal(h1.right_stance.H, hum.right_stance.H[1])
    np.testing.assert_array_equal(p1.left_stance.H_imu, pro.left_stance.H_imu[1])


def test_bernstein_partition_of_unity_and_derivative():
    s = np.linspace(-0.2, 1.2, 15)
    for degree in range(5):
        w, dw = bernstein(degree, s)
        np.testing.assert_allclose(w.sum(axis=1), 1.0, atol=1e-14)
        h = 1e-6
        fd = (bernstein(degree, s + h)[0] - bernstein(degree, s - h)[0]) / (2 * h)
        np.testing.assert_allclose(dw, fd, atol=1e-8)


def test_degree_elevation_keeps_the_polynomial(rng):
    xi1 = random_xi(1, rng, scale=0.5)
    xi4 = elevate_xi(xi1, 4)
    s = np.linspace(0.0, 1.0, 7)
    for a, b in ((xi1, xi4),):
        wa, _ = bernstein(degree_of_xi(a), s)
        wb, _ = bernstein(degree_of_xi(b), s)
        np.testing.assert_allclose(wa @ a.reshape(-1, N_XI), wb @ b.reshape(-1, N_XI), atol=1e-13)
    np.testing.assert_array_equal(elevate_xi(XI0, 3).reshape(4, N_XI), np.tile(XI0, (4, 1)))  # copies, exactly
    with pytest.raises(ParameterError, match="lower degree"):
        elevate_xi(xi4, 2)


@pytest.mark.parametrize(
    "degree, field, value, match",
    [
        (2, "H", np.zeros((2, 3, 3)), r"right_stance.H must hold output_degree \+ 1 = 3 coefficient matrices of 3x3"),
        (2, "H", np.zeros(27 - 1), r"right_stance.H must hold .* 27 values"),
        (1, "H_imu", np.zeros((2, 3, 3)), r"right_stance.H_imu must hold output_degree \+ 1 = 2 coefficient matrices of 3x4"),
        (1, "H", np.full((2, 3, 3), np.nan), "right_stance.H has non-finite entries"),
        (0, "H", np.zeros((1, 3, 3)), "right_stance.H must be a 3x3 matrix"),
    ],
)
def test_wrong_shapes_are_rejected_naming_the_field(degree, field, value, match):
    ok = {"H": np.zeros((degree + 1, 3, 3)) if degree else np.eye(3),
          "H_imu": np.zeros((degree + 1, 3, 4)) if degree else np.zeros((3, 4))}
    bad = dict(ok, **{field: value})
    with pytest.raises(ParameterError, match=match):
        LocalGains("prosthesis", StanceGains(**bad), StanceGains(**ok), output_degree=degree)


@pytest.mark.parametrize("bad", [-1, MAX_OUTPUT_DEGREE + 1, 1.0, True, "2"])
def test_bad_degrees_are_rejected(bad):
    hum = initial_gains()[0]
    with pytest.raises(ParameterError, match="output_degree"):
        hum.with_changes(output_degree=bad)


def test_degree_change_needs_matching_matrices():
    hum = initial_gains()[0]
    with pytest.raises(ParameterError, match=r"right_stance.H must hold output_degree \+ 1 = 4"):
        hum.with_changes(output_degree=3)
    H = np.tile(hum.right_stance.H, (4, 1, 1))
    ok = hum.with_changes(**{"output_degree": 3, "right_stance.H": H.ravel().tolist(),
                             "left_stance.H": np.tile(hum.left_stance.H, (4, 1, 1)).ravel().tolist()})
    assert ok.output_degree == 3 and ok.right_stance.H.shape == (4, 3, 6)


def test_yaml_round_trip_at_degree_3(tmp_path, rng):
    hum, pro = gains_from_xi(random_xi(3, rng), k0=400.0, k1=40.0)
    path = write_gains_yaml(tmp_path / "g.yaml", hum, pro, "degree 3")
    text = path.read_text()
    assert "output_degree: 3\n" in text
    h2, p2 = load_gains_yaml(path)
    np.testing.assert_array_equal(xi_from_gains(h2, p2), xi_from_gains(hum, pro))
    assert (h2.k0, h2.k1, p2.output_degree) == (400.0, 40.0, 3)


def test_yaml_without_output_degree_is_degree_0(tmp_path):
    path = write_gains_yaml(tmp_path / "g.yaml", *initial_gains())
    path.write_text("".join(line + "\n" for line in path.read_text().splitlines() if "output_degree" not in line))
    hum, pro = load_gains_yaml(path)
    assert hum.output_degree == 0 and hum.right_stance.H.shape == (3, 6)
    np.testing.assert_array_equal(xi_from_gains(hum, pro), XI0)


def test_yaml_with_wrong_coefficient_count_names_file_and_field(tmp_path, rng):
    hum, pro = gains_from_xi(random_xi(2, rng))
    path = write_gains_yaml(tmp_path / "g.yaml", hum, pro)
    path.write_text(path.read_text().replace("output_degree: 2", "output_degree: 3", 1))
    with pytest.raises(ParameterError, match=r"g.yaml: /human_controller: right_stance.H must hold output_degree \+ 1 = 4"):
        load_gains_yaml(path)


# --- the control law ---------------------------------------------------------------------------------------


def _states(gait, rng, stance, n=6, scale=0.05):
    xs = gait.x_samples[int(stance)]
    return [xs[i] + rng.normal(scale=scale, size=18) for i in np.linspace(5, len(xs) - 5, n).astype(int)]


def test_constant_coefficients_give_the_degree_0_law(model, gait, decoupling, rng):
    xi = XI0 + 0.2 * rng.standard_normal(78)
    c0 = dict(zip((HUMAN, PROSTHESIS), gains_from_xi(xi)))
    c3 = dict(zip((HUMAN, PROSTHESIS), gains_from_xi(elevate_xi(xi, 3))))
    ws = model.create_workspace()
    for stance in Stance:
        for x in _states(gait, rng, stance):
            for sub, measure in ((HUMAN, measure_human), (PROSTHESIS, measure_prosthesis)):
                m = measure(model, ws, x, stance)
                u0 = OutputZeroingController(sub, c0[sub], gait, decoupling).command(m)
                u3 = OutputZeroingController(sub, c3[sub], gait, decoupling).command(m)
                np.testing.assert_allclose(u3, u0, rtol=0, atol=ROUND_OFF_REL * max(1.0, np.abs(u0).max()))


def test_dy_is_the_time_derivative_of_y_and_the_law_feeds_it_back(model, gait, decoupling, rng):
    """Along q(t) = q + t dq (so that dq is the true rate), dy of the law equals central differences of
    y(t) = L(theta(t)) e(t). Without the product-rule term (dL/dtheta) dtheta e the check fails: the
    negative control shows the test can fail."""
    hum, pro = gains_from_xi(random_xi(3, rng, scale=0.5))
    ctl = {HUMAN: OutputZeroingController(HUMAN, hum, gait, decoupling),
           PROSTHESIS: OutputZeroingController(PROSTHESIS, pro, gait, decoupling)}
    ws = model.create_workspace()
    h = 1e-6
    worst_missing = 0.0
    for stance in Stance:
        for x in _states(gait, rng, stance, n=4, scale=0.1):
            for sub, measure in ((HUMAN, measure_human), (PROSTHESIS, measure_prosthesis)):
                c = ctl[sub]

                def y_at(t):
                    xt = x.copy()
                    xt[:9] += t * x[9:]
                    return c.outputs(measure(model, ws, xt, stance))[0]

                m = measure(model, ws, x, stance)
                y, dy = c.outputs(m)
                fd = (y_at(h) - y_at(-h)) / (2 * h)
                np.testing.assert_allclose(dy, fd, rtol=0, atol=DY_REL_TOL * max(1.0, np.abs(fd).max()))
                # the law is u* - D^-1 (k0 y + k1 dy) with D = L(theta) Gamma(theta)
                th = m.phase.theta
                L, dL = c.output_matrix(stance, th)
                D = L @ decoupling.gamma(sub, stance, th)
                u_star = gait.phases[stance].u_d(th)[list(sub.u_idx)]
                u = u_star - np.linalg.solve(D, hum.k0 * y + hum.k1 * dy)
                np.testing.assert_allclose(c.command(m), u, rtol=1e-10, atol=1e-9)
                # negative control: dy without the dL/dtheta term
                _, _, dth, e, de, _ = c._errors(m)
                worst_missing = max(worst_missing, np.abs(L @ de - fd).max() / max(1.0, np.abs(fd).max()))
    assert worst_missing > 1e3 * DY_REL_TOL


def test_singular_scheduled_decoupling_is_rejected(gait, decoupling):
    """A Bezier H whose value at mid-phase has a zero row makes D(theta) singular there."""
    hum = initial_gains()[0]
    H = np.tile(hum.right_stance.H, (3, 1, 1))
    H[1, 0] = -H[0, 0]  # row 0 of H(s) = (1 - s)^2 H0 + 2 s (1 - s) (-H0) + s^2 H0 = (1 - 2 s)^2 H0 vanishes at s = 1/2
    bad = LocalGains("human", StanceGains(H, np.zeros((3, 3, 0))), StanceGains(np.tile(hum.left_stance.H, (3, 1, 1)),
                     np.zeros((3, 3, 0))), output_degree=2)
    with pytest.raises(ParameterError, match="singular in right stance"):
        OutputZeroingController(HUMAN, bad, gait, decoupling)


# --- Poincaré sensitivities -----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def coarse_lin(model, gait):
    """200 RK4 steps per phase: A and dA are then the exact derivative pair of a coarser scheme, which
    is all the finite-difference check needs (and 5x cheaper than the default grid)."""
    from biped_core.poincare import linearize_orbit

    return linearize_orbit(model, gait, n_steps=200)


def test_constant_coefficients_give_the_degree_0_jacobian(coarse_lin):
    from biped_core.poincare import jacobian

    J0 = jacobian(coarse_lin, XI0, sensitivity=True)
    J3 = jacobian(coarse_lin, elevate_xi(XI0, 3), sensitivity=True)
    scale = np.abs(J0.A).max()
    assert np.abs(J3.A - J0.A).max() < ROUND_OFF_REL * 1e2 * scale  # RK4 over 200 steps accumulates rounding
    # sum_j B_j = 1: moving every coefficient alike is moving the constant matrix
    dsum = J3.dA.reshape(4, 78, 18, 18).sum(axis=0)
    assert np.abs(dsum - J0.dA).max() < 1e-9 * np.abs(J0.dA).max()


def test_degree_3_sensitivities_match_central_differences(coarse_lin, rng):
    from biped_core.poincare import jacobian
    from biped_core.poincare_check import fd_sensitivity_error

    xi = random_xi(3, rng)
    J = jacobian(coarse_lin, xi, sensitivity=True)
    assert J.dA.shape == (312, 18, 18)
    # a spread of coefficients j = 0..3, both subsystems and stances (each index is j * 78 + paper index)
    params = [j * 78 + k for j in range(4) for k in (0, 20, 31, 45, 70)] + list(rng.choice(312, 4, replace=False))
    assert fd_sensitivity_error(coarse_lin, xi, J.dA, params=params) < JACOBIAN_REL_TOL


def test_jacobian_rejects_bad_xi_length(coarse_lin):
    from biped_core.poincare import jacobian

    with pytest.raises(ValueError, match=r"\(D \+ 1\) \* 78"):
        jacobian(coarse_lin, np.zeros(100))


def test_shipped_degree_3_gains_are_stable(coarse_lin):
    """ros2_ws/config/tuned_d3.yaml (bmi-tune --output-degree 3) has 312 parameters and rho < 0.5; on
    the coarse grid (200 RK4 steps, A to ~1e-6) its radius agrees with the report's to 1e-4."""
    import json
    from pathlib import Path

    from biped_core.poincare import jacobian

    cfg = Path(__file__).resolve().parents[2] / "ros2_ws" / "config"
    hum, pro = load_gains_yaml(cfg / "tuned_d3.yaml")
    xi = xi_from_gains(hum, pro)
    assert hum.output_degree == pro.output_degree == 3 and xi.size == 312
    rho = jacobian(coarse_lin, xi, k0=hum.k0, k1=hum.k1).spectral_radius
    report = json.loads((cfg / "tuned_d3.json").read_text())
    assert report["n_params"] == 312 and report["rho_final"] <= 0.5
    assert rho == pytest.approx(report["rho_final"], rel=1e-4) and rho < 0.5
