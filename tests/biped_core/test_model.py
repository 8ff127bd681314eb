"""The rigid-tree model and its stance dynamics (Pinocchio), checked against physics and each other."""


import numpy as np
import pytest
from scipy.integrate import solve_ivp

from biped_core.dynamics import reduced_dynamics, stance_acceleration, stance_jacobians, stance_rhs, total_energy
from biped_core.errors import NonFiniteError, ParameterError, StateShapeError
from biped_core.layout import B_MATRIX, NQ, Stance
from biped_core.model import BodyParameters, build_model, load_de_leva_table

from .helpers import lifted_state, random_state

# Central differences with step 1e-6 on functions of magnitude ~1e2 carry ~1e-9 round-off and
# ~1e-12 truncation error; 1e-6 relative leaves three orders of margin and still catches any wrong term.
FD_STEP = 1e-6
JACOBIAN_RTOL = 1e-6


def test_de_leva_table_is_complete_and_sums_to_one():
    table = load_de_leva_table()
    seg = table["segments"]
    total = seg["head"]["mass_fraction"] + seg["trunk"]["mass_fraction"]
    total += 2 * sum(seg[s]["mass_fraction"] for s in ("upper_arm", "forearm", "hand", "thigh", "shank", "foot"))
    assert total == pytest.approx(1.0, abs=1e-9)
    assert "de Leva" in table["source"]


def test_model_mass_and_structure(model):
    assert model.pin_model.nq == 12 and model.pin_model.nv == 12
    assert model.total_mass == pytest.approx(model.params.total_mass_kg, rel=1e-12)
    # Upper body (trunk + head + arms) inertia as de Leva implies: yaw inertia well above a thin cylinder's.
    torso = model.segments["torso"]
    assert torso.mass == pytest.approx(0.504 * 75.0 + 2 * 0.0494 * 75.0, rel=1e-9)
    assert torso.inertia[2, 2] > 0.6
    # Leg length of a 1.75 m human: hip joint to sole ~ 0.93 m.
    assert 0.85 < model.leg_length < 1.0


def test_body_parameters_bounds():
    with pytest.raises(ParameterError, match="total_mass_kg"):
        BodyParameters(total_mass_kg=-1.0)
    with pytest.raises(ParameterError, match="height_m"):
        BodyParameters(height_m=float("nan"))


def test_mass_scales_change_the_right_links():
    heavy = build_model(BodyParameters(prosthesis_mass_scale=1.2))
    base = build_model()
    assert heavy.total_mass > base.total_mass
    dm = heavy.total_mass - base.total_mass
    leg = base.segments["thigh"].mass + base.segments["shank"].mass
    assert dm == pytest.approx(0.2 * leg, rel=1e-9)


