"""Random decentralized static-output-feedback problems with a planted stabilizing solution."""

import numpy as np
import pytest

from bmi_tuner import tune
from bmi_tuner.examples import planted_sof
from bmi_tuner.linalg import spectral_radius


# Seeds 0, 2, 3 put xi* within distance ~5 of xi0. The paper's BMI alone (phase0=False) from farther
# starts (seed 1: 14.7) can stall in phase 1 at mu < 0; phase 0 (default) removes that, see test_start.py.
@pytest.mark.parametrize("phase0", [True, False])
@pytest.mark.parametrize("seed", [0, 2, 3])
def test_small_sof_is_stabilized(seed, phase0):
    prob = planted_sof(6, ((1, 3), (1, 3)), rho0=1.5, seed=seed)
    assert prob.rho0 == pytest.approx(1.5, rel=1e-9) and prob.rho_star < 1
    res = tune(prob.jacobian, prob.sensitivity, prob.xi0, phase0=phase0)
    assert res.status == "converged", res.message
    # The reported radius is that of the TRUE Jacobian at the returned xi.
    assert res.spectral_radius == pytest.approx(spectral_radius(prob.jacobian(res.xi)), rel=1e-12)
    assert res.spectral_radius < res.target
    assert res.iterations == len(res.history) >= 1
    for rec in res.history:
        if rec.bmi_status == "phase0":  # phase 0 alone reached the target: no SDP was solved
            assert phase0 and rec.inner_iterations == 0 and rec.sdp_seconds == 0.0 and rec.phase0_starts >= 1
        else:
            assert rec.inner_iterations >= 1 and rec.phase1_iterations <= rec.inner_iterations
            # the SDP time is part of the BMI's wall time, and some of it was spent
            assert 0.0 < rec.sdp_seconds <= rec.seconds
        # certified bound of the linearized Jacobian
        assert np.sqrt(1.0 - rec.mu) >= rec.rho_hat - 1e-9
        assert rec.eta == pytest.approx(rec.step_norm**2)


def test_smaller_target_is_reached():
    prob = planted_sof(6, ((1, 3), (1, 3)), rho0=1.3, seed=3, rho_star=0.3)
    res = tune(prob.jacobian, prob.sensitivity, prob.xi0, target=0.5, max_iter=15)
    assert res.status == "converged", res.message
    assert res.spectral_radius < 0.5


def test_progress_callback_and_verbose(capsys):
    prob = planted_sof(6, ((1, 3), (1, 3)), rho0=1.2, seed=4)
    seen = []
    res = tune(prob.jacobian, prob.sensitivity, prob.xi0, progress=seen.append, verbose=True, phase0=False)
    assert [r.iteration for r in seen] == list(range(res.iterations))
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == res.iterations and all(line.startswith("[bmi] iter") for line in out)
    assert "rho" in out[0] and "mu" in out[0] and "||dxi||" in out[0] and " s," in out[0]


def test_already_stable_start_returns_at_once():
    prob = planted_sof(6, ((1, 3), (1, 3)), rho0=1.2, seed=5)
    res = tune(prob.jacobian, prob.sensitivity, prob.xi_star)
    assert res.status == "converged" and res.iterations == 0
    np.testing.assert_array_equal(res.xi, prob.xi_star)


def test_target_size_n18_p78():
    """The paper's size: n = 18, p = 78 (two local controllers of 3 x 13 gains)."""
    prob = planted_sof(18, ((3, 13), (3, 13)), rho0=1.5, seed=0)
    assert prob.p == 78
    res = tune(prob.jacobian, prob.sensitivity, prob.xi0, max_iter=5)
    assert res.status == "converged", res.message
    assert spectral_radius(prob.jacobian(res.xi)) < 1.0 - 1e-3


@pytest.mark.parametrize("scale", [1e-2, 1e2])
def test_default_trust_radius_is_scale_free(scale):
    """xi' = scale * xi describes the same problem; the default trust radius follows the scale."""
    prob = planted_sof(6, ((1, 3), (1, 3)), rho0=1.5, seed=0)
    ref = tune(prob.jacobian, prob.sensitivity, prob.xi0, phase0=False)
    res = tune(lambda x: prob.jacobian(x / scale), lambda x: prob.sensitivity(x / scale) / scale, scale * prob.xi0, phase0=False)
    assert res.status == ref.status == "converged", res.message
    # eta = ||dxi||^2 is not scale-free (the paper's objective), so the paths differ; both stabilize.
    assert res.spectral_radius < res.target
