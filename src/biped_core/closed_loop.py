"""The decentralized closed loop offline: both local controllers fed from the full state.

:func:`decentralized_controller` returns ``u = controller(t, x, stance)`` for the simulator: it builds
each subsystem's measurement from x (the same quantities the ROS simulator publishes) and calls the two
local controllers, each of which only sees its own measurement.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .controllers import OrbitDecoupling, OutputZeroingController, orbit_decoupling
from .gains import DEFAULT_K0, DEFAULT_K1, LocalGains, gains_from_xi, initial_gains
from .gait import Gait
from .layout import NU, Stance
from .measurements import measure_human, measure_prosthesis
from .model import BipedModel
from .simulate import reset_controller


@dataclass(frozen=True, eq=False)
class DecentralizedController:
    """Callable ``u = f(t, x, stance)`` made of the two local controllers."""

    model: BipedModel
    human: object
    prosthesis: object

    def __post_init__(self):
        object.__setattr__(self, "_ws", self.model.create_workspace())

    def reset(self) -> None:
        """Forget the local controllers' memory (the impact correction's step, a filter's state): the
        simulators call it at their start."""
        reset_controller(self.human)
        reset_controller(self.prosthesis)

    def __call__(self, t: float, x: np.ndarray, stance: Stance) -> np.ndarray:
        ws = self._ws
        u = np.empty(NU)
        u[:3] = self.human.command(measure_human(self.model, ws, x, stance))
        u[3:] = self.prosthesis.command(measure_prosthesis(self.model, ws, x, stance))
        return u


def decentralized_controller(
    model: BipedModel,
    gait: Gait,
    human_gains: LocalGains | None = None,
    prosthesis_gains: LocalGains | None = None,
    *,
    xi: np.ndarray | None = None,
    k0: float = DEFAULT_K0,
    k1: float = DEFAULT_K1,
    decoupling: OrbitDecoupling | None = None,
    impact_correction: float = 0.0,
    feedback_torque_limit: float = 0.0,
) -> DecentralizedController:
    """The paper's decentralized output-zeroing closed loop for given gains (default xi0).

    Pass either the two :class:`LocalGains` or ``xi`` (78,) with ``k0``, ``k1`` and ``impact_correction``
    (:class:`~biped_core.gains.LocalGains`; the gains carry their own when given). ``feedback_torque_limit``
    (N m, 0: off) bounds each joint's feedback torque in both controllers
    (:class:`~biped_core.controllers.OutputZeroingController`).
    """
    if xi is not None:
        human_gains, prosthesis_gains = gains_from_xi(xi, k0=k0, k1=k1, impact_correction=impact_correction)
    elif human_gains is None or prosthesis_gains is None:
        human_gains, prosthesis_gains = initial_gains(k0=k0, k1=k1)
    dec = decoupling or orbit_decoupling(model, gait)
    from .layout import HUMAN, PROSTHESIS

    return DecentralizedController(
        model,
        OutputZeroingController(HUMAN, human_gains, gait, dec, feedback_torque_limit=feedback_torque_limit),
        OutputZeroingController(PROSTHESIS, prosthesis_gains, gait, dec, feedback_torque_limit=feedback_torque_limit),
    )
