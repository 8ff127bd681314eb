"""The tuner node ``bmi_tuner``: gets tuned gains and sets them on both controllers through their parameter services.

A thin rclpy shell (package :mod:`bmi_tuner_node`; :mod:`bmi_tuner` stays ROS-free); the gains come from
:mod:`bmi_tuner.source`:

* ``source: cache`` (default) -- the parameter YAML ``gains_file`` written by ``bmi-tune``
  (default ``ros2_ws/config/tuned.yaml``: the paper's BMI plus the transient refinement);
* ``source: tune`` -- the paper's iterative BMI from xi0 on ``gait_file``, run at start-up
  (:func:`bmi_tuner.source.tune_now`; minutes), with the transient refinement when ``tune.refine``.

Then it waits for the parameter services of every node in ``targets`` (the two controllers), reads
their gains, and sets the gain parameters that differ from the tuned ones in one
``set_parameters_atomically`` request per controller (all or nothing: a controller validates the set
as a whole, stages it, and applies it at the next impact; see :mod:`biped_ros.gain_parameters`). It
logs, per controller, what changes and the accept/reject result with the controller's reason.

When to push (``tune_after_steps``):

* ``0`` -- as soon as the controllers' services are found (set gains on a running graph);
* ``N >= 1`` -- so that the tuned gains are in effect from step N+1 on: the node subscribes to
  ``/gait/phase`` (its only subscription, :data:`biped_core.layout.TUNER_SUBSCRIPTIONS`; it only reads
  the stance) once the services are found, and pushes as soon as step N has begun (N-1 stance changes
  seen); the controllers apply the gains at the impact that ends step N. A simulator started with
  ``wait_for_subscribers: ['bmi_tuner:/gait/phase']`` does not publish tick 0 before that subscription
  exists, so no step is missed.

After the push it stops listening, writes what it did to ``result_file`` (JSON) when set, and exits
(``exit_after_push``, default true) or keeps running until SIGINT/SIGTERM (under ``biped-run``, which
treats a node that exits early as a failure).

Exit codes: 0 every controller accepted the gains; 1 a controller rejected them; 2 bad parameters or
gains that do not load (or a tuning that failed); 3 a controller's parameter services were not found
within ``service_timeout``.
"""

from __future__ import annotations

import json
import sys
import time

import rclpy
from rclpy.node import Node
from rclpy.parameter import Parameter, parameter_value_to_python

from biped_ros.read_only_parameters import declare_read_only
from biped_core.errors import ParameterError
from biped_core.gains import DEFAULT_K0, DEFAULT_K1, LocalGains
from biped_ros.conversions import MessageError, phase_from_msg
from biped_ros.gain_parameters import describe_changes
from biped_ros.set_gains import SetGainsError, set_parameters
from biped_ros.spin import EXIT_BAD_PARAMETERS, EXIT_OK, make_executor
from biped_ros.stamps import ns_from_stamp, seconds
from biped_ros.topics import CONTROLLER_NODES, GAIT_PHASE, HUMAN_NODE, TUNER_NODE, TUNER_TOPICS, create_subscription

from bmi_tuner.biped import DEFAULT_MAX_ITER
from bmi_tuner.source import DEFAULT_TUNED_FILE, SOURCES, TuningFailed, load_cached, tune_now

EXIT_REJECTED = 1
EXIT_NOT_FOUND = 3
assert TUNER_TOPICS == (GAIT_PHASE,), "layout: the tuner listens to /gait/phase only"


class ServicesNotFound(RuntimeError):
    """A target's parameter services did not appear in time; the message names it."""



def _subsystem_of(target: str) -> str:
    return "human" if target.strip("/") == HUMAN_NODE else "prosthesis"


