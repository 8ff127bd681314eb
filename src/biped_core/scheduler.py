"""The simulator's tick scheduler, without ROS: when a tick runs and with which commands.

A :class:`TickScheduler` drives the closed loop through three callbacks the node binds to its topics:
``publish(tick)`` (sense and publish tick k), ``step(commands) -> status`` (hold the commands over one
period; a non-empty status such as ``"completed"`` or ``"fell"`` ends the run) and ``spin_once(timeout)``
(deliver what arrived, e.g. commands, through :meth:`TickScheduler.on_command`). Time comes from the
injected ``clock`` (wall seconds), so every policy below is testable with a fake clock and fake
controllers.

Policies
--------
``lockstep``
    publish tick k; a command stamped k ns (``k * period_ns``) from each subsystem completes the tick:
    it is integrated at once (inside ``on_command``) and tick k+1 is published. Other stamps (a
    duplicate, a straggler) are ignored. No complete tick for ``lockstep_timeout`` s raises
    :class:`LockstepTimeout` naming the silent nodes.
``realtime``
    the start handshake (publish tick 0, wait for both answers to it, republish every
    :data:`HANDSHAKE_REPUBLISH` s, :class:`StartupTimeout` after ``startup_timeout`` s), then tick k at
    wall time ``start + k * period / real_time_factor`` with the newest command of each subsystem (zero
    torque before the first). A command stamped after the newest tick answers that tick (a controller's
    stale-input command, extrapolated from its wall clock). The age of each applied command (tick time
    minus its stamp, ms of sim time), the ticks without a command and the ticks started more than one
    period late are counted.
"""

from __future__ import annotations

import time
from typing import Callable, Mapping, Sequence

import numpy as np

from .stats import Timings

MODES = ("lockstep", "realtime")
#: Realtime handshake: republish tick 0 after this many wall seconds without both answers.
HANDSHAKE_REPUBLISH = 0.2
#: Lockstep: wall seconds between two checks of the timeout while waiting for commands.
LOCKSTEP_POLL = 0.05
#: Realtime mode: at most this many pending callbacks are processed between two ticks.
MAX_DRAIN = 8


class StartupTimeout(RuntimeError):
    """The controllers (or a node the run waits for) did not appear, or did not answer tick 0, in time."""


class LockstepTimeout(RuntimeError):
    """A controller did not answer a lockstep tick in time; the message names it."""


