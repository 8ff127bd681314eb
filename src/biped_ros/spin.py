"""Executor choice and the ``main()`` boilerplate shared by the node processes."""

from __future__ import annotations

import sys
from typing import Callable

from biped_core.errors import ParameterError

#: Wall s a node process waits at exit for its matched readers (a recorder) to acknowledge what it
#: published (:func:`biped_ros.graph.flush_writers`): within the launcher's SIGINT grace (5 s).
EXIT_FLUSH_TIMEOUT = 2.0

#: Exit codes of the node processes.
EXIT_OK = 0
EXIT_ERROR = 1
EXIT_BAD_PARAMETERS = 2


def make_executor(context=None):
    """``rclpy.experimental.EventsExecutor`` when available (about 2x the lockstep rate of the
    SingleThreadedExecutor on this stack), else a ``SingleThreadedExecutor``."""
    try:
        from rclpy.experimental import EventsExecutor

        return EventsExecutor(context=context)
    except ImportError:  # pragma: no cover - older rclpy
        from rclpy.executors import SingleThreadedExecutor

        return SingleThreadedExecutor(context=context)


def spin_for(executor, timeout: float, until=None) -> None:
    """Process callbacks for ``timeout`` wall s, or until the rclpy future ``until`` is done.

    Unlike ``spin_once``, which returns after each callback (the caller's loop then runs once per
    message, and once more per task the EventsExecutor runs after a waitable's callback), this stays
    in the executor: a node whose work happens in its callbacks loops here only to check for its end.
    """
    global _NEVER
    if until is None:
        if _NEVER is None:
            from rclpy.task import Future

            _NEVER = Future()  # never done: spin for the whole timeout
        until = _NEVER
    executor.spin_until_future_complete(until, timeout_sec=timeout)


_NEVER = None


def spin_until_shutdown(executor, context=None, poll: float = 0.1) -> None:
    """Process callbacks until the context shuts down (Ctrl-C, SIGTERM or ``rclpy.shutdown``).

    Loops on ``spin_once``: on this stack ``EventsExecutor.spin()`` neither delivers Python callbacks
    nor returns on SIGINT, while ``spin_once`` does both.
    """
    import rclpy
    from rclpy.executors import ExternalShutdownException

    try:
        while rclpy.ok(context=context):
            executor.spin_once(timeout_sec=poll)
    except ExternalShutdownException:
        pass


def run_node(make_node: Callable, args=None, *, on_exit: Callable | None = None) -> int:
    """Create a node, spin it until SIGINT / SIGTERM / context shutdown, clean up; return an exit code.

    The node process handles SIGINT and SIGTERM itself (rclpy's handlers are off): the spin loop
    stops after the callback in progress, ``on_exit`` runs, the node waits (at most
    :data:`EXIT_FLUSH_TIMEOUT`) until its matched readers acknowledged every sample it published, and is
    destroyed. Its Fast DDS writers send a heartbeat every 0.1 s (:func:`biped_ros.graph.use_prompt_acks`,
    as the simulator's): a sample a loaded reader missed is resent within 0.1 s instead of Fast DDS's 3 s,
    so a recorder stopped soon after the run still gets the controllers' last commands, and in lockstep
    a lost command costs the simulator 0.1 s, not 3 s.

    Parameters
    ----------
    make_node : callable
        ``make_node() -> Node``; a :class:`~biped_core.errors.ParameterError` from it is reported on
        stderr and gives exit code :data:`EXIT_BAD_PARAMETERS`.
    args : list of str, optional
        Command-line arguments for ``rclpy.init`` (default ``sys.argv``).
    on_exit : callable, optional
        ``on_exit(node)``, called after spinning stops, before the node is destroyed (statistics).
    """
    import signal

    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.signals import SignalHandlerOptions

    from .graph import flush_writers, use_prompt_acks

    stop: list[int] = []
    use_prompt_acks()
    previous = {s: signal.signal(s, lambda signum, _frame: stop.append(signum)) for s in (signal.SIGINT, signal.SIGTERM)}
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    node = None
    code = EXIT_OK
    try:
        node = make_node()
        executor = make_executor()
        executor.add_node(node)
        while rclpy.ok() and not stop:
            spin_for(executor, 0.1)
    except ParameterError as err:
        print(f"error: {err}", file=sys.stderr)
        code = EXIT_BAD_PARAMETERS
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            if on_exit is not None:
                on_exit(node)
            if rclpy.ok():
                flush_writers(list(node.publishers), EXIT_FLUSH_TIMEOUT)
            node.destroy_node()
        rclpy.try_shutdown()
        for s, h in previous.items():
            signal.signal(s, h)
    return code
