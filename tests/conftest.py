"""Shared fixtures: one model per session (building it is cheap, but there is no reason to repeat it)."""

import os

import numpy as np
import pytest

from biped_core.model import build_model

#: ``./ros2_ws/test.sh --all`` sets this: the long property-based runs use their full example counts.
THOROUGH = os.environ.get("BIPED_TEST_PROFILE") == "all"


def fuzz_examples(thorough: int, fast: int) -> int:
    """Hypothesis example count: ``thorough`` under ``test.sh --all`` (CI), ``fast`` in the default run."""
    return thorough if THOROUGH else fast


@pytest.fixture(scope="session")
def model():
    return build_model()


@pytest.fixture()
def ws(model):
    return model.create_workspace()


@pytest.fixture()
def rng():
    return np.random.default_rng(12345)


@pytest.fixture(scope="session")
def gait():
    from biped_core.gait import Gait

    return Gait.load()


@pytest.fixture(scope="session")
def decoupling(model, gait):
    from biped_core.controllers import orbit_decoupling

    return orbit_decoupling(model, gait)


@pytest.fixture(scope="session")
def orbit_lin(model, gait):
    from biped_core.poincare import linearize_orbit

    return linearize_orbit(model, gait)


def _uses_module_fixture(item) -> bool:
    info = getattr(item, "_fixtureinfo", None)
    return bool(info) and any(defs and defs[-1].scope == "module" for defs in info.name2fixturedefs.values())


def pytest_collection_modifyitems(config, items):
    """Order and group the tests for the parallel run of ``./ros2_ws/test.sh`` (pytest-xdist, ``--dist loadgroup``).

    - The tests of a module that share a module-scoped fixture (a recorded run, a launched graph, a
      linearization) stay on one worker, so that fixture is built once and not once per worker.
    - The tests that start ROS processes (marker ``ros``, the long ones) come first and the many short
      ones last, so both workers run out of work at about the same time. The order within each kind is
      the collection order; no test depends on another's side effects.
    """
    for item in items:
        if _uses_module_fixture(item):
            item.add_marker(pytest.mark.xdist_group(item.nodeid.split("::")[0]))
    items.sort(key=lambda it: 0 if it.get_closest_marker("ros") else 1)
