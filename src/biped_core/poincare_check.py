"""Reference computations for the Poincaré analysis: finite differences of the full nonlinear map,
finite differences of A in xi, and the eigenvalue plot."""

from __future__ import annotations

import numpy as np

from .closed_loop import decentralized_controller
from .gains import DEFAULT_K0, DEFAULT_K1
from .layout import NX
from .simulate import SimOptions, simulate

#: Integrator tolerance of the reference map: central differences with step FD_STATE_STEP divide the
#: integration error (~1e-13) by 2e-6, leaving ~1e-7 absolute noise on entries of size ~1..1e3.
FD_RTOL = 1e-13
FD_STATE_STEP = 1e-6
FD_PARAM_STEP = 1e-6


def poincare_map(model, gait, controller, x: np.ndarray, *, rtol: float = FD_RTOL) -> np.ndarray:
    """P(x): two steps of the full nonlinear hybrid model from the right-stance section."""
    res = simulate(model, x, controller, 2, options=SimOptions(rtol=rtol, atol=rtol))
    return res.steps[-1].x_plus


def fd_jacobian(model, gait, xi, *, k0=DEFAULT_K0, k1=DEFAULT_K1, step: float = FD_STATE_STEP, impact_correction: float = 0.0,
                rtol: float = FD_RTOL) -> np.ndarray:
    """Central differences (18, 18) of the nonlinear Poincaré map at x* (36 two-step simulations; the
    controller is reset at the start of each, so the impact correction records its own first step)."""
    ctrl = decentralized_controller(model, gait, xi=xi, k0=k0, k1=k1, impact_correction=impact_correction)
    A = np.zeros((NX, NX))
    for j in range(NX):
        e = np.zeros(NX)
        e[j] = step
        A[:, j] = (poincare_map(model, gait, ctrl, gait.x_star + e, rtol=rtol) - poincare_map(model, gait, ctrl, gait.x_star - e, rtol=rtol)) / (2 * step)
    return A


def fd_sensitivity_error(lin, xi, dA, *, k0=DEFAULT_K0, k1=DEFAULT_K1, step: float = FD_PARAM_STEP, params=None,
                         impact_correction: float = 0.0) -> float:
    """max |dA - dA_fd| / max |dA_fd| over the given parameters (default all len(xi), any output degree):
    central differences of A."""
    from .poincare import jacobian

    params = range(len(xi)) if params is None else params
    num = 0.0
    den = 0.0
    for k in params:
        e = np.zeros_like(xi)
        e[k] = step
        kw = {"k0": k0, "k1": k1, "impact_correction": impact_correction}
        d = (jacobian(lin, xi + e, **kw).A - jacobian(lin, xi - e, **kw).A) / (2 * step)
        num = max(num, float(np.abs(dA[k] - d).max()))
        den = max(den, float(np.abs(d).max()))
    return num / den


def plot_eigenvalues(eigs, path, title: str = "", extra: dict | None = None):
    """Eigenvalues in the complex plane with the unit circle (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 5.5))
    th = np.linspace(0, 2 * np.pi, 400)
    ax.plot(np.cos(th), np.sin(th), color="0.5", lw=1, label="unit circle")
    ax.scatter(np.real(eigs), np.imag(eigs), marker="x", color="C3", label="eigenvalues", zorder=3)
    for label, ev in (extra or {}).items():
        ax.scatter(np.real(ev), np.imag(ev), marker="o", facecolors="none", label=label, zorder=2)
    r = max(1.2, float(np.max(np.abs(eigs))) * 1.1)
    ax.set_xlim(-r, r)
    ax.set_ylim(-r, r)
    ax.set_aspect("equal")
    ax.axhline(0, color="0.8", lw=0.5)
    ax.axvline(0, color="0.8", lw=0.5)
    ax.set_xlabel("Re")
    ax.set_ylabel("Im")
    ax.set_title(title)
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
