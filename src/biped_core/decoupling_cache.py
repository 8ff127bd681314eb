"""A disk cache for :func:`biped_core.controllers.orbit_decoupling`, keyed by what the result depends on.

The decoupling splines Gamma_i(theta) take ~1 s to compute (1602 evaluations of the reduced dynamics and
the output Jacobians along the orbit) and every process that builds a controller needs them: the
launcher (it checks a gain file as the node will), each controller node, the tuner, the benches. They are
a pure function of the model, the gait and the code that computes them, so they are cached on disk under
a key that hashes all three:

- the model: every joint's inertia (10 dynamic parameters) and placement, every frame's name and
  placement of the Pinocchio model;
- the gait: for each stance, the theta nodes and the knots, coefficients and degree of the splines of
  q_d and psi_d;
- the code: the source files of the modules the computation runs through (``controllers``,
  ``kinematics``, ``dynamics``, ``layout``, ``model``) and the Pinocchio version.

A changed subject, gait file or source line gives another key, so a stale entry is never read. A hit
returns splines with the same knots, coefficients and degree as the computed ones, so they evaluate bit
for bit alike (tested). Entries are written atomically (a temporary file, then a rename), so parallel
processes never read half an entry; an entry that cannot be read is recomputed and rewritten; a cache
that cannot be written is skipped silently (it only saves time).

Where: ``$BIPED_CACHE_DIR`` if set (``off`` disables the cache), else ``$XDG_CACHE_HOME/biped_core``, else
``~/.cache/biped_core``. Each entry is an ``.npz`` of a few hundred kB.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from pathlib import Path

import numpy as np

from .layout import Stance

#: Environment variable: the cache directory, or ``off`` to compute every time.
CACHE_ENV = "BIPED_CACHE_DIR"
#: Bumped when the entry layout changes.
FORMAT = 1


def cache_dir() -> Path | None:
    """The cache directory (see the module docstring), or None when ``$BIPED_CACHE_DIR`` is ``off``."""
    value = os.environ.get(CACHE_ENV, "").strip()
    if value.lower() == "off":
        return None
    if value:
        return Path(value)
    base = os.environ.get("XDG_CACHE_HOME", "").strip() or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "biped_core"


def _code_files() -> list[Path]:
    from . import controllers, dynamics, kinematics, layout, model

    return [Path(m.__file__) for m in (controllers, dynamics, kinematics, layout, model)]


def fingerprint(model, gait) -> str:
    """Hex key of (model, gait, code) for the decoupling splines (see the module docstring)."""
    import pinocchio as pin

    h = hashlib.sha256(f"orbit_decoupling v{FORMAT} pinocchio {pin.__version__}".encode())
    for path in _code_files():
        h.update(path.read_bytes())
    pm = model.pin_model
    for i in range(pm.njoints):
        h.update(np.ascontiguousarray(pm.inertias[i].toDynamicParameters(), dtype=float).tobytes())
        h.update(np.ascontiguousarray(pm.jointPlacements[i].homogeneous, dtype=float).tobytes())
    for frame in pm.frames:
        h.update(frame.name.encode())
        h.update(np.ascontiguousarray(frame.placement.homogeneous, dtype=float).tobytes())
    for stance in (Stance.RIGHT, Stance.LEFT):
        pf = gait.phases[stance]
        h.update(np.ascontiguousarray(pf.theta_nodes, dtype=float).tobytes())
        for sp in (pf.q_spline, pf.psi_spline):
            h.update(np.ascontiguousarray(sp.t, dtype=float).tobytes())
            h.update(np.ascontiguousarray(sp.c, dtype=float).tobytes())
            h.update(f"k={sp.k} extrapolate={sp.extrapolate}".encode())
    return h.hexdigest()[:40]


def _entry(key: str) -> Path | None:
    d = cache_dir()
    return None if d is None else d / f"decoupling-{key}.npz"


def load(key: str):
    """The cached ``(splines, shapes)`` of ``key``, or None (no cache, no entry, unreadable entry)."""
    from scipy.interpolate import BSpline

    path = _entry(key)
    if path is None or not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            names = [str(n) for n in z["names"]]
            splines, shapes = {}, {}
            for i, name in enumerate(names):
                sub, stance = name.rsplit(":", 1)
                splines[(sub, Stance(int(stance)))] = BSpline(z[f"t{i}"], z[f"c{i}"], int(z[f"k{i}"]), extrapolate=bool(z[f"e{i}"]))
            for sub, rows, cols in z["shapes"]:
                shapes[str(sub)] = (int(rows), int(cols))
        return splines, shapes
    except Exception:  # noqa: BLE001 - a damaged or foreign file: recompute and overwrite it
        return None


def store(key: str, splines: dict, shapes: dict) -> Path | None:
    """Write an entry atomically; returns its path, or None when there is no writable cache."""
    path = _entry(key)
    if path is None:
        return None
    arrays = {"names": np.array([f"{sub}:{int(stance)}" for sub, stance in splines])}
    for i, sp in enumerate(splines.values()):
        arrays.update({f"t{i}": sp.t, f"c{i}": sp.c, f"k{i}": np.array(sp.k), f"e{i}": np.array(bool(sp.extrapolate))})
    arrays["shapes"] = np.array([(sub, r, c) for sub, (r, c) in shapes.items()], dtype=object).astype(str)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=path.name, suffix=".tmp", dir=path.parent)
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, **arrays)
        os.replace(tmp, path)
        return path
    except OSError:
        return None