@pytest.mark.parametrize("stance", list(Stance))
def test_mass_matrix_spd_and_two_call_paths_agree(model, ws, rng, stance):
    for _ in range(20):
        x = random_state(rng, q_scale=0.4)
        u = rng.normal(0, 30, 6)
        M, h = reduced_dynamics(model, ws, x[:NQ], x[NQ:], stance)
        assert np.allclose(M, M.T, atol=1e-12)
        assert np.linalg.eigvalsh(M).min() > 0
        # constraintDynamics (KKT) and the reduced Lagrangian form give the same accelerations.
        a_kkt = stance_acceleration(model, ws, x, u, stance)
        a_lag = np.linalg.solve(M, B_MATRIX @ u - h)
        assert np.allclose(a_kkt, a_lag, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("stance", list(Stance))
def test_stance_jacobians_match_central_differences(model, ws, rng, stance):
    for _ in range(3):
        x = random_state(rng)
        u = rng.normal(0, 20, 6)
        A, Bu = stance_jacobians(model, ws, x, u, stance)
        Afd = np.zeros_like(A)
        for i in range(18):
            e = np.zeros(18)
            e[i] = FD_STEP
            Afd[:, i] = (stance_rhs(model, ws, x + e, u, stance) - stance_rhs(model, ws, x - e, u, stance)) / (2 * FD_STEP)
        Bfd = np.zeros_like(Bu)
        for i in range(6):
            e = np.zeros(6)
            e[i] = FD_STEP
            Bfd[:, i] = (stance_rhs(model, ws, x, u + e, stance) - stance_rhs(model, ws, x, u - e, stance)) / (2 * FD_STEP)
        assert np.abs(A - Afd).max() <= JACOBIAN_RTOL * np.abs(Afd).max()
        assert np.abs(Bu - Bfd).max() <= JACOBIAN_RTOL * np.abs(Bfd).max()


@pytest.mark.parametrize("stance", list(Stance))
def test_passive_stance_conserves_energy(model, ws, stance, rng):
    """u = 0, stance foot pinned: the constraint does no work, so kinetic + potential energy is constant.

    Tolerance 1e-6 relative over 0.3 s: DOP853 at rtol 1e-12 keeps the energy drift near 1e-10; a
    wrong sign or a missing term in the dynamics gives O(1) relative errors.
    """
    x0 = lifted_state(dq_scale=0.5, rng=rng)
    if stance is Stance.LEFT:
        from biped_core.layout import mirror_x

        x0 = mirror_x(x0)
    e0 = total_energy(model, ws, x0, stance)
    sol = solve_ivp(
        lambda t, x: stance_rhs(model, ws, x, np.zeros(6), stance),
        (0.0, 0.3),
        x0,
        method="DOP853",
        rtol=1e-12,
        atol=1e-12,
        dense_output=False,
        t_eval=np.linspace(0, 0.3, 31),
    )
    assert sol.success
    energies = np.array([total_energy(model, ws, x, stance) for x in sol.y.T])
    assert np.abs(energies - e0).max() <= 1e-6 * abs(e0)
    # ... and the motion is not trivial (the robot really moved).
    assert np.abs(sol.y[:, -1] - x0).max() > 0.05


@pytest.mark.parametrize("stance", [Stance.RIGHT, Stance.LEFT])
def test_kinetic_energy_is_the_quadratic_form_of_the_stance_mass_matrix(model, ws, rng, stance):
    """Pinocchio's kinetic energy of the floating-base state (energies) equals 1/2 dq^T M(q) dq with the
    constrained mass matrix of reduced_dynamics: two routes through the same model (the velocity of the
    pinned stance foot zero in both). 1e-10 relative: round-off of the two assemblies."""
    from biped_core.dynamics import energies

    x = lifted_state(dq_scale=0.5, rng=rng)
    M, _ = reduced_dynamics(model, ws, x[:9], x[9:], stance)
    ke, pe = energies(model, ws, x, stance)
    assert ke == pytest.approx(0.5 * x[9:] @ M @ x[9:], rel=1e-10)
    assert ke + pe == total_energy(model, ws, x, stance)


def test_bad_input_raises_typed_errors(model, ws):
    with pytest.raises(StateShapeError, match="shape \\(18,\\)"):
        stance_acceleration(model, ws, np.zeros(17), np.zeros(6), Stance.RIGHT)
    x = np.zeros(18)
    x[4] = np.nan
    with pytest.raises(NonFiniteError, match="indices \\[4\\]"):
        stance_acceleration(model, ws, x, np.zeros(6), Stance.RIGHT)
    with pytest.raises(StateShapeError, match="input u"):
        stance_acceleration(model, ws, np.zeros(18), np.zeros(5), Stance.RIGHT)
    # Both are ValueErrors, so callers that catch ValueError still work.
    assert issubclass(StateShapeError, ValueError) and issubclass(NonFiniteError, ValueError)


def test_contact_force_obeys_newton(model, ws, rng):
    """The ground force is the only external force besides gravity: f = m (a_com - g).

    a_com is computed by Pinocchio's centre-of-mass kinematics from the joint accelerations, independent
    of the constraint solver that produced the force. Tolerance 1e-8 relative (round-off of two solves).
    """
    import pinocchio as pin

    from biped_core.dynamics import contact_force, pin_q

    LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
    data = model.pin_model.createData()
    for stance in Stance:
        for _ in range(5):
            x = random_state(rng)
            u = rng.normal(0, 30, 6)
            f, ratio = contact_force(model, ws, x, u, stance)
            ddq = stance_acceleration(model, ws, x, u, stance)
            qp = pin_q(x[:NQ])
            J = pin.computeFrameJacobian(model.pin_model, data, qp, model.foot_frame[stance], LWA)[:3]
            v = np.concatenate([-J[:, 3:] @ x[NQ:], x[NQ:]])
            pin.forwardKinematics(model.pin_model, data, qp, v, np.zeros(12))
            drift = pin.getFrameClassicalAcceleration(model.pin_model, data, model.foot_frame[stance], LWA).linear
            a = np.concatenate([-J[:, 3:] @ ddq - drift, ddq])
            pin.centerOfMass(model.pin_model, data, qp, v, a)
            f_newton = model.total_mass * (data.acom[0] - np.array([0.0, 0.0, -9.81]))
            assert np.allclose(f, f_newton, rtol=1e-8, atol=1e-8 * model.total_mass * 9.81)
            if f[2] > 0:
                assert ratio == pytest.approx(np.hypot(f[0], f[1]) / f[2])
