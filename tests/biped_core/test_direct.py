"""biped_core.direct against the public functions it stands in for: the same bits, the same errors."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.interpolate import make_interp_spline

from biped_core import direct


def test_solve_is_numpy_solve_bit_for_bit():
    rng = np.random.default_rng(3)
    for _ in range(2000):
        a = rng.standard_normal((3, 3)) * 10.0 ** rng.integers(-3, 4)
        b = rng.standard_normal(3)
        assert direct.solve(a, b).tobytes() == np.linalg.solve(a, b).tobytes()
        stack, rhs = rng.standard_normal((2, 3, 3)), rng.standard_normal((2, 3, 1))
        assert direct.solve(stack, rhs).tobytes() == np.linalg.solve(stack, rhs).tobytes()


def test_solve_raises_like_numpy_on_a_singular_matrix_and_passes_other_inputs_on():
    with pytest.raises(np.linalg.LinAlgError, match="Singular"):
        direct.solve(np.ones((3, 3)), np.ones(3))
    assert np.array_equal(direct.solve([[2, 0], [0, 4]], [2, 4]), [1.0, 1.0])  # lists: np.linalg.solve itself


def test_spline_at_is_the_bspline_bit_for_bit_inside_and_outside_the_knots():
    rng = np.random.default_rng(5)
    x = np.sort(rng.uniform(-1.0, 1.0, 40))
    for values in (rng.standard_normal(40), rng.standard_normal((40, 7))):
        spline = make_interp_spline(x, values, k=5)
        for s in (spline, spline.derivative(1)):
            at = direct.SplineAt(s)
            for th in np.concatenate([rng.uniform(-1.2, 1.2, 300), x]).tolist():
                assert at(th).shape == s(th).shape and at(th).tobytes() == s(th).tobytes()
    periodic = make_interp_spline(x, rng.standard_normal(40), k=3)
    periodic.extrapolate = "periodic"
    assert direct.SplineAt(periodic)(1.7).tobytes() == periodic(1.7).tobytes()  # handed to the spline


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_all_finite_is_isfinite_all(bad):
    rng = np.random.default_rng(9)
    for n in (0, 1, 3, 18, 64, 65):
        v = rng.standard_normal(n) * 1e300  # large finite entries: no overflow to a false alarm
        assert direct.all_finite(v) == bool(np.isfinite(v).all()) is True
        if n:
            v[rng.integers(n)] = bad
            assert direct.all_finite(v) is False
