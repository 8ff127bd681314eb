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
