"""The hybrid simulator: event location, falls, bad input, mirror symmetry, sampled mode."""

import numpy as np
import pytest

from biped_core.errors import NonFiniteError, RobotFell, StateShapeError
from biped_core.kinematics import swing_height
from biped_core.layout import NQ, Stance, mirror_x
from biped_core.simulate import SimOptions, simulate, simulate_sampled

from .helpers import PosturePD, lifted_state


def test_bad_initial_state_raises(model):
    with pytest.raises(StateShapeError):
        simulate(model, np.zeros(17), PosturePD(), 1)
    x = lifted_state()
    x[3] = np.inf
    with pytest.raises(NonFiniteError):
        simulate(model, x, PosturePD(), 1)


def test_passive_robot_falls_with_a_reason(model):
    zero = lambda t, x, st: np.zeros(6)  # noqa: E731
    with pytest.raises(RobotFell) as info:
        simulate(model, lifted_state(), zero, 10)
    err = info.value
    assert err.result is not None and err.result.status == "fell"
    assert err.reason  # e.g. pelvis too low, or the swing foot hit the ground while falling
    # Non-raising mode returns the same partial trajectory.
    res = simulate(model, lifted_state(), zero, 10, raise_on_fall=False)
    assert res.status == "fell" and res.reason == err.reason


def test_no_impact_within_time_limit(model):
    """Holding the swing foot 28 cm up never touches down within 0.3 s: the run stops by the limit."""
    posture = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -0.8, 1.6])
    ctrl = PosturePD(kp=3000.0, kd=300.0, posture=posture)
    opts = SimOptions(max_step_time=0.3)
    res = simulate(model, np.concatenate([posture, np.zeros(NQ)]), ctrl, 1, options=opts, raise_on_fall=False)
    assert res.status == "fell"
    assert res.reason == "no impact within 0.3 s (step 0)"
    assert res.t[-1] == pytest.approx(0.3)


def test_touchdown_is_located_exactly(model):
    """A PD posture controller that lowers the swing foot: the impact lies on the guard to 1e-12 m."""
    posture = np.array([0.0, 0.0, 0.05, 0.0, 0.0, 0.0, 0.0, -0.3, 0.0])  # swing leg straight: foot below ground
    ctrl = PosturePD(kp=400.0, kd=40.0, posture=posture)
    opts = SimOptions(check_normal_force=False, min_pelvis_height=0.0)
    res = simulate(model, lifted_state(), ctrl, 1, options=opts, raise_on_fall=False)
    assert res.n_steps == 1, res.reason
    step = res.steps[0]
    ws = model.create_workspace()
    assert abs(swing_height(model, ws, step.x_minus[:NQ], Stance.RIGHT)) < 1e-12
    # The sample before the impact is still above the ground: the crossing was bracketed, not skipped.
    before = res.x[res.t < step.t_impact][-1]
    assert swing_height(model, ws, before[:NQ], Stance.RIGHT) > 0


def test_mirrored_initial_condition_gives_mirrored_trajectory(model):
    posture = np.array([0.0, 0.0, 0.05, 0.0, 0.0, 0.0, 0.0, -0.3, 0.0])
    ctrl = PosturePD(kp=400.0, kd=40.0, posture=posture)
    opts = SimOptions(check_normal_force=False, min_pelvis_height=0.0)
    rng = np.random.default_rng(3)
    x0 = lifted_state(dq_scale=0.3, rng=rng)
    a = simulate(model, x0, ctrl, 1, options=opts, raise_on_fall=False)
    b = simulate(model, mirror_x(x0), ctrl, 1, stance0=Stance.LEFT, options=opts, raise_on_fall=False)
    assert a.n_steps == b.n_steps == 1
    assert a.steps[0].t_impact == pytest.approx(b.steps[0].t_impact, abs=1e-9)
    # Integration tolerance 1e-10: the two runs take identical step sizes only up to round-off.
    assert np.allclose(mirror_x(a.steps[0].x_plus), b.steps[0].x_plus, atol=1e-7)