class TickScheduler:
    """Lockstep or realtime ticks of the closed loop (see the module docstring).

    Parameters
    ----------
    mode : str
        ``"lockstep"`` or ``"realtime"``.
    period_ns : int
        Control period, ns (tick k is stamped ``k * period_ns``).
    nu : mapping
        ``{subsystem name: number of torques}`` of the commands (zero torque of that size when missing).
    publish, step : callables
        ``publish(tick)``; ``step({subsystem: (nu,) torques}) -> status`` ('' to go on).
    node_of : mapping
        ``{subsystem name: node name}`` and ``topic_of`` ``{subsystem name: command topic}``, for messages.
    lockstep_timeout, startup_timeout : float
        Wall s.
    real_time_factor : float
        Realtime pacing, sim s per wall s.
    clock : callable
        Wall clock, s (default ``time.monotonic``).
    present : callable
        ``present() -> set of node names`` in the graph (for the timeout message; default: unknown).

    Attributes
    ----------
    tick : int
        The tick published last (the one awaiting commands).
    status : str
        '' while running, else what ``step`` returned.
    tick_compute : Timings
        Wall s of each tick's ``step`` + ``publish``.
    command_age : dict
        Realtime: ``{subsystem: Timings of ms}``.
    without_command : dict
        Realtime: ``{subsystem: ticks run on zero torque}``.
    late_ticks : int
        Realtime: ticks started more than one period after their deadline.
    """

    def __init__(
        self,
        mode: str,
        period_ns: int,
        nu: Mapping[str, int],
        publish: Callable[[int], None],
        step: Callable[[dict], str],
        *,
        node_of: Mapping[str, str],
        topic_of: Mapping[str, str],
        lockstep_timeout: float = 5.0,
        startup_timeout: float = 60.0,
        real_time_factor: float = 1.0,
        clock: Callable[[], float] = time.monotonic,
        present: Callable[[], set] = lambda: set(),
    ):
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        self.mode = mode
        self.period_ns = int(period_ns)
        self._nu = dict(nu)
        self._publish, self._step = publish, step
        self._node_of, self._topic_of = dict(node_of), dict(topic_of)
        self.lockstep_timeout = float(lockstep_timeout)
        self.startup_timeout = float(startup_timeout)
        self.real_time_factor = float(real_time_factor)
        self._clock = clock
        self._present = present
        self.tick = 0
        self.status = ""
        self.commands: dict[str, tuple[int, np.ndarray] | None] = {s: None for s in self._nu}
        self.tick_compute = Timings()
        self.command_age = {s: Timings() for s in self._nu}
        self.without_command = {s: 0 for s in self._nu}
        self.late_ticks = 0
        self.received = 0
        self.future_stamped = 0
        self._published_at = 0.0

    @property
    def tick_ns(self) -> int:
        return self.tick * self.period_ns

    # --- commands ---------------------------------------------------------------------------------

    def on_command(self, subsystem: str, stamp_ns: int, u: np.ndarray) -> bool:
        """A valid command of ``subsystem`` stamped ``stamp_ns``. Lockstep: runs the tick when it is
        complete. Returns False when a realtime command stamped after the newest tick was taken as its
        answer (the caller may warn), True otherwise."""
        self.received += 1
        tick_ns = self.tick_ns
        if self.mode == "lockstep":
            if stamp_ns != tick_ns or self.status:
                return True  # a duplicate or a straggler
            self.commands[subsystem] = (stamp_ns, u)
            if all(c is not None for c in self.commands.values()):
                self._lockstep_step()
            return True
        ok = True
        if stamp_ns > tick_ns:
            # No later tick was published, so this answers none: a controller's stale-input command,
            # stamped by extrapolating its wall clock while the simulator runs slower than real time. It
            # is still the controller's current command: the answer to the newest tick, so that it
            # cannot shadow the answers to the ticks that follow.
            self.future_stamped += 1
            stamp_ns, ok = tick_ns, False
        latest = self.commands[subsystem]
        if latest is None or stamp_ns > latest[0]:
            self.commands[subsystem] = (stamp_ns, u)
        return ok

    # --- ticks ------------------------------------------------------------------------------------

    def _publish_tick(self) -> None:
        self._publish(self.tick)
        self._published_at = self._clock()

    def _advance(self, torques: dict) -> None:
        self.status = self._step(torques) or ""
        self.tick += 1

    def _lockstep_step(self) -> None:
        t0 = self._clock()
        torques = {s: c[1] for s, c in self.commands.items()}
        self.commands = {s: None for s in self.commands}
        self._advance(torques)
        if not self.status:
            self._publish_tick()
        self.tick_compute.add(self._clock() - t0)

    def _realtime_tick(self, publish: bool) -> None:
        t0 = self._clock()
        if publish:
            self._publish_tick()
        tick_ns = self.tick_ns
        torques = {}
        for s, nu in self._nu.items():
            latest = self.commands[s]
            if latest is None:
                self.without_command[s] += 1
                torques[s] = np.zeros(nu)
            else:
                self.command_age[s].add((tick_ns - latest[0]) / 1e6)
                torques[s] = latest[1]
        self._advance(torques)
        self.tick_compute.add(self._clock() - t0)

    def silent_message(self) -> str:
        """Why the lockstep run stopped: who did not answer which tick, and whether it is still there."""
        t = self.tick_ns / 1e9
        present = self._present()
        parts = []
        for s, c in self.commands.items():
            if c is None:
                who = self._node_of[s]
                where = "still in the graph" if who in present else "no longer in the graph"
                parts.append(f"{who} is silent: no {self._topic_of[s]} stamped t = {t:.4f} s (tick {self.tick}), {where}")
        msg = f"lockstep timeout after {self.lockstep_timeout:g} s: " + "; ".join(parts)
        answered = [self._node_of[s] for s, c in self.commands.items() if c is not None]
        if answered:
            msg += f" ({', '.join(answered)} answered)"
        return msg

    # --- the run ----------------------------------------------------------------------------------

    def run(self, spin_once: Callable[[float], None]) -> str:
        """Tick until ``step`` returns a status; return it.

        Raises
        ------
        LockstepTimeout, StartupTimeout
            Naming the silent controllers.
        """
        if self.mode == "lockstep":
            self._publish_tick()
            while not self.status:
                spin_once(LOCKSTEP_POLL)
                if not self.status and self._clock() - self._published_at > self.lockstep_timeout:
                    self.status = "timeout"
                    raise LockstepTimeout(self.silent_message())
            return self.status
        self.handshake(spin_once)
        start = self._clock()
        wall_period = self.period_ns / 1e9 / self.real_time_factor
        first = True
        while not self.status:
            deadline = start + self.tick * wall_period
            now = self._clock()
            if now < deadline:
                spin_once(deadline - now)
                continue
            if now - deadline > wall_period:
                self.late_ticks += 1
            self._realtime_tick(publish=not first)  # tick 0 went out in the handshake
            first = False
            self._drain(spin_once)
        return self.status

    def handshake(self, spin_once: Callable[[float], None]) -> None:
        """Realtime, before the clock starts: publish tick 0 and wait for both answers to it.

        Matching is seen from the simulator's side only (its writers see the readers), but a reader
        accepts samples only from writers *it* has matched, which over a lossy link can take seconds
        longer. A command answering tick 0 proves both directions, so no tick runs on the zero torque
        of a missing command. Tick 0 is republished every :data:`HANDSHAKE_REPUBLISH` s (it may be lost
        best effort, and it keeps the controllers' inputs from going stale while we wait).

        Raises
        ------
        StartupTimeout
            If a controller does not answer within ``startup_timeout`` (naming it).
        """
        self._publish_tick()
        t_pub = self._clock()
        deadline = t_pub + self.startup_timeout
        while any(c is None for c in self.commands.values()):
            now = self._clock()
            if now > deadline:
                silent = [self._node_of[s] for s, c in self.commands.items() if c is None]
                raise StartupTimeout(
                    f"realtime start: no command for tick 0 from {', '.join(silent)} within {self.startup_timeout:g} s "
                    "(the graph was matched; is its link dropping everything?)"
                )
            if now - t_pub > HANDSHAKE_REPUBLISH:
                self._publish_tick()
                t_pub = now
            spin_once(0.01)

    def _drain(self, spin_once: Callable[[float], None]) -> None:
        """Process the commands that arrived during a tick, without waiting (a tick that overruns its
        period would otherwise never give the commands a turn)."""
        for _ in range(MAX_DRAIN):
            before = self.received
            spin_once(0.0)
            if self.received == before:
                break


def summary_fields(s: TickScheduler) -> dict:
    """The scheduler's part of the run summary (realtime figures empty in lockstep)."""
    realtime = s.mode == "realtime"
    return {
        "ticks": int(s.tick),
        "tick_compute": s.tick_compute.summary(),
        "command_age_ms": {k: v.summary() for k, v in s.command_age.items()} if realtime else {},
        "ticks_without_command": dict(s.without_command) if realtime else {},
        "late_ticks": s.late_ticks,
    }


__all__: Sequence[str] = ("MODES", "TickScheduler", "StartupTimeout", "LockstepTimeout", "summary_fields")
