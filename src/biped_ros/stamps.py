"""Sim-time stamps as integer nanoseconds.

The simulator's tick k is stamped ``k * period_ns`` exactly (integer arithmetic), so a controller's
answer can be matched to the tick it answers by equality of stamps, never by a float tolerance. The
physical time of the hybrid state (``HybridState.t``, a float accumulated by the integrator) is kept
separately and is what the dynamics sees.
"""

from __future__ import annotations

NS_PER_S = 1_000_000_000
#: Upper bound of the realtime simulator's ``real_time_factor`` (sim s per wall s): faster is lockstep's job.
MAX_REAL_TIME_FACTOR = 100.0


def check_real_time_factor(value: float) -> float:
    """``value`` as the sim seconds per wall second of a paced realtime run.

    Raises
    ------
    ValueError
        Unless it is a finite number in (0, :data:`MAX_REAL_TIME_FACTOR`].
    """
    r = float(value)
    if not (r == r and 0.0 < r <= MAX_REAL_TIME_FACTOR):
        raise ValueError(
            f"real time factor must be in (0, {MAX_REAL_TIME_FACTOR:g}] sim s per wall s (1: realtime, 0.25: four times slower), got {value!r}"
        )
    return r


def period_ns(period_s: float) -> int:
    """A control period in whole nanoseconds.

    Raises
    ------
    ValueError
        If ``period_s`` is not positive or is not a whole number of nanoseconds (to 1e-3 ns).
    """
    if not period_s > 0:
        raise ValueError(f"control period must be > 0 s, got {period_s!r}")
    ns = round(period_s * NS_PER_S)
    if abs(ns - period_s * NS_PER_S) > 1e-3:
        raise ValueError(f"control period {period_s!r} s is not a whole number of nanoseconds")
    return int(ns)


def stamp_from_ns(ns: int):
    """A ``builtin_interfaces/Time`` for ``ns`` nanoseconds (``ns >= 0``)."""
    from builtin_interfaces.msg import Time

    if ns < 0:
        raise ValueError(f"a stamp must be >= 0 ns, got {ns}")
    sec, nanosec = divmod(int(ns), NS_PER_S)
    return Time(sec=sec, nanosec=nanosec)


def ns_from_stamp(stamp) -> int:
    """Integer nanoseconds of a ``builtin_interfaces/Time``."""
    return int(stamp.sec) * NS_PER_S + int(stamp.nanosec)


def seconds(ns: int) -> float:
    """Nanoseconds as float seconds (for logs and summaries only)."""
    return ns / NS_PER_S


def clock_msg(ns: int):
    """A ``rosgraph_msgs/Clock`` at ``ns`` nanoseconds of sim time."""
    from rosgraph_msgs.msg import Clock

    return Clock(clock=stamp_from_ns(ns))
