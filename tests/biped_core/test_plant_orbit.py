"""The mismatched plant's own periodic walk (biped_core.plant_orbit): Newton on the full nonlinear stride map."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from biped_core import plant_orbit as po
from biped_core.errors import ParameterError
from biped_core.layout import STATE_LABELS

REPO = Path(__file__).resolve().parents[2]
XI = np.load(REPO / "ros2_ws" / "config" / "tuned.xi.npy")

#: |A_fd - A_exact| / max|A_exact|: central differences with step 1e-5 on a map integrated at rtol 1e-10
#: (~1e-5 absolute noise on entries up to ~1e2, plus the O(step^2) truncation) against the exact
#: variational equations (which agree with differences at rtol 1e-13 to 1e-7; test_poincare).
FD_JACOBIAN_RTOL = 1e-4


@pytest.fixture(scope="module")
def controller(model, gait, decoupling):
    from biped_core.closed_loop import decentralized_controller

    return decentralized_controller(model, gait, xi=XI, decoupling=decoupling)


def _plant(human_mass_scale):
    from biped_core.model import BodyParameters, build_model

    return build_model(BodyParameters(human_mass_scale=human_mass_scale))


@pytest.mark.slow
def test_nominal_plant_fixed_point_is_x_star_and_the_difference_jacobian_is_the_exact_one(model, gait, controller, orbit_lin):
    from biped_core.poincare import jacobian

    r = po.plant_orbit(model, controller, gait.x_star)
    assert r.status == po.CONVERGED and r.iterations == 0 and r.residual < 1e-9
    assert r.distance_from_start == 0.0
    A = jacobian(orbit_lin, XI).A
    assert np.abs(r.jacobian - A).max() / np.abs(A).max() < FD_JACOBIAN_RTOL
    assert r.rho == pytest.approx(np.abs(np.linalg.eigvals(A)).max(), rel=1e-4)
    # margins of the nominal walk: both steps of the gait (0.5 s, 0.3 m forward, +-0.15 m sideways), feet loaded
    m = r.margins
    assert m.step_times_s == pytest.approx((0.5, 0.5), abs=1e-9)
    assert [v[0] for v in m.step_vectors_m] == pytest.approx([0.3, 0.3], abs=1e-9)
    assert m.min_normal_force_n > 0 and 0 < m.max_friction_ratio < 1
    d = json.loads(json.dumps(r.as_dict()))
    assert d["status"] == "converged" and len(d["eigenvalues"]) == 18 and len(d["dominant_mode"]) == 3
    names = [n for n, _ in r.dominant_mode(18)]
    assert sorted(names) == sorted(STATE_LABELS)  # every state once
    assert sum(w * w for _, w in r.dominant_mode(18)) == pytest.approx(1.0)


def test_bad_arguments_name_the_problem(model, gait, controller):
    with pytest.raises(ParameterError, match="x0 must be 18 finite numbers"):
        po.plant_orbit(model, controller, gait.x_star[:17])
    bad = gait.x_star.copy()
    bad[3] = np.nan
    with pytest.raises(ParameterError, match="x0 must be 18 finite"):
        po.plant_orbit(model, controller, bad)
    with pytest.raises(ParameterError, match="tol and step must be > 0"):
        po.plant_orbit(model, controller, gait.x_star, tol=0.0)
    with pytest.raises(ParameterError, match=r"jacobian0 must be \(18, 18\)"):
        po.plant_orbit(model, controller, gait.x_star, jacobian0=np.eye(17))


def test_a_start_whose_stride_falls_is_reported_not_raised(model, gait, controller):
    x = gait.x_star.copy()
    x[9 + 2] += 3.0  # 3 rad/s on the torso pitch rate: the first step falls
    r = po.plant_orbit(model, controller, x)
    assert r.status == po.FELL and r.jacobian is None and r.rho is None and r.margins is None
    assert "fall" in r.message


def test_continuation_inserts_levels_down_to_the_edge_and_stops(monkeypatch):
    """Bookkeeping of orbit_continuation on a stand-in solver that converges for levels >= 0.73."""
    calls = []

    def fake(plant, controller, x, *, jacobian0=None, **kw):
        calls.append((plant, jacobian0))
        ok = plant >= 0.73
        return po.PlantOrbit(po.CONVERGED if ok else po.STALLED, 1, 0.0 if ok else 1.0, np.full(18, plant),
                             np.eye(18) * plant if ok else None, None, None, 0.0, 1, 0.0)  # fmt: skip

    monkeypatch.setattr(po, "plant_orbit", fake)
    pts = po.orbit_continuation(lambda level: level, None, [0.9, 0.8, 0.7, 0.6], np.zeros(18), max_halvings=3)
    levels = [p.level for p in pts]
    assert levels[:2] == [0.9, 0.8]
    # 0.7 fails; 0.75 solves; 0.7 again fails; 0.725 fails; 0.7375 solves; 0.7 fails: 3 halvings used up
    assert levels[2:] == pytest.approx([0.7, 0.75, 0.7, 0.725, 0.7375, 0.7])
    solved = [p.level for p in pts if p.orbit.status == po.CONVERGED]
    assert max(solved) == 0.9 and min(solved) == pytest.approx(0.7375)  # the edge 0.73 to within 0.0125
    assert pts[-1].orbit.status == po.STALLED  # the failed level is last; 0.6 was never tried
    # each level starts from the last solved level's fixed point and Jacobian
    assert calls[0][1] is None and np.allclose(calls[1][1], np.eye(18) * 0.9)


@pytest.mark.slow
def test_mismatched_fixed_point_is_periodic_and_matches_the_linear_channel_to_second_order(model, gait, controller):
    """For the human 1 % and 2 % lighter, x_m is a fixed point of the full map (checked by an independent
    two-step run at rtol 1e-12), and x_m - x* = (I - A)^-1 E d + O(d^2) with E the human-mass column of
    the disturbance map (central differences of the nonlinear map, biped_core.disturbances): the error of
    the linear prediction is small, and its size shrinks ~4x when d halves."""
    from biped_core.disturbances import CHANNEL_NAMES, fd_disturbance_columns
    from biped_core.poincare_check import poincare_map

    nominal = po.plant_orbit(model, controller, gait.x_star)
    A = nominal.jacobian
    E = fd_disturbance_columns(model, gait, XI, [CHANNEL_NAMES.index("human_mass")])[:, 0]
    errors, relative = [], []
    for d in (-0.02, -0.01):
        plant = _plant(1.0 + d)
        r = po.plant_orbit(plant, controller, gait.x_star, jacobian0=A)
        assert r.status == po.CONVERGED, r.message
        assert np.abs(poincare_map(plant, gait, controller, r.x, rtol=1e-12) - r.x).max() < 1e-6
        predicted = np.linalg.solve(np.eye(18) - A, E * d)
        errors.append(np.linalg.norm(r.x - gait.x_star - predicted))
        relative.append(errors[-1] / np.linalg.norm(predicted))
        assert r.rho < 1
    assert relative[0] < 0.1
    assert 2.5 < errors[0] / errors[1] < 6.0  # an O(d^2) remainder: the ratio is ~4
