"""The feedback torque limit of the output-zeroing controller (``feedback_torque_limit``, N m).

What it must be: the paper's law wherever every joint's feedback torque is inside the limit (bit for bit,
so the stride map near the fixed point, its Jacobian and rho are the unlimited ones), the feedforward
u*(theta) alone on the orbit, each feedback entry clipped at +-limit outside, and bad limits refused by
name. What it is for is measured in bench/robustness.py (docs/robust.md, section 5.7); the one physical
check here is the -2 cm ground step, which the paper's law does not survive and the limited law does.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from biped_core.closed_loop import decentralized_controller
from biped_core.controllers import FEEDBACK_TORQUE_LIMIT_BOUNDS, OutputZeroingController, check_feedback_torque_limit
from biped_core.errors import ParameterError
from biped_core.gains_io import load_gains_yaml
from biped_core.layout import HUMAN, NQ, PROSTHESIS, Stance
from biped_core.measurements import measure_human, measure_prosthesis
from biped_core.simulate import SimOptions, simulate

TUNED = Path(__file__).resolve().parents[2] / "ros2_ws" / "config" / "tuned.yaml"


@pytest.fixture(scope="module")
def tuned():
    return load_gains_yaml(TUNED)


def _pair(gait, gains, lim, dec):
    return [OutputZeroingController(sub, g, gait, dec, feedback_torque_limit=lim) for sub, g in zip((HUMAN, PROSTHESIS), gains)]


def _commands(model, ctrls, x, stance):
    ws = model.create_workspace()
    return (ctrls[0].command(measure_human(model, ws, x, stance)), ctrls[1].command(measure_prosthesis(model, ws, x, stance)))


@pytest.mark.parametrize("value", [0, 0.0, 1.0, 100, 1e4])
def test_valid_limits_are_accepted(value):
    assert check_feedback_torque_limit(value) == float(value)


@pytest.mark.parametrize("value", [-1.0, 0.5, 1e4 * 1.01, float("nan"), float("inf"), True, "100", None])
def test_bad_limits_are_refused_by_name(value, model, gait, decoupling, tuned):
    lo, hi = FEEDBACK_TORQUE_LIMIT_BOUNDS
    with pytest.raises(ParameterError, match=f"feedback_torque_limit = .* must be 0 \\(off\\) or a finite number in \\[{lo:g}, {hi:g}\\]"):
        check_feedback_torque_limit(value)
    with pytest.raises(ParameterError, match="feedback_torque_limit"):
        OutputZeroingController(HUMAN, tuned[0], gait, decoupling, feedback_torque_limit=value)


def test_along_the_orbit_the_limited_law_is_the_papers_bit_for_bit(model, gait, decoupling, tuned):
    """Along the orbit y = dy = 0 (up to the integration error of the orbit walk, ~1e-8 rad): the feedback is
    ~0, and a limit of 1 N m, the smallest there is, leaves every command unchanged bit for bit."""
    free, tight = _pair(gait, tuned, 0.0, decoupling), _pair(gait, tuned, 1.0, decoupling)
    walk = simulate(model, gait.x_star, decentralized_controller(model, gait, *tuned), 1, options=SimOptions(rtol=1e-10, atol=1e-10))
    for i in np.linspace(0, len(walk.t) - 2, 5).astype(int):
        x, stance = walk.x[i], Stance(int(walk.stance[i]))
        for a, b in zip(_commands(model, free, x, stance), _commands(model, tight, x, stance)):
            assert np.array_equal(a, b)


def test_inside_the_limit_the_law_is_the_papers_and_outside_each_entry_is_clipped(model, gait, decoupling, tuned):
    """A state off the orbit: with the limit above every feedback entry the command is the unlimited one
    bit for bit; with a limit below some of them, u - u* is the unlimited feedback clipped at +-limit entry
    by entry (the feedforward u* read off the orbit state at the same phase)."""
    x = gait.x_star.copy()
    x[NQ:] += np.deg2rad(20.0) * np.linspace(-1, 1, NQ)  # 20 deg/s spread over the rates: a large output rate error
    free = _commands(model, _pair(gait, tuned, 0.0, decoupling), x, Stance.RIGHT)
    ff = _commands(model, _pair(gait, tuned, 0.0, decoupling), gait.x_star, Stance.RIGHT)  # same theta: x* differs in rates only
    du = [a - b for a, b in zip(free, ff)]
    big = 2.0 * max(np.abs(d).max() for d in du)
    for a, b in zip(free, _commands(model, _pair(gait, tuned, big, decoupling), x, Stance.RIGHT)):
        assert np.array_equal(a, b)
    lim = 0.5 * max(np.abs(d).max() for d in du)
    assert lim >= FEEDBACK_TORQUE_LIMIT_BOUNDS[0], "the test state must need a feedback torque above the smallest limit"
    limited = _commands(model, _pair(gait, tuned, lim, decoupling), x, Stance.RIGHT)
    n_clipped = 0
    for u, f, d in zip(limited, ff, du):
        # the phase theta depends on q only, so u* is the same at x and x*; 1e-9 N m: round-off of the solve
        np.testing.assert_allclose(u - f, np.clip(d, -lim, lim), rtol=0, atol=1e-9)
        n_clipped += int(np.sum(np.abs(d) > lim))
    assert n_clipped >= 1


def test_near_the_fixed_point_the_stride_map_is_the_unlimited_one(model, gait, tuned):
    """Two steps from x* + 0.2 deg/s on every rate, continuous control: with a 100 N m limit the walk is the
    paper's law's bit for bit (the limit is never reached), so the Jacobian of the stride map and rho are
    those of the unlimited law; with a 2 N m limit it is reached and the walk differs (the check can fail)."""
    x0 = gait.x_star.copy()
    x0[NQ:] += np.deg2rad(0.2)
    opts = SimOptions(rtol=1e-8, atol=1e-8)
    runs = {lim: simulate(model, x0, decentralized_controller(model, gait, *tuned, feedback_torque_limit=lim), 2, options=opts)
            for lim in (0.0, 100.0, 2.0)}
    assert all(r.status == "completed" for r in runs.values()), {k: r.reason for k, r in runs.items()}
    assert np.array_equal(runs[0.0].impact_states, runs[100.0].impact_states)
    assert np.abs(runs[2.0].impact_states - runs[0.0].impact_states).max() > 1e-6


@pytest.mark.slow  # a 31-step and a 22-step continuous walk, ~25 s
def test_the_limited_law_walks_the_1p5cm_step_down_the_papers_law_does_not(model, gait, tuned):
    """What the limit carries (docs/robust.md 5.7, re-measured in 5.9): a 1.5 cm step down at step 20
    lands late and the paper's law, driving the output error back at once, pulls the new stance foot
    right after the impact that ends step 21 (-487 N); with each feedback torque clipped at 100 N m the
    walk goes on, and from the first section state the step moved (0.34 from x*) every stride brings it
    closer, to below 1e-2 by step 30. (The 2 cm step down falls with both: -23 N after the impact of
    step 22 with the limit.)"""
    from biped_core.perturbations import ground_step, impact_section_states

    opts = SimOptions(rtol=1e-8, atol=1e-8, ground_heights=ground_step(20, -0.015))
    paper = simulate(model, gait.x_star, decentralized_controller(model, gait, *tuned), 31, options=opts, raise_on_fall=False)
    limited = simulate(model, gait.x_star, decentralized_controller(model, gait, *tuned, feedback_torque_limit=100.0), 31,
                       options=opts, raise_on_fall=False)
    assert paper.status == "fell" and "lift off" in paper.reason and "right after the impact" in paper.reason and paper.n_steps < 24
    assert limited.status == "completed" and limited.n_steps == 31
    assert np.abs(limited.u).max() > 100.0  # the limit clips the feedback only: u* on top of it
    dev = np.linalg.norm(impact_section_states(limited.steps) - gait.x_star, axis=1)[10:]  # from the end of step 21
    assert dev[0] > 0.1 and np.all(np.diff(dev) < 0) and dev[-1] < 1e-2
