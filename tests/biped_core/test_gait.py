"""The shipped nominal gait: an exact period-one orbit of the full model, feasible, and its data file."""

import json

import numpy as np
import pytest

from biped_core.errors import GaitFileError
from biped_core.gait import Gait
from biped_core.gait_check import check_gait
from biped_core.gait_design import DesignVector, design_gait, equality_residuals, solve_step
from biped_core.kinematics import phase
from biped_core.layout import NQ, NX, Stance, mirror_u, mirror_x

# The acceptance figures of the gait issue.
SPEED_TOL = 0.01  # m/s
PERIODICITY_TOL = 1e-8  # ||P(x*) - x*||_inf through the full nonlinear model
FRICTION_LIMIT = 0.6
# Quintic splines on 801 nodes interpolate the orbit to ~1e-12; 1e-8 is what the invariance of the
# orbit under the decentralized controllers needs (the bound).
INTERPOLATION_TOL = 1e-8


@pytest.fixture(scope="module")
def check(model, gait):
    return check_gait(model, gait)


def test_shipped_gait_passes_the_check(check, model):
    assert check.n_states == NX
    assert check.speed_mps == pytest.approx(0.6, abs=SPEED_TOL)
    assert check.periodicity_residual <= PERIODICITY_TOL
    assert check.min_normal_force_n > 0
    assert check.max_friction_ratio <= FRICTION_LIMIT
    assert check.theta_monotonic
    assert 0 < check.cmt <= 0.1
    # two symmetric steps
    assert check.step_periods_s[0] == pytest.approx(check.step_periods_s[1], rel=1e-9)
    assert check.step_lengths_m[0] == pytest.approx(check.step_lengths_m[1], rel=1e-9)
    assert check.min_swing_clearance_m > 0.01
    # the kinetic energy is positive all along (the robot never stops) and the step-up scale is it over m g
    assert check.min_kinetic_energy_j > 0
    assert check.step_up_energy_height_m == pytest.approx(check.min_kinetic_energy_j / (model.total_mass * 9.81), rel=1e-12)


def test_interpolants_reproduce_the_orbit(model, gait):
    """q_d(theta), u*(theta) at off-node times (regenerated from the design) match phi*(t), u*(t)."""
    ws = model.create_workspace()
    st = solve_step(model, ws, gait.design, gait.spec.h_final, n_samples=613)  # not the node times
    for stance in Stance:
        pf = gait.phases[stance]
        xs = st.x if stance is Stance.RIGHT else mirror_x(st.x)
        us = st.u if stance is Stance.RIGHT else mirror_u(st.u)
        err_q = err_u = err_dq = 0.0
        for x, u in zip(xs, us):
            th, dth, _ = phase(model, ws, x, stance)
            err_q = max(err_q, np.abs(pf.q_d(th) - x[:NQ]).max())
            err_dq = max(err_dq, np.abs(pf.q_d(th, 1) * dth - x[NQ:]).max())
            err_u = max(err_u, np.abs(pf.u_d(th) - u).max())
        assert err_q < INTERPOLATION_TOL
        assert err_dq < INTERPOLATION_TOL * 10  # rad/s: one derivative of the spline
        assert err_u < INTERPOLATION_TOL * 100  # N m: torques are ~1e2 times larger than angles


def test_theta_functions_extend_beyond_the_orbit(gait):
    for stance in Stance:
        pf = gait.phases[stance]
        assert pf.theta_nodes[0] < pf.theta_start - 0.02
        assert pf.theta_nodes[-1] > pf.theta_end + 0.02


def test_save_load_round_trip(tmp_path, gait):
    path = gait.save(tmp_path / "g.npz")
    g2 = Gait.load(path)
    assert np.array_equal(g2.x_star, gait.x_star)
    th = np.linspace(gait.phases[Stance.LEFT].theta_start, gait.phases[Stance.LEFT].theta_end, 7)
    assert np.allclose(g2.phases[Stance.LEFT].q_d(th), gait.phases[Stance.LEFT].q_d(th), atol=1e-14)


def test_bad_gait_files_raise_typed_errors(tmp_path, gait):
    with pytest.raises(GaitFileError, match="does not exist"):
        Gait.load(tmp_path / "missing.npz")
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip file")
    with pytest.raises(GaitFileError, match="junk.npz"):
        Gait.load(junk)
    # wrong version
    data = dict(np.load(gait.save(tmp_path / "ok.npz")))
    hdr = json.loads(str(data["header_json"]))
    hdr["format_version"] = 99
    data["header_json"] = np.array(json.dumps(hdr))
    np.savez(tmp_path / "v99.npz", **data)
    with pytest.raises(GaitFileError, match="version"):
        Gait.load(tmp_path / "v99.npz")
    # wrong shape
    data = dict(np.load(tmp_path / "ok.npz"))
    data["x_star"] = np.zeros(17)
    np.savez(tmp_path / "bad_shape.npz", **data)
    with pytest.raises(GaitFileError, match="x_star"):
        Gait.load(tmp_path / "bad_shape.npz")


@pytest.mark.slow  # a design run of the SLSQP + Gauss-Newton stages (~1-3 min on 2 cores)
def test_designer_reduces_the_residual_from_a_perturbed_guess(model, gait):
    """The design code itself runs in CI: from the shipped design perturbed by 1e-3, three Gauss-Newton
    polish iterations cut the equality residual by orders of magnitude."""
    rng = np.random.default_rng(0)
    spec = gait.spec
    z = gait.design.pack() + 1e-3 * rng.standard_normal(gait.design.pack().size)
    ws = model.create_workspace()
    r0 = np.abs(equality_residuals(model, ws, z, spec, spec.h_final)).max()
    res = design_gait(model, spec, guess=DesignVector.unpack(z, spec.degree), max_iter=3, optimize_cost=False, progress=None)
    assert r0 > 1e-4
    assert res.residual < 1e-3 * r0
    assert res.history[0] == pytest.approx(r0)


def test_design_margins_are_options_of_biped_gait_design(capsys):
    """``biped-gait design --min-liftoff-speed ...`` sets the DesignSpec margins (robustness redesigns); a bad
    value is refused before any optimization, naming the option."""
    from biped_core.cli import DESIGN_MARGINS, gait_main
    from biped_core.gait_design import DesignSpec

    assert {f for f, _ in DESIGN_MARGINS} <= set(DesignSpec.__dataclass_fields__)
    assert gait_main(["design", "--min-liftoff-speed", "nan", "--lift-slope", "-1", "--out", "/nonexistent/x.npz"]) == 2
    err = capsys.readouterr().err
    assert "--min-liftoff-speed nan" in err and "--lift-slope -1.0" in err and "design margin" in err
