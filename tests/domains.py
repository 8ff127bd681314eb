"""ROS domains for the tests: each test process draws from its own share, so parallel workers never meet.

``./ros2_ws/test.sh`` runs the suite on pytest-xdist workers (``gw0``, ``gw1``, ...), each a process of its
own running tests one after another. Two tests that run at the same time on different workers must never
share a ROS domain (their graphs would hear each other: a second simulator, foreign commands), and a test
should not reuse a domain a moment after another test of the same worker left it (a process that is
still shutting down would be heard). So the valid ids are dealt out by worker (id mod worker count) and
each worker walks through its share in a shuffled cycle.
"""

from __future__ import annotations

import itertools
import os
import random

#: Domain ids the tests use (Fast DDS on Linux accepts 0..101; 0..9 are left to people's own runs).
DOMAIN_RANGE = (10, 101)


def _worker() -> tuple[int, int]:
    """(index, count) of this pytest-xdist worker; (0, 1) without xdist."""
    name = os.environ.get("PYTEST_XDIST_WORKER", "")
    count = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1") or 1)
    index = int(name[2:]) if name.startswith("gw") and name[2:].isdigit() else 0
    return index, max(count, 1)


def share(index: int, count: int) -> list[int]:
    """The domains of worker ``index`` of ``count``, in a random order (another suite on the machine most
    likely starts elsewhere)."""
    ids = [d for d in range(DOMAIN_RANGE[0], DOMAIN_RANGE[1] + 1) if d % count == index % count]
    random.SystemRandom().shuffle(ids)
    return ids


_cycle = itertools.cycle(share(*_worker()))


def fresh_domain() -> int:
    """A ROS domain no other worker uses and this worker has not used for the longest time."""
    return next(_cycle)
