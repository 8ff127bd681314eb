"""A process group for node processes: start, watch, stop -- with no orphans.

Each child runs in its own session (its own process group), so a signal meant for it reaches its
whole tree and a Ctrl-C in the terminal reaches only the launcher, which then stops the children in
order. Each child also asks the kernel to send it SIGTERM if the launcher dies
(``PR_SET_PDEATHSIG``), so not even a SIGKILL of the launcher leaves orphans behind.

Stopping a child: SIGINT to its group (rclpy shuts down cleanly on it), then SIGTERM after
``grace`` s, then SIGKILL.

A child can be started in a named network namespace (``start(..., netns="NS")``: ``ip netns exec NS
argv``, e.g. the prosthesis controller on its own "host"); ``ip netns exec`` execs the command in
place, so the child's pid, process group and parent-death signal are the same as without it.
"""

from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import time
from dataclasses import dataclass, field

_PR_SET_PDEATHSIG = 1
#: Where ``ip netns add NAME`` puts a named network namespace.
NETNS_DIR = "/run/netns"


def netns_argv(netns: str | None, argv: list) -> list:
    """``argv`` run inside the named network namespace ``netns`` (unchanged when None).

    Raises
    ------
    ValueError
        If there is no namespace of that name (``ip netns add NAME`` creates one).
    """
    if netns is None:
        return list(argv)
    if not netns or "/" in netns or not os.path.exists(os.path.join(NETNS_DIR, netns)):
        raise ValueError(f"no network namespace {netns!r} (none in {NETNS_DIR}; create it with `ip netns add {netns}`)")
    return ["ip", "netns", "exec", netns, *argv]


def _child_setup(parent_pid: int):
    """Runs in the child between fork and exec (after ``setsid``): die with the parent."""

    def setup():
        try:
            libc = ctypes.CDLL("libc.so.6", use_errno=True)
            libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
        except OSError:  # pragma: no cover - not glibc
            pass
        if os.getppid() != parent_pid:  # the parent died before prctl took effect
            os._exit(1)

    return setup


@dataclass
class Child:
    """One started process.

    Attributes
    ----------
    name : str
        What the launcher calls it in messages (the node name).
    argv : list of str
    process : subprocess.Popen
    log_path : str or None
        Where its stdout and stderr go (None: inherited from the launcher).
    grace : float or None
        Seconds it gets after SIGINT (and after SIGTERM) before the next signal; None: the group's.
    """

    name: str
    argv: list
    process: subprocess.Popen = field(repr=False)
    log_path: str | None = None
    grace: float | None = None

    @property
    def pid(self) -> int:
        return self.process.pid

    @property
    def returncode(self) -> int | None:
        return self.process.poll()


def describe_returncode(code: int) -> str:
    """``'exit code 2'`` or ``'killed by SIGKILL'``."""
    if code is not None and code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit code {code}"


class ProcessGroup:
    """Start node processes, notice the ones that exit, stop them all.

    Parameters
    ----------
    env : dict, optional
        Environment of every child (default: a copy of the launcher's).
    grace : float
        Seconds a child gets after SIGINT (and again after SIGTERM) before the next signal. Default 5.

    Use as a context manager: leaving the block stops every child still running.
    """

    def __init__(self, env: dict | None = None, grace: float = 5.0):
        self.env = dict(os.environ if env is None else env)
        self.grace = float(grace)
        self.children: list[Child] = []
        self._reported: set[int] = set()

    def start(self, name: str, argv: list, *, log_path: str | None = None, grace: float | None = None,
              netns: str | None = None) -> Child:
        """Start ``argv`` as child ``name`` in a new session (``grace``: its own stop grace, s; e.g. a
        recorder that must finish writing; ``netns``: a named network namespace to run it in, see
        :func:`netns_argv`).

        Raises
        ------
        ValueError
            If a child of that name is already running, or the namespace does not exist.
        """
        if any(c.name == name and c.returncode is None for c in self.children):
            raise ValueError(f"a child called {name!r} is already running")
        argv = netns_argv(netns, argv)
        out = open(log_path, "ab") if log_path else None
        try:
            proc = subprocess.Popen(
                list(argv),
                env=self.env,
                stdin=subprocess.DEVNULL,
                stdout=out,
                stderr=subprocess.STDOUT if out else None,
                start_new_session=True,
                preexec_fn=_child_setup(os.getpid()),
            )
        finally:
            if out:
                out.close()
        child = Child(name, list(argv), proc, log_path, grace)
        self.children.append(child)
        return child

    def running(self) -> list[Child]:
        return [c for c in self.children if c.returncode is None]

    def newly_exited(self) -> list[Child]:
        """Children that exited since the last call (each reported once)."""
        out = []
        for c in self.children:
            if c.returncode is not None and c.pid not in self._reported:
                self._reported.add(c.pid)
                out.append(c)
        return out

    def _signal(self, child: Child, sig: int) -> None:
        try:
            os.killpg(child.pid, sig)  # the child's session leader pid is its group id
        except ProcessLookupError:
            pass

    def _grace(self, child: Child) -> float:
        return self.grace if child.grace is None else float(child.grace)

    def stop(self, child: Child) -> int:
        """Stop one child (SIGINT, SIGTERM, SIGKILL to its group, its grace apart); return its code."""
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
            if child.returncode is not None:
                break
            self._signal(child, sig)
            try:
                child.process.wait(timeout=self._grace(child))
            except subprocess.TimeoutExpired:
                continue
        code = child.process.wait()
        self._signal(child, signal.SIGKILL)  # anything the child left in its group
        return code

    def stop_all(self, first: list[str] | None = None) -> dict[str, int]:
        """Stop every running child: SIGINT to all at once, then escalate per child.

        Parameters
        ----------
        first : list of str, optional
            Names stopped (and waited for) before the others -- e.g. the nodes, before a recorder
            that should see their last messages.

        Returns
        -------
        dict
            ``{name: exit code}`` of the children that were running.
        """
        first = first or []
        batches = [
            [c for c in self.running() if c.name in first],
            [c for c in self.running() if c.name not in first],
        ]
        codes = {}
        for batch in batches:
            batch = [c for c in batch if c.returncode is None]
            start = time.monotonic()
            for c in batch:
                self._signal(c, signal.SIGINT)
            for c in batch:
                try:
                    c.process.wait(timeout=max(0.0, start + self._grace(c) - time.monotonic()))
                except subprocess.TimeoutExpired:
                    pass
                codes[c.name] = self.stop(c)
        return codes

    def __enter__(self) -> "ProcessGroup":
        return self

    def __exit__(self, *exc) -> None:
        self.stop_all()
