"""The disk cache of the decoupling splines: a hit is bit-identical to the computation, and every input
the splines depend on (model, gait, code) is part of the key."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from biped_core import decoupling_cache as dc
from biped_core.controllers import orbit_decoupling
from biped_core.layout import Stance


@pytest.fixture()
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv(dc.CACHE_ENV, str(tmp_path / "cache"))
    return tmp_path / "cache"


def test_a_hit_is_the_computed_splines_bit_for_bit(model, gait, cache):
    computed = orbit_decoupling(model, gait)  # a miss: computed and stored
    (entry,) = cache.iterdir()
    assert entry.name == f"decoupling-{dc.fingerprint(model, gait)}.npz"
    hit = orbit_decoupling(model, gait)
    assert hit.shapes == computed.shapes and set(hit.splines) == set(computed.splines)
    for key, sp in computed.splines.items():
        other = hit.splines[key]
        assert other.k == sp.k and other.extrapolate == sp.extrapolate
        np.testing.assert_array_equal(other.t, sp.t)
        np.testing.assert_array_equal(other.c, sp.c)
        theta = np.linspace(sp.t[0] - 0.02, sp.t[-1] + 0.02, 101)  # extrapolated ends included
        np.testing.assert_array_equal(other(theta), sp(theta))

    # a damaged entry is recomputed and rewritten, not trusted
    entry.write_bytes(b"not an npz file")
    again = orbit_decoupling(model, gait)
    np.testing.assert_array_equal(again.splines[("human", Stance.LEFT)].c, computed.splines[("human", Stance.LEFT)].c)
    assert dc.load(dc.fingerprint(model, gait)) is not None


def test_the_key_changes_with_the_model_the_gait_and_the_code(model, gait, tmp_path, monkeypatch):
    from biped_core.model import build_model
    from biped_core.subject import DEFAULT_SUBJECT

    key = dc.fingerprint(model, gait)
    assert dc.fingerprint(model, gait) == key  # deterministic
    lighter = build_model(DEFAULT_SUBJECT.body_parameters(prosthesis_mass_scale=0.8), subject=DEFAULT_SUBJECT)
    assert dc.fingerprint(lighter, gait) != key

    pf = gait.phases[Stance.LEFT]
    q = pf.q_spline
    bent = type(q)(q.t, q.c + 1e-12, q.k, extrapolate=q.extrapolate)
    phases = dict(gait.phases)
    phases[Stance.LEFT] = dataclasses.replace(pf, q_spline=bent, _derivs={})
    assert dc.fingerprint(model, dataclasses.replace(gait, phases=phases)) != key

    edited = tmp_path / "controllers.py"
    edited.write_text("# a changed line of the code the splines are computed with\n")
    monkeypatch.setattr(dc, "_code_files", lambda: [edited])
    assert dc.fingerprint(model, gait) != key


def test_off_computes_and_writes_nothing(model, gait, tmp_path, monkeypatch):
    monkeypatch.setenv(dc.CACHE_ENV, "off")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert dc.cache_dir() is None and dc.store("k", {}, {}) is None and dc.load("k") is None
    monkeypatch.setenv(dc.CACHE_ENV, "")
    assert dc.cache_dir() == tmp_path / "xdg" / "biped_core"  # the XDG default
