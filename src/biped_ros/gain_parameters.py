"""A controller's gains as typed ROS parameters: validated on set, staged, applied at the next impact.

Protocol (both controller nodes):

1. The gains are declared as parameters named as :meth:`biped_core.gains.LocalGains.to_parameters`
   (``k0``, ``k1``, the integer ``output_degree`` D, ``right_stance.H``, ``left_stance.H`` and, for the
   prosthesis, ``right_stance.H_imu``, ``left_stance.H_imu``; flat double arrays holding the D + 1 Bezier
   coefficient matrices of the phase-scheduled outputs one after the other, each row-major -- for
   D = 0 just the row-major matrix), with descriptors (type, description, shape, bounds). Their
   initial values come from ``--ros-args --params-file FILE`` or the defaults. A change of
   ``output_degree`` changes the length of every matrix, so it is accepted only together with all of
   them in one atomic request (``biped-set-gains`` sends such a file atomically by itself).
2. A set request is checked by the on-set callback *without side effects*: the requested values are
   merged into the staged (or active) gain set, :class:`~biped_core.gains.LocalGains` checks shapes,
   finiteness and bounds, the controller-provided hook (``validate(gains)``, by default
   :func:`biped_ros.controller_factory.validate_gains`) checks the rest, and the new controller is
   built (not yet used). A failure -- any exception of the checks or of the build, so a validation
   hook that raises something unexpected never takes the node down -- returns
   ``SetParametersResult(successful=False, reason=...)`` and changes nothing. Undeclaring a gain
   (a ``NOT_SET`` value) is rejected too.
3. An accepted change is *staged* by the post-set callback (the controller built by the check); the
   running one is untouched.
4. At the next impact -- the first tick whose ``/gait/phase`` stance differs from the previous tick's --
   the staged set replaces the active one in one assignment, and the change is logged with the sim time.

So the node's parameter values always show the latest accepted (staged) set; :attr:`GainParameters.active`
is what the controller runs.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from biped_core.controllers import LocalController
from biped_core.errors import ParameterError
from biped_core.gains import H_ENTRY_BOUND, IMPACT_CORRECTION_BOUNDS, MIN_IMPACT_CORRECTION, K0_BOUNDS, K1_BOUNDS, MAX_OUTPUT_DEGREE, LocalGains
from biped_core.layout import IMU_ANGLE_NAMES, N_PSI, Subsystem
from biped_core.measurements import PhaseMeasurement

from .stamps import seconds


def parameter_descriptors(subsystem: Subsystem) -> dict:
    """``{name: rcl_interfaces/ParameterDescriptor}`` of the gain parameters of ``subsystem``."""
    from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType

    out = {
        "output_degree": ParameterDescriptor(
            name="output_degree",
            type=ParameterType.PARAMETER_INTEGER,
            description=(
                "Bezier degree D of the output matrices in the normalized phase s = (theta - theta_start) / "
                "(theta_end - theta_start) of each stance phase (0: constant matrices, the paper's law); "
                "each matrix parameter then holds D + 1 coefficient matrices; applied at the next impact"
            ),
            additional_constraints=(
                f"integer in [0, {MAX_OUTPUT_DEGREE}]; change it only in one atomic request together with "
                "every matrix parameter (biped-set-gains sends a file with output_degree atomically)"
            ),
            integer_range=[IntegerRange(from_value=0, to_value=MAX_OUTPUT_DEGREE, step=1)],
        )
    }
    for name, (lo, hi), unit, what in (
        ("k0", K0_BOUNDS, "1/s^2", "stiffness"),
        ("k1", K1_BOUNDS, "1/s", "damping"),
    ):
        out[name] = ParameterDescriptor(
            name=name,
            type=ParameterType.PARAMETER_DOUBLE,
            description=f"{what} of the output dynamics ddy + k1 dy + k0 y = 0, {unit}; applied at the next impact",
            additional_constraints=f"finite, in [{lo:g}, {hi:g}] {unit}",
            floating_point_range=[FloatingPointRange(from_value=float(lo), to_value=float(hi), step=0.0)],
        )
    lo, hi = IMPACT_CORRECTION_BOUNDS
    out["impact_correction"] = ParameterDescriptor(
        name="impact_correction",
        type=ParameterType.PARAMETER_DOUBLE,
        description=("post-impact output correction: the output error at the start of a step is blended out over this "
                     "fraction of the step's theta range (0: the paper's law, the error fed back at once); applied at the next impact"),
        additional_constraints=f"finite, in [{lo:g}, {hi:g}]; 0 (off) or at least {MIN_IMPACT_CORRECTION:g}",
        floating_point_range=[FloatingPointRange(from_value=float(lo), to_value=float(hi), step=0.0)],
    )
    for stance in ("right_stance", "left_stance"):
        cols = ", ".join(subsystem.coordinate_names)
        out[f"{stance}.H"] = ParameterDescriptor(
            name=f"{stance}.H",
            type=ParameterType.PARAMETER_DOUBLE_ARRAY,
            description=(
                f"output matrix of the {subsystem.name} controller during {stance.replace('_', ' ')}: "
                f"y = H (q_i - q_d(theta)), rad per rad; applied at the next impact"
            ),
            additional_constraints=(
                f"{subsystem.nu}x{subsystem.nq} row-major ({subsystem.nu * subsystem.nq} values; columns {cols}); "
                f"with output_degree D > 0, D + 1 such matrices one after the other (Bezier coefficients "
                f"j = 0..D); finite, |entry| <= {H_ENTRY_BOUND:g}"
            ),
        )
        if subsystem.name == "prosthesis":
            out[f"{stance}.H_imu"] = ParameterDescriptor(
                name=f"{stance}.H_imu",
                type=ParameterType.PARAMETER_DOUBLE_ARRAY,
                description=(
                    f"IMU output matrix of the prosthesis during {stance.replace('_', ' ')}: weights of the "
                    "thigh-angle error psi - psi_d(theta), rad per rad; applied at the next impact"
                ),
                additional_constraints=(
                    f"{subsystem.nu}x{N_PSI} row-major ({subsystem.nu * N_PSI} values; columns "
                    f"{', '.join(IMU_ANGLE_NAMES)}); with output_degree D > 0, D + 1 such matrices one after "
                    f"the other; finite, |entry| <= {H_ENTRY_BOUND:g}"
                ),
            )
    return out


def describe_changes(old: LocalGains, new: LocalGains) -> str:
    """A one-line account of what differs between two gain sets (for the log)."""
    a, b = old.to_parameters(), new.to_parameters()
    parts = []
    for name in LocalGains.parameter_names(old.subsystem):
        va, vb = np.asarray(a[name], float), np.asarray(b[name], float)
        if np.array_equal(va, vb):
            continue
        if va.ndim == 0:
            parts.append(f"{name} {float(va):g} -> {float(vb):g}")
        elif va.shape != vb.shape:  # a change of output_degree
            parts.append(f"{name} ({va.size} -> {vb.size} values)")
        else:
            parts.append(f"{name} (max |change| {np.abs(vb - va).max():.3g})")
    return ", ".join(parts) if parts else "no change"


class GainParameters:
    """The gain parameters of one controller node and the controller they currently drive.

    Parameters
    ----------
    node : rclpy.node.Node
    subsystem : Subsystem
    defaults : LocalGains
        Values declared when no parameter file overrides them.
    build : callable
        ``build(gains) -> LocalController`` (the node passes :func:`~biped_ros.controller_factory.make_controller`
        with its subsystem and settings bound).
    validate : callable
        ``validate(gains) -> None``, raising :class:`~biped_core.errors.ParameterError`; must have no
        side effects.
    on_applied : callable, optional
        ``on_applied(stamp_ns, description)`` after a staged set was applied at an impact (the node
        reports it on ``/diagnostics``).

    Raises
    ------
    biped_core.errors.ParameterError
        If the initial values (defaults or parameter file) are not a valid gain set.

    Attributes
    ----------
    active : LocalGains
        The gains the running controller uses.
    staged : LocalGains or None
        Accepted, waiting for the next impact.
    controller : LocalController
        The running controller (built from :attr:`active`).
    applied_log : list of (float, LocalGains)
        Sim time (s) and gain set of every application at an impact.
    """

    def __init__(
        self,
        node,
        subsystem: Subsystem,
        *,
        defaults: LocalGains,
        build: Callable[[LocalGains], LocalController],
        validate: Callable[[LocalGains], None],
        on_applied: Callable[[int, str], None] | None = None,
    ):
        from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException

        self._node = node
        self._log = node.get_logger()
        self.subsystem = subsystem
        self._build = build
        self._validate = validate
        self._on_applied = on_applied
        self._checked: tuple | None = None  # (changes, candidate, controller) of the last accepted check
        self.names = LocalGains.parameter_names(subsystem.name)
        descriptors = parameter_descriptors(subsystem)
        values = defaults.to_parameters()
        for name in self.names:
            try:
                node.declare_parameter(name, values[name], descriptors[name])
            except InvalidParameterTypeException as err:
                what = ("output_degree is an integer: write 3, not 3.0" if name == "output_degree" else
                        "gains are doubles: write 1600.0, not 1600, and [1.0, 0.0, ...] for matrices")
                raise ParameterError(f"parameter {name!r} of {node.get_name()} has the wrong type ({err}); {what}") from None
            except InvalidParameterValueException as err:
                raise ParameterError(f"parameter {name!r} of {node.get_name()}: {err}") from None
        initial = {name: node.get_parameter(name).value for name in self.names}
        self.active = LocalGains.from_parameters(subsystem.name, initial)
        self._validate(self.active)
        self.controller = self._build(self.active)
        self.staged: LocalGains | None = None
        self._staged_controller: LocalController | None = None
        self._last_stance = None
        self.applied_log: list[tuple[float, LocalGains]] = []
        node.add_on_set_parameters_callback(self._on_set)
        node.add_post_set_parameters_callback(self._post_set)

    # --- set protocol -----------------------------------------------------------------------------

    def _changes(self, params) -> dict:
        return {p.name: p.value for p in params if p.name in self.names}

    def _candidate(self, changes: dict) -> LocalGains:
        base = self.staged if self.staged is not None else self.active
        return base.with_changes(**changes)

    def _on_set(self, params):
        """Validate a set request and build its controller; no side effects, never raises."""
        from rcl_interfaces.msg import SetParametersResult
        from rclpy.parameter import Parameter

        gain_params = [p for p in params if p.name in self.names]
        if not gain_params:
            return SetParametersResult(successful=True)
        unset = [p.name for p in gain_params if p.type_ == Parameter.Type.NOT_SET]
        if unset:
            return SetParametersResult(successful=False, reason=f"gain parameters cannot be undeclared: {sorted(unset)}")
        changes = self._changes(gain_params)
        try:
            candidate = self._candidate(changes)
            self._validate(candidate)
            controller = self._build(candidate)
        except ParameterError as err:
            reason = str(err)
            base = self.staged if self.staged is not None else self.active
            if "output_degree" in changes and changes["output_degree"] != base.output_degree:
                reason += ("; a change of output_degree must come with every matrix parameter of the new degree "
                           "in one atomic request (set_parameters_atomically, or biped-set-gains NODE FILE)")
        except Exception as err:  # noqa: BLE001 - a failing check must reject the set, not crash the node
            reason = f"{type(err).__name__}: {err}"
        else:
            self._checked = (changes, candidate, controller)
            return SetParametersResult(successful=True)
        self._log.warning(f"rejected {sorted(changes)}: {reason}")
        return SetParametersResult(successful=False, reason=reason)

    def _post_set(self, params) -> None:
        """Stage an accepted change (the running controller is untouched)."""
        changes = self._changes(params)
        if not changes:
            return
        checked, self._checked = self._checked, None
        if checked is not None and _same_changes(checked[0], changes):
            candidate, controller = checked[1], checked[2]
        else:  # not the request that was checked last (cannot happen with one executor): check again
            try:
                candidate = self._candidate(changes)
                self._validate(candidate)
                controller = self._build(candidate)
            except Exception as err:  # noqa: BLE001
                self._log.error(f"accepted {sorted(changes)} could not be staged: {err}; keeping the current gains")
                return
        self._staged_controller = controller
        self.staged = candidate
        self._log.info(
            f"staged {describe_changes(self.active, candidate)}; it takes effect at the next impact"
        )

    # --- per tick ---------------------------------------------------------------------------------

    def controller_for(self, phase: PhaseMeasurement, stamp_ns: int) -> LocalController:
        """The controller to use for this tick; swaps in the staged set when the stance has just changed."""
        stance = phase.stance
        if self._last_stance is not None and stance != self._last_stance and self.staged is not None:
            old = self.active
            self.active, self.controller = self.staged, self._staged_controller
            self.staged, self._staged_controller = None, None
            self.applied_log.append((seconds(stamp_ns), self.active))
            what = describe_changes(old, self.active)
            self._log.info(
                f"applied at the impact t = {seconds(stamp_ns):.4f} s "
                f"({self._last_stance.name.lower()} -> {stance.name.lower()} stance): {what}"
            )
            if self._on_applied is not None:
                self._on_applied(stamp_ns, what)
        self._last_stance = stance
        return self.controller


def _same_changes(a: dict, b: dict) -> bool:
    """Whether two change dicts come from the same request (rclpy passes the same Parameter objects
    to the on-set and the post-set callbacks, so their values are the same objects)."""
    return a.keys() == b.keys() and all(a[k] is b[k] for k in a)
