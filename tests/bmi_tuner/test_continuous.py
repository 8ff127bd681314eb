"""The continuous-time option: Hurwitz via the Cayley transform, which keeps the Lyapunov matrix."""

import numpy as np
import pytest
import scipy.linalg as sla

from bmi_tuner import BMINonFiniteError, BMIOptionError, BMIShapeError
from bmi_tuner.continuous import cayley, spectral_abscissa, tune_continuous

#: Central differences of the Cayley map with step 1e-6 (smooth, entries O(1)).
FD_TOL = 1e-7


def test_cayley_maps_the_left_half_plane_to_the_unit_disc():
    rng = np.random.default_rng(0)
    M = rng.normal(size=(6, 6))
    s = 0.7
    lam = np.linalg.eigvals(M)
    mapped = np.sort_complex((1 + s * lam) / (1 - s * lam))
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(cayley(M, s))), mapped, rtol=1e-9, atol=1e-12)
    assert (np.max(np.abs(mapped)) < 1) == (spectral_abscissa(M) < 0)


def test_lyapunov_matrix_is_shared():
    """C W C^T - W = 2 s N (M W + W M^T) N^T with N = (I - s M)^{-1}: the same W certifies both."""
    rng = np.random.default_rng(1)
    M = rng.normal(size=(5, 5)) - 4.0 * np.eye(5)
    assert spectral_abscissa(M) < 0
    W = sla.solve_continuous_lyapunov(M, -np.eye(5))
    s = 0.3
    C = cayley(M, s)
    N = np.linalg.inv(np.eye(5) - s * M)
    np.testing.assert_allclose(C @ W @ C.T - W, 2 * s * N @ (M @ W + W @ M.T) @ N.T, atol=1e-10)
    assert np.max(np.linalg.eigvalsh(C @ W @ C.T - W)) < 0


def _sof():
    # NN1 of COMPleib (Miller, Cochran, Howze 1978): x' = A x + B u, y = C x, open loop alpha = +3.61
    A = np.array([[0, 1, 0], [0, 0, 1], [0, 13, 0]], dtype=float)
    B = np.array([[0], [0], [1]], dtype=float)
    C = np.array([[0, 5, -1], [-1, -1, 0]], dtype=float)
    basis = np.einsum("ai,jb->ijab", B, C).reshape(2, 3, 3)
    return A, basis


def test_sensitivity_of_the_cayley_map_matches_finite_differences():
    import bmi_tuner.continuous as cont

    A, basis = _sof()
    seen = {}

    def fake_tune(jac, sens, xi, **kw):
        seen["jac"], seen["sens"] = jac, sens
        return None

    orig = cont.tune
    cont.tune = fake_tune
    try:
        tune_continuous(lambda xi: A + np.tensordot(xi, basis, axes=1), lambda xi: basis, np.zeros(2), margin=0.1)
    finally:
        cont.tune = orig
    xi = np.array([0.3, -0.2])
    S = seen["sens"](xi)
    h = 1e-6
    fd = np.array([(seen["jac"](xi + h * e) - seen["jac"](xi - h * e)) / (2 * h) for e in np.eye(2)])
    np.testing.assert_allclose(S, fd, atol=FD_TOL)


@pytest.mark.parametrize("margin", [0.0, 0.5])
def test_tune_continuous_stabilizes_a_sof_plant(margin):
    A, basis = _sof()
    res, s = tune_continuous(lambda xi: A + np.tensordot(xi, basis, axes=1), lambda xi: basis, np.zeros(2), margin=margin)
    assert res.converged, res.message
    assert s > 0
    assert spectral_abscissa(A + np.tensordot(res.xi, basis, axes=1)) < -margin


def test_bad_input_is_typed():
    A, basis = _sof()
    f = lambda xi: A + np.tensordot(xi, basis, axes=1)  # noqa: E731
    with pytest.raises(BMIOptionError, match="margin"):
        tune_continuous(f, lambda xi: basis, np.zeros(2), margin=-1.0)
    with pytest.raises(BMIShapeError):
        tune_continuous(lambda xi: np.ones((3, 2)), lambda xi: basis, np.zeros(2))
    with pytest.raises(BMINonFiniteError):
        tune_continuous(lambda xi: np.full((3, 3), np.nan), lambda xi: basis, np.zeros(2))
    with pytest.raises(BMINonFiniteError, match="singular"):
        tune_continuous(lambda xi: np.eye(3), lambda xi: basis, np.zeros(2), scale=1.0)  # I - s M = 0
