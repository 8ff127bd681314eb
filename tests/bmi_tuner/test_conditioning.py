"""Decoupling conditioning along the orbit and the repair of a near-singular start (bmi_tuner.conditioning)."""

import numpy as np
import pytest

from biped_core.gains import elevate_xi, initial_gains, xi_from_gains
from biped_core.poincare import XI_INDEX
from bmi_tuner.conditioning import DEFAULT_MAX_CONDITION, condition_start, decoupling_conditions
from bmi_tuner.intuitive import intuitive_starts

#: SLSQP meets its constraint to ~1e-9 in log(cond); the accepted violation is 1e-6 in log(cond).
COND_REL_TOL = 1e-5
#: Index of an intuitive start whose human controller regulates the absolute thigh angles in its own
#: stance: cond(D) ~ 5e4 along the right stance.
THIGH_START = 44


@pytest.fixture(scope="module")
def thigh_start():
    label, xi = intuitive_starts()[THIGH_START]
    assert label.startswith("human thigh (own stance)")
    return xi


def test_nominal_start_is_well_conditioned_and_untouched(orbit_lin):
    xi0 = xi_from_gains(*initial_gains())
    rep = condition_start(orbit_lin, xi0)
    assert rep.repaired == ()
    np.testing.assert_array_equal(rep.xi, xi0)
    assert rep.step_norm == 0.0
    assert max(rep.before.values()) < DEFAULT_MAX_CONDITION
    assert "not changed" in rep.describe()


def test_conditions_match_a_direct_evaluation(orbit_lin, thigh_start):
    """At the grid's end points cond(L Gamma(theta)) by hand equals the function's (n_theta = 2)."""
    from biped_core.layout import Stance
    from biped_core.poincare import SUBSYSTEMS, split_xi

    got = decoupling_conditions(orbit_lin, thigh_start, n_theta=2)
    Ls = split_xi(thigh_start)
    for stance in (Stance.RIGHT, Stance.LEFT):
        pf = orbit_lin.gait.phases[stance]
        for sub in SUBSYSTEMS:
            conds = [np.linalg.cond(Ls[(sub.name, stance)] @ orbit_lin.decoupling.gamma(sub, stance, th))
                     for th in (pf.theta_start, pf.theta_end)]
            assert got[(sub.name, stance.name.lower())] == pytest.approx(max(conds), rel=1e-9)


def test_degree_elevation_leaves_the_conditions_unchanged(orbit_lin, thigh_start):
    """Elevating xi to degree 3 writes the same L(theta): the Bezier evaluation must give the same cond."""
    c0 = decoupling_conditions(orbit_lin, thigh_start, n_theta=11)
    c3 = decoupling_conditions(orbit_lin, elevate_xi(thigh_start, 3), n_theta=11)
    for key in c0:
        assert c3[key] == pytest.approx(c0[key], rel=1e-9)


@pytest.mark.parametrize("degree", [0, 2])
def test_thigh_start_is_repaired_minimally(orbit_lin, thigh_start, degree):
    xi = elevate_xi(thigh_start, degree)
    rep = condition_start(orbit_lin, xi)
    assert rep.repaired == (("human", "right"),)
    assert rep.before[("human", "right")] > 1e4  # the diagnosis: near-singular along the right stance
    after = decoupling_conditions(orbit_lin, rep.xi)
    assert max(after.values()) <= DEFAULT_MAX_CONDITION * (1 + COND_REL_TOL)
    # the nearest such point lies on the bound (the constraint is active), not inside it
    assert after[("human", "right")] == pytest.approx(DEFAULT_MAX_CONDITION, rel=1e-3)
    # only the repaired block moved
    from biped_core.layout import Stance
    from biped_core.poincare import xi_index

    moved = np.zeros(xi.size, dtype=bool)
    moved[xi_index(degree, "human", Stance.RIGHT).ravel()] = True
    np.testing.assert_array_equal(rep.xi[~moved], xi[~moved])
    assert rep.step_norm == pytest.approx(float(np.linalg.norm(rep.xi - xi)))
    # minimal: half of the step leaves the bound violated (a much longer step than needed would not)
    half = xi + 0.5 * (rep.xi - xi)
    assert decoupling_conditions(orbit_lin, half)[("human", "right")] > DEFAULT_MAX_CONDITION
    assert "human (right stance)" in rep.describe()


def test_bad_input_is_named(orbit_lin):
    xi0 = xi_from_gains(*initial_gains())
    with pytest.raises(ValueError, match="max_condition"):
        condition_start(orbit_lin, xi0, max_condition=1.0)
    bad = xi0.copy()
    bad[XI_INDEX[("human", next(iter(XI_INDEX))[1])].ravel()[0]] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        condition_start(orbit_lin, bad)
    with pytest.raises(ValueError, match="78"):
        condition_start(orbit_lin, xi0[:-1])


def test_tune_biped_starts_from_the_repaired_point(orbit_lin, thigh_start):
    from bmi_tuner.biped import tune_biped

    t = tune_biped(orbit_lin, thigh_start, max_iter=1)
    assert t.start_repair.repaired == (("human", "right"),)
    np.testing.assert_array_equal(t.xi0, thigh_start)  # the user's start is reported as given
    assert t.result.history[0].rho_start == pytest.approx(t.rho_start, rel=1e-12)
    assert t.rho_start != pytest.approx(t.rho_initial)
    off = tune_biped(orbit_lin, thigh_start, max_iter=1, max_condition=None)
    assert off.start_repair is None
    assert off.result.history[0].rho_start == pytest.approx(off.rho_initial, rel=1e-12)