class BmiTunerNode(Node):
    """The tuner (see the module docstring). Parameters (all read-only):

    ``source`` (``cache`` | ``tune``), ``gains_file`` (path; empty: ``ros2_ws/config/tuned.yaml``),
    ``gait_file`` (path; empty: the shipped gait; ``tune`` only), ``tune_after_steps`` (int >= 0, 0),
    ``targets`` (string array, the two controllers), ``service_timeout`` (s, 30), ``call_timeout``
    (s per service call, 5), ``result_file`` (path, empty: none), ``exit_after_push`` (bool, true),
    ``tune.k0`` (1/s^2, 900), ``tune.k1`` (1/s, 60), ``tune.max_iter`` (40), ``tune.target`` (0.5),
    ``tune.refine`` (bool, true), ``tune.refine_time`` (s, 400).

    Raises
    ------
    biped_core.errors.ParameterError
        For a parameter out of range, or gains that do not load.
    bmi_tuner.source.TuningFailed
        When ``source`` is ``tune`` and the BMI does not reach its target.
    """

    def __init__(self, **node_kwargs):
        super().__init__(TUNER_NODE, **node_kwargs)
        p = self._declare_parameters()
        if p["source"] not in SOURCES:
            raise ParameterError(f"source must be one of {SOURCES}, got {p['source']!r}")
        self.tune_after_steps = int(p["tune_after_steps"])
        if self.tune_after_steps < 0:
            raise ParameterError(f"tune_after_steps must be >= 0 (0: push at once), got {self.tune_after_steps}")
        self.targets = [t.strip("/") for t in (p["targets"] or []) if t.strip("/")]
        if not self.targets or any(t not in CONTROLLER_NODES for t in self.targets):
            raise ParameterError(f"targets must be controller nodes among {list(CONTROLLER_NODES)}, got {p['targets']!r}")
        for name in ("service_timeout", "call_timeout"):
            if not p[name] > 0:
                raise ParameterError(f"{name} must be > 0 s, got {p[name]!r}")
        self.service_timeout = float(p["service_timeout"])
        self.call_timeout = float(p["call_timeout"])
        self.result_file = p["result_file"]
        self.exit_after_push = bool(p["exit_after_push"])
        log = self.get_logger()
        if p["source"] == "cache":
            self.tuned = load_cached(p["gains_file"] or None)
        else:
            log.info(f"tuning now: the paper's iterative BMI from xi0 on {p['gait_file'] or 'the shipped gait'} (minutes)")
            self.tuned = tune_now(
                p["gait_file"] or None, subject_file=p["subject_file"] or None, k0=p["tune.k0"], k1=p["tune.k1"], max_iter=int(p["tune.max_iter"]),
                target=p["tune.target"], refine=bool(p["tune.refine"]), refine_time=p["tune.refine_time"],
                progress=lambda line: log.info(line),
            )  # fmt: skip
        log.info(f"tuned gains ({self.tuned.source}, {self.tuned.seconds:.1f} s): {self.tuned.description}")
        self.steps_started = 0  # steps seen on /gait/phase (1 with the first message, +1 per stance change)
        self.last_stamp_ns: int | None = None
        self._last_stance = None
        self._phase_sub = None
        self._param_clients: dict = {}
        self.result: dict = {
            "node": TUNER_NODE,
            "source": self.tuned.source,
            "description": self.tuned.description,
            "rho": self.tuned.rho,
            "tune_after_steps": self.tune_after_steps,
            "pushed": False,
            "pushed_in_step": None,
            "pushed_at": None,
            "targets": {},
        }

    def _declare_parameters(self) -> dict:
        specs = [
            ("source", "cache", "where the gains come from: cache (gains_file, written by bmi-tune) or tune (run the BMI now)"),
            ("gains_file", "", f"parameter YAML of the tuned gains (source cache; empty: {DEFAULT_TUNED_FILE})"),
            ("gait_file", "", "gait to tune on (source tune; empty: the shipped gait)"),
            ("subject_file", "", "subject/device YAML the gait was designed for (source tune; empty: today's subject)"),
            ("tune_after_steps", 0, "0: push as soon as the controllers are found; N >= 1: the tuned gains take effect at the impact that ends step N"),
            ("targets", list(CONTROLLER_NODES), "controller nodes to set the gains on"),
            ("service_timeout", 30.0, "s to wait for the controllers' parameter services"),
            ("call_timeout", 5.0, "s to wait for each parameter service call"),
            ("result_file", "", "write what was pushed and the accept/reject results as JSON here (empty: do not)"),
            ("exit_after_push", True, "exit after the push (false: keep running until SIGINT/SIGTERM)"),
            ("tune.k0", DEFAULT_K0, "source tune: k0 of the output dynamics, 1/s^2 (not tuned)"),
            ("tune.k1", DEFAULT_K1, "source tune: k1 of the output dynamics, 1/s (not tuned)"),
            ("tune.max_iter", DEFAULT_MAX_ITER, "source tune: outer iterations of the BMI algorithm (at most)"),
            ("tune.target", 0.5, "source tune: stop when rho(A) < target"),
            ("tune.refine", True, "source tune: run the transient refinement after the BMI (an extension beyond the paper)"),
            ("tune.refine_time", 400.0, "source tune: time budget of the refinement, s"),
        ]
        return declare_read_only(self, specs)

    # --- steps ----------------------------------------------------------------------------------------

    def _on_phase(self, msg) -> None:
        try:
            stance = phase_from_msg(msg).stance
        except MessageError as err:
            self.get_logger().warning(f"ignored a {GAIT_PHASE.name} message: {err}", throttle_duration_sec=1.0)
            return
        self.last_stamp_ns = ns_from_stamp(msg.header.stamp)
        if self._last_stance is None or stance != self._last_stance:
            self.steps_started += 1
        self._last_stance = stance

    # --- the push -------------------------------------------------------------------------------------

    def _current_gains(self, target: str, executor) -> LocalGains | None:
        """The gains ``target`` reports now (None when they cannot be read)."""
        sub = _subsystem_of(target)
        names = list(LocalGains.parameter_names(sub))
        try:
            future = self._param_clients[target].get_parameters(names)
            executor.spin_until_future_complete(future, timeout_sec=self.call_timeout)
            values = future.result().values if future.done() and future.result() is not None else None
            if values is None or len(values) != len(names):
                return None
            return LocalGains.from_parameters(sub, {n: parameter_value_to_python(v) for n, v in zip(names, values)})
        except Exception:  # noqa: BLE001 - only for the log line
            return None

    def push(self, executor) -> dict:
        """Set the tuned gains on every target (atomically per target); return ``{target: result}``."""
        out = {}
        log = self.get_logger()
        where = f" in step {self.steps_started} (t = {seconds(self.last_stamp_ns):.4f} s)" if self.last_stamp_ns is not None else ""
        for target in self.targets:
            gains = self.tuned.for_node(_subsystem_of(target))
            current = self._current_gains(target, executor)
            changes = describe_changes(current, gains) if current is not None else "(current gains unknown)"
            values = gains.to_parameters()
            if current is not None:  # only what differs (the bag's parameter history then shows real changes)
                now = current.to_parameters()
                values = {name: v for name, v in values.items() if v != now[name]}
            msgs = {name: Parameter(name, value=v).to_parameter_msg() for name, v in values.items()}
            if not msgs:
                log.info(f"{target} already runs the tuned gains{where}: nothing to push")
                out[target] = {"accepted": True, "reason": "", "changes": changes}
                continue
            log.info(f"pushing {len(msgs)} gain parameters to {target}{where}: {changes}")
            try:
                results = set_parameters(self, target, msgs, atomic=True, timeout=self.call_timeout, executor=executor)
                accepted = all(r.accepted for r in results)
                reason = "" if accepted else (results[0].reason or "(no reason given)")
            except SetGainsError as err:
                accepted, reason = False, str(err)
            out[target] = {"accepted": accepted, "reason": reason, "changes": changes}
            if accepted:
                log.info(f"{target} accepted the tuned gains (staged; applied at its next impact)")
            else:
                log.error(f"{target} rejected the tuned gains: {reason}")
        self.result.update(
            pushed=True,
            pushed_in_step=self.steps_started if self.last_stamp_ns is not None else None,
            pushed_at=seconds(self.last_stamp_ns) if self.last_stamp_ns is not None else None,
            targets=out,
        )
        return out

    def run(self, executor) -> dict:
        """Wait for the targets, then (``tune_after_steps``) for step N, push; return :attr:`result`.

        Raises
        ------
        ServicesNotFound
        """
        from rclpy.parameter_client import AsyncParameterClient

        def spin_once(timeout):
            executor.spin_once(timeout_sec=timeout)
            if not rclpy.ok(context=self.context):
                raise KeyboardInterrupt

        self._param_clients = clients = {t: AsyncParameterClient(self, t) for t in self.targets}
        deadline = time.monotonic() + self.service_timeout
        while not all(c.services_are_ready() for c in clients.values()):
            if time.monotonic() > deadline:
                missing = sorted(t for t, c in clients.items() if not c.services_are_ready())
                raise ServicesNotFound(f"no parameter services of {', '.join(missing)} within {self.service_timeout:g} s")
            spin_once(0.05)
        if self.tune_after_steps >= 1:
            self._phase_sub = create_subscription(self, GAIT_PHASE, self._on_phase)
            self.get_logger().info(
                f"controllers found; listening to {GAIT_PHASE.name}: the tuned gains are pushed once step "
                f"{self.tune_after_steps} has begun and take effect at the impact that ends it"
            )
            while self.steps_started < self.tune_after_steps:
                spin_once(0.05)
            self.destroy_subscription(self._phase_sub)
            self._phase_sub = None
        self.push(executor)
        self.write_result()
        return self.result

    def write_result(self) -> None:
        if self.result_file:
            with open(self.result_file, "w") as fh:
                json.dump(self.result, fh, indent=1)


def main(args=None) -> int:
    """Entry point of ``biped-tuner`` / ``python -m bmi_tuner_node.node``."""
    from rclpy.executors import ExternalShutdownException

    from biped_ros.spin import spin_until_shutdown

    rclpy.init(args=args)
    node = None
    code = EXIT_OK
    try:
        node = BmiTunerNode()
        executor = make_executor()
        executor.add_node(node)
        result = node.run(executor)
        code = EXIT_OK if all(r["accepted"] for r in result["targets"].values()) else EXIT_REJECTED
        if not node.exit_after_push:
            spin_until_shutdown(executor)
    except (ValueError, TuningFailed, OSError) as err:  # ParameterError, GaitFileError, an unreadable file
        print(f"{TUNER_NODE}: error: {err}", file=sys.stderr)
        code = EXIT_BAD_PARAMETERS
    except ServicesNotFound as err:
        print(f"{TUNER_NODE}: {err}", file=sys.stderr)
        code = EXIT_NOT_FOUND
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            if not node.result["pushed"]:
                node.write_result()
            node.destroy_node()
        rclpy.try_shutdown()
    return code


def console_main() -> None:
    sys.exit(main())


if __name__ == "__main__":
    console_main()
