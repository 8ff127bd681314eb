"""The offline twin of a lockstep ROS run: the same core calls in the same order, no ROS.

Per tick: :meth:`biped_core.loop.Plant.sense` (what the simulator publishes), the two measurements as
the controller nodes rebuild them and one ``command`` per controller
(:class:`biped_core.loop.ControllerPair`: the prosthesis derives psi_2 from the IMU readings), one
:meth:`biped_core.loop.Plant.step`.
"""

from __future__ import annotations

import numpy as np

from biped_core.gains import initial_gains
from biped_core.layout import HUMAN, PROSTHESIS, Stance
from biped_core.loop import ControllerPair, Plant
from biped_core.measurements import measure_human, measure_prosthesis
from biped_core.simulate import HybridState
from biped_ros.controller_factory import ControllerSettings, make_controller


def default_controllers(settings: ControllerSettings | None = None):
    """The controllers the nodes build with their default (initial) gains."""
    return controllers_for(initial_gains(), settings)


def controllers_for(gains, settings: ControllerSettings | None = None):
    """(human, prosthesis) controllers the nodes build for ``gains = (human LocalGains, prosthesis LocalGains)``."""
    settings = settings or ControllerSettings()
    return make_controller(HUMAN, gains[0], settings), make_controller(PROSTHESIS, gains[1], settings)


def offline_lockstep(model, x0, stance0, human_ctl, prosthesis_ctl, steps: int, dt: float = 1e-3, switch=None):
    """Run the lockstep loop offline.

    ``switch = (k, human_ctl, prosthesis_ctl)``: from the k-th tick whose stance differs from the previous
    tick's on, use these controllers (what a controller node does with gains staged before the k-th impact).

    Returns
    -------
    xs : (n_ticks, 18) array
        State at each tick (what ``/biped/state`` carries), tick 0 first.
    impacts : list of StepRecord
    reason : str
        Fall reason (empty when the steps were completed).
    """
    plant = Plant(model, HybridState(0.0, np.asarray(x0, dtype=float), Stance(stance0)), dt)
    pair = ControllerPair(human_ctl, prosthesis_ctl)
    xs, impacts, reason = [], [], ""
    changes, last = 0, plant.state.stance
    while plant.state.step_index < steps:
        frame = plant.sense()
        xs.append(plant.state.x.copy())
        if frame.phase.stance != last:
            changes += 1
            last = frame.phase.stance
            if switch is not None and changes == switch[0]:
                pair = ControllerPair(switch[1], switch[2])
        r = plant.step(pair.command(frame))
        impacts += r.impacts
        reason = r.fall_reason
        if reason:
            break
    return np.array(xs), impacts, reason


def sampled_controller(model, human_ctl, prosthesis_ctl):
    """``u = controller(t, x, stance)`` for :func:`biped_core.simulate.simulate_sampled`: the two local
    controllers fed by the core's measurement functions."""
    ws = model.create_workspace()

    def controller(t, x, stance):
        return np.concatenate(
            [human_ctl.command(measure_human(model, ws, x, stance)), prosthesis_ctl.command(measure_prosthesis(model, ws, x, stance))]
        )

    return controller