def test_sampled_simulation_converges_to_continuous(model):
    """The ZOH/RK4 simulator with a fast sample rate approaches the adaptive one (first order in dt)."""
    posture = np.array([0.0, 0.0, 0.05, 0.0, 0.0, 0.0, 0.0, -0.3, 0.0])
    ctrl = PosturePD(kp=400.0, kd=40.0, posture=posture)
    opts = SimOptions(check_normal_force=False, min_pelvis_height=0.0)
    ref = simulate(model, lifted_state(), ctrl, 1, options=opts, raise_on_fall=False).steps[0]
    errs = []
    for dt in (2e-3, 1e-3, 5e-4):
        s = simulate_sampled(model, lifted_state(), ctrl, 1, dt=dt, options=opts, raise_on_fall=False).steps[0]
        errs.append(abs(s.t_impact - ref.t_impact))
    assert errs[2] < errs[1] < errs[0]
    assert errs[2] < 2e-3


def test_advance_with_the_workspace_memos_equals_fresh_workspaces(model, gait):
    """advance reuses the swing height of the state it returned, and advance_period returns the final
    stance evaluation (the next tick's accelerometers read it): the same states, bit for bit, as with a
    fresh workspace (no memo) on every call, and the same accelerations as a fresh evaluation."""
    from biped_core.dynamics import last_contact_force, stance_acceleration
    from biped_core.simulate import HybridState, SimOptions, advance, advance_period

    x0 = gait.x_star.copy()
    x0[9 + 1] -= 0.03
    ws = model.create_workspace()
    a = b = HybridState(0.0, x0, Stance.RIGHT)
    u = np.array([1.0, -2.0, 0.5, 0.3, -0.7, 2.0])
    for k in range(700):  # through the first impact
        r = advance_period(model, ws, a, u, 1e-3, SimOptions())
        a, ia, ra = r.state, r.impacts, r.fall_reason
        force = last_contact_force(ws).copy()
        b, ib, rb = advance(model, model.create_workspace(), b, u, 1e-3, SimOptions())
        assert np.array_equal(a.x, b.x) and a.stance == b.stance and a.lifted == b.lifted and ra == rb
        assert [s.t_impact for s in ia] == [s.t_impact for s in ib]
        fresh = model.create_workspace()
        want = stance_acceleration(model, fresh, a.x, u, a.stance, validate=False)
        if r.ddq is None:  # the period ended early: only with a fall reason
            assert ra
            continue
        assert np.array_equal(r.ddq, want) and np.array_equal(force, last_contact_force(fresh))
    assert b.step_index >= 1


def test_a_command_that_pulls_the_stance_foot_at_the_first_instant_is_a_fall(model, gait):
    """The first instant of a step is checked like every other: +300 N m on the right hip roll at x* (right
    stance) asks the ground for a pull (-68.5 N, from the constraint dynamics), so the walk stops at once;
    without the normal-force check the same command runs on (the check, not the dynamics, stops it)."""
    u = np.zeros(6)
    u[0] = 300.0

    def pull(t, x, stance):
        return u if t < 1e-3 else np.zeros(6)

    res = simulate(model, gait.x_star, pull, 1, raise_on_fall=False)
    assert res.status == "fell" and "at the start of step 0" in res.reason and "normal force < 0 (-68.5 N)" in res.reason
    assert res.t.size == 1  # stopped at the first sample
    free = simulate(model, gait.x_star, pull, 1, options=SimOptions(check_normal_force=False, max_step_time=0.01), raise_on_fall=False)
    assert free.t.size > 1 and "start of step 0" not in free.reason


def test_sampled_loop_checks_the_first_command_of_a_step(model, gait):
    """The same pull as a zero-order-hold command: the first period's command is checked at its first
    instant (the end-of-period check alone would see the state 1 ms later)."""
    u = np.zeros(6)
    u[0] = 300.0
    res = simulate_sampled(model, gait.x_star, lambda t, x, stance: u if t < 1e-9 else np.zeros(6), 1, raise_on_fall=False)
    assert res.status == "fell" and "the first command of step 0" in res.reason and "(-68.5 N)" in res.reason


def test_an_integrator_failure_is_a_fall_with_the_integrators_message(model, gait, monkeypatch):
    import biped_core.simulate as sim

    class Failing(sim.DOP853):
        def step(self):
            self.status = "failed"
            return "Required step size is less than spacing between numbers."

    monkeypatch.setattr(sim, "DOP853", Failing)
    res = simulate(model, gait.x_star, lambda t, x, stance: np.zeros(6), 1, raise_on_fall=False)
    assert res.status == "fell" and res.reason == "integrator failed in step 0: Required step size is less than spacing between numbers."
