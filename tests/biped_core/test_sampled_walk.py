"""The proof walks in the sampled loop (``verification.walk(..., period=dt)``): the 1 kHz zero-order hold
of the ROS graph settles on its own orbit an O(dt) offset from x*, so convergence is judged against that
floor; ``simulate_sampled``'s step callback feeds the section deviations."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from biped_core.closed_loop import decentralized_controller
from biped_core.gains_io import load_gains_yaml
from biped_core.layout import COORDINATE_NAMES
from biped_core.simulate import simulate_sampled
from biped_core.verification import SAMPLED_FLOOR_FACTOR, perturbed_state, sampled_floor, walk

REPO = Path(__file__).resolve().parents[2]

STEPS = 12
DT = 1e-3


@pytest.fixture(scope="module")
def tuned(model, gait):
    return decentralized_controller(model, gait, *load_gains_yaml(REPO / "ros2_ws" / "config" / "tuned.yaml"))


def test_step_callback_sees_every_impact_of_the_sampled_loop(model, gait, tuned):
    seen = []
    res = simulate_sampled(model, gait.x_star.copy(), tuned, 4, dt=DT, progress=seen.append)
    assert [s.index for s in seen] == [0, 1, 2, 3] and all(a is b for a, b in zip(seen, res.steps))


def test_sampled_walk_converges_to_the_floor_and_a_large_start_does_not(model, gait, tuned):
    """The floor is O(dt) (the shipped gait: ~1e-2 at 1 ms, far above the continuous loop's 1e-9); the
    paper's -2 deg/s on the torso roll rate ends within SAMPLED_FLOOR_FACTOR of it; a start far outside
    the basin (-30 deg/s on all nine rates) falls or stays away, and is not counted converged."""
    floor = sampled_floor(model, gait, tuned, STEPS, DT)
    assert 1e-3 < floor < 5e-2
    comp = COORDINATE_NAMES.index("torso_roll")
    w = walk(model, gait, None, comp, -2.0, n_steps=STEPS, controller=tuned, period=DT, floor=floor)
    assert w.status == "completed" and w.steps == STEPS and w.converged
    assert len(w.deviation) == 1 + STEPS // 2 and w.deviation[-1] < SAMPLED_FLOOR_FACTOR * floor
    assert w.deviation[0] == pytest.approx(np.radians(2.0))
    np.testing.assert_allclose(perturbed_state(gait, comp, -2.0)[9 + comp] - gait.x_star[9 + comp], np.radians(-2.0))
    far = walk(model, gait, None, None, -30.0, n_steps=STEPS, controller=tuned, period=DT, floor=floor)
    assert not far.converged


def test_a_sampled_walk_needs_its_floor(model, gait, tuned):
    with pytest.raises(ValueError, match="floor"):
        walk(model, gait, None, 0, -2.0, n_steps=2, controller=tuned, period=DT)
    with pytest.raises(ValueError, match="n_steps >= 2"):  # one step never returns to the right-stance section
        sampled_floor(model, gait, tuned, 1, DT)
