"""The nominal periodic gait O as data: x*, u*(t), and functions of the phasing variable theta.

A :class:`Gait` is built from a designed right-stance step (:mod:`biped_core.gait_design`) whose
mirror image is the left stance step (symmetric model), or from two designed steps (an asymmetric
model, e.g. a prosthesis lighter than the intact leg: :class:`~biped_core.gait_design.TwoStepDesign`).
The gait records the subject it was designed for (:mod:`biped_core.subject`). For each stance phase it
provides, as quintic interpolating splines in
theta over the orbit's range extended by a margin on both sides (perturbed trajectories leave the
nominal range slightly):

* ``q_d(theta)`` (9,) -- every coordinate along the orbit,
* ``psi_d(theta)`` (4,) -- the thigh roll and yaw angles the prosthesis IMUs measure,
* ``u_d(theta)`` (6,) -- the nominal torques u*.

The margin is covered by continuing the zero dynamics (the Bézier curves extend as polynomials) before
the step start and past the impact, so the extension is a smooth continuation of the orbit rather
than a polynomial extrapolation of the spline. Gaits are stored as ``.npz`` (no pickle) with a JSON
header; :meth:`Gait.load` validates every array and raises :class:`~biped_core.errors.GaitFileError`
naming the file and the problem.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np
from scipy.interpolate import BSpline, make_interp_spline

from .errors import GaitFileError
from .gait_design import DesignSpec, DesignVector, TwoStepDesign, solve_step
from .kinematics import phase, thigh_angles
from .layout import N_PSI, NQ, NU, NX, Stance, mirror_u, mirror_x
from .model import BipedModel

GAIT_FORMAT_VERSION = 1
#: Fraction of the step duration by which the theta functions extend the orbit on each side.
EXTENSION = 0.15
#: Interpolation nodes per step (including the extensions).
N_NODES = 801
DEFAULT_GAIT_FILE = "gait_0p6.npz"


def default_gait_path() -> Path:
    """Path of the gait shipped with the package (``biped_core/data/gait_0p6.npz``)."""
    return Path(str(resources.files("biped_core").joinpath(f"data/{DEFAULT_GAIT_FILE}")))


@dataclass(frozen=True, eq=False)
class PhaseFunctions:
    """Functions of theta along one stance phase of the orbit.

    Attributes
    ----------
    stance : Stance
    theta_nodes : (N,) array
        Interpolation nodes, rad (strictly increasing).
    theta_start, theta_end : float
        theta at the start of the stance phase and at its impact on the orbit, rad.
    """

    stance: Stance
    theta_nodes: np.ndarray
    theta_start: float
    theta_end: float
    q_spline: BSpline = field(repr=False)
    psi_spline: BSpline = field(repr=False)
    u_spline: BSpline = field(repr=False)
    _derivs: dict = field(default_factory=dict, repr=False)

    def _eval(self, name: str, spline: BSpline, theta, order: int):
        if order == 0:
            return spline(theta)
        key = (name, order)
        if key not in self._derivs:
            self._derivs[key] = spline.derivative(order)
        return self._derivs[key](theta)

    def q_d(self, theta, order: int = 0) -> np.ndarray:
        """d^order q_d / dtheta^order, (9,) (or (N, 9) for an array of theta)."""
        return self._eval("q", self.q_spline, theta, order)

    def psi_d(self, theta, order: int = 0) -> np.ndarray:
        """Thigh IMU angles along the orbit, (4,): left roll, left yaw, right roll, right yaw."""
        return self._eval("psi", self.psi_spline, theta, order)

    def u_d(self, theta, order: int = 0) -> np.ndarray:
        """Nominal torques u*(theta), (6,), N m."""
        return self._eval("u", self.u_spline, theta, order)


def _phase_functions(stance, theta, x, u, psi, t_rel, period) -> PhaseFunctions:
    i0 = int(np.argmin(np.abs(t_rel)))
    i1 = int(np.argmin(np.abs(t_rel - period)))
    return PhaseFunctions(
        stance=stance,
        theta_nodes=theta,
        theta_start=float(theta[i0]),
        theta_end=float(theta[i1]),
        q_spline=make_interp_spline(theta, x[:, :NQ], k=5),
        psi_spline=make_interp_spline(theta, psi, k=5),
        u_spline=make_interp_spline(theta, u, k=5),
    )


@dataclass(frozen=True, eq=False)
class Gait:
    """The nominal period-two walking orbit (right stance, then left stance).

    Attributes
    ----------
    design : DesignVector
        Bézier coefficients, initial torso state and step duration of the right stance step: the
        orbit can be regenerated exactly from it (:func:`~biped_core.gait_design.solve_step`).
    spec : DesignSpec
        The targets it was designed for.
    x_star : (18,) array
        State at the start of right stance (the fixed point of the Poincaré map).
    periods : (2,) array
        Step durations (right stance, left stance), s.
    t_samples : (N,) array
        Times from the step start of the dense samples, s (the same for both steps).
    x_samples : (2, N, 18) array
        phi*(t) of the right and the left stance step.
    u_samples : (2, N, 6) array
        u*(t), N m.
    phases : dict
        ``{Stance.RIGHT: PhaseFunctions, Stance.LEFT: PhaseFunctions}``.
    info : dict
        Design figures (speed, step length, CMT, ...), JSON-serializable.
    design_left : DesignVector or None
        The left stance step of a two-step (asymmetric) design, in absolute coordinates; None when the
        left step is the mirror of ``design``.
    t_samples_left : (N,) array or None
        Sample times of the left step when its duration differs (two-step design), s.
    subject : dict or None
        :meth:`biped_core.subject.Subject.as_dict` of the subject the gait was designed for (None: a gait
        file written before subjects existed, designed for the default subject).
    """

    design: DesignVector
    spec: DesignSpec
    x_star: np.ndarray
    periods: np.ndarray
    t_samples: np.ndarray
    x_samples: np.ndarray
    u_samples: np.ndarray
    phases: dict
    info: dict
    design_left: DesignVector | None = None
    t_samples_left: np.ndarray | None = None
    subject: dict | None = None

    @property
    def symmetric(self) -> bool:
        """True if the left step is the mirror image of the right one (the mirror design)."""
        return self.design_left is None

    def step_design(self, stance: Stance) -> DesignVector | None:
        """The designed step of ``stance`` (None for the left step of a mirror-symmetric gait)."""
        return self.design if stance is Stance.RIGHT else self.design_left

    def step_times(self, k: int) -> np.ndarray:
        """Sample times of step k (0 right stance, 1 left stance) from the step start, s."""
        return self.t_samples if (k == 0 or self.t_samples_left is None) else self.t_samples_left

    def start_state(self, stance: Stance) -> np.ndarray:
        """The orbit's state at the start of the ``stance`` phase (18,)."""
        return self.x_star.copy() if stance is Stance.RIGHT else self.x_samples[1][0].copy()

    def step_solution(self, model: BipedModel, ws, stance: Stance, n_samples: int, h: float | None = None):
        """Re-integrate the ``stance`` step of the orbit: (t (N,), x (N, 18), u (N, 6)).

        The left step of a symmetric gait is the mirror image of the right one.
        """
        h = self.spec.h_final if h is None else h
        dv = self.step_design(stance)
        if dv is None:
            st = solve_step(model, ws, self.design, h, n_samples=n_samples)
            return st.t, mirror_x(st.x), mirror_u(st.u)
        st = solve_step(model, ws, dv, h, n_samples=n_samples, stance=stance)
        return st.t, st.x, st.u

    @property
    def period(self) -> float:
        """Duration of the two-step orbit, s."""
        return float(np.sum(self.periods))

    # --- construction -------------------------------------------------------------------------------

    @classmethod
    def from_design(cls, model: BipedModel, design: DesignVector | TwoStepDesign, spec: DesignSpec,
                    info: dict | None = None) -> "Gait":
        """Build the gait (samples and theta functions) from a designed right-stance step (mirrored for the
        left stance) or from a :class:`~biped_core.gait_design.TwoStepDesign`; records ``model.subject``."""
        ws = model.create_workspace()
        two_step = isinstance(design, TwoStepDesign)
        steps = {Stance.RIGHT: design.right if two_step else design, Stance.LEFT: design.left if two_step else None}
        phases, dense_x, dense_u, dense_t, periods = {}, [], [], [], []
        for stance in (Stance.RIGHT, Stance.LEFT):
            dv = steps[stance]
            if dv is None:  # mirror of the right step
                xs, us = mirror_x(ext_x), mirror_u(ext_u)
                dense_x.append(mirror_x(dense_x[0]))
                dense_u.append(mirror_u(dense_u[0]))
                dense_t.append(dense_t[0])
            else:
                T = dv.period
                st = solve_step(model, ws, dv, spec.h_final, t_span=(-EXTENSION * T, (1 + EXTENSION) * T),
                                n_samples=N_NODES, stance=stance)
                ext_x, ext_u, t_rel = st.x, st.u, st.t
                xs, us = ext_x, ext_u
                dense = solve_step(model, ws, dv, spec.h_final, n_samples=N_NODES, stance=stance)
                dense_x.append(dense.x)
                dense_u.append(dense.u)
                dense_t.append(dense.t)
                T_step = T
            periods.append(T_step)
            theta = np.array([phase(model, ws, x, stance)[0] for x in xs])
            if not np.all(np.diff(theta) > 0):
                raise GaitFileError("theta is not strictly increasing along the (extended) stance phase")
            psi = np.array([thigh_angles(model, ws, x)[0] for x in xs])
            phases[stance] = _phase_functions(stance, theta, xs, us, psi, t_rel, T_step)
        subject = model.subject.as_dict() if getattr(model, "subject", None) is not None else None
        return cls(
            design=steps[Stance.RIGHT],
            spec=spec,
            x_star=dense_x[0][0].copy(),
            periods=np.array(periods),
            t_samples=dense_t[0],
            x_samples=np.stack(dense_x),
            u_samples=np.stack(dense_u),
            phases=phases,
            info=dict(info or {}),
            design_left=steps[Stance.LEFT],
            t_samples_left=dense_t[1] if two_step else None,
            subject=subject,
        )

    # --- storage ------------------------------------------------------------------------------------

    def save(self, path: str | Path) -> Path:
        """Write the gait as ``.npz`` (arrays) with a JSON header (no pickle)."""
        path = Path(path)
        header = {
            "format_version": GAIT_FORMAT_VERSION,
            "spec": asdict(self.spec),
            "info": self.info,
            "degree": int(self.design.coeffs.shape[0] - 1),
            "subject": self.subject,
            "two_step": not self.symmetric,
        }
        arrays = {
            "header_json": np.array(json.dumps(header)),
            "design_coeffs": self.design.coeffs,
            "design_torso0": self.design.torso0,
            "design_period": np.array(self.design.period),
            "x_star": self.x_star,
            "periods": self.periods,
            "t_samples": self.t_samples,
            "x_samples": self.x_samples,
            "u_samples": self.u_samples,
        }
        if not self.symmetric:
            arrays["design_left_coeffs"] = self.design_left.coeffs
            arrays["design_left_torso0"] = self.design_left.torso0
            arrays["design_left_period"] = np.array(self.design_left.period)
            arrays["t_samples_left"] = self.t_samples_left
        for stance in (Stance.RIGHT, Stance.LEFT):
            pf = self.phases[stance]
            key = stance.name.lower()
            arrays[f"{key}_theta_nodes"] = pf.theta_nodes
            arrays[f"{key}_q_nodes"] = pf.q_spline(pf.theta_nodes)
            arrays[f"{key}_psi_nodes"] = pf.psi_spline(pf.theta_nodes)
            arrays[f"{key}_u_nodes"] = pf.u_spline(pf.theta_nodes)
            arrays[f"{key}_theta_range"] = np.array([pf.theta_start, pf.theta_end])
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(path, "wb") as fh:
            np.savez_compressed(fh, **arrays)
        return path

    @classmethod
    def load(cls, path: str | Path | None = None) -> "Gait":
        """Read a gait file written by :meth:`save` (default: the shipped gait).

        Raises
        ------
        GaitFileError
            If the file is missing, not an npz gait file, of another format version, or an array has
            the wrong shape or non-finite values (the message names the file and the array).
        """
        path = Path(path) if path is not None else default_gait_path()
        if not path.is_file():
            raise GaitFileError(f"gait file {path} does not exist; run `biped-gait design --out {path}` to make one")
        try:
            with np.load(path, allow_pickle=False) as npz:
                data = {k: npz[k] for k in npz.files}
        except (OSError, ValueError) as exc:
            raise GaitFileError(f"{path} is not a readable .npz gait file ({exc})") from None
        try:
            header = json.loads(str(data["header_json"]))
        except KeyError:
            raise GaitFileError(f"{path} has no 'header_json' entry: not a gait file") from None
        except json.JSONDecodeError as exc:
            raise GaitFileError(f"{path}: the gait header is not valid JSON ({exc})") from None
        if header.get("format_version") != GAIT_FORMAT_VERSION:
            raise GaitFileError(
                f"{path} has gait format version {header.get('format_version')!r}; this code reads version "
                f"{GAIT_FORMAT_VERSION}: regenerate it with `biped-gait design`"
            )
        degree = int(header.get("degree", -1))

        def arr(name, shape):
            if name not in data:
                raise GaitFileError(f"{path} is missing the array {name!r}")
            a = np.asarray(data[name], dtype=float)
            if len(shape) != a.ndim or any(s is not None and s != d for s, d in zip(shape, a.shape)):
                raise GaitFileError(f"{path}: array {name!r} has shape {a.shape}, expected {shape}")
            if not np.all(np.isfinite(a)):
                raise GaitFileError(f"{path}: array {name!r} has non-finite values")
            return a

        coeffs = arr("design_coeffs", (degree + 1, 6))
        design = DesignVector(coeffs, arr("design_torso0", (6,)), float(arr("design_period", ())))
        try:
            spec = DesignSpec(**header["spec"])
        except (KeyError, TypeError) as exc:
            raise GaitFileError(f"{path}: the design spec in the header is invalid ({exc})") from None
        t_samples = arr("t_samples", (None,))
        n = t_samples.size
        design_left, t_left = None, None
        if header.get("two_step", False):
            design_left = DesignVector(
                arr("design_left_coeffs", (degree + 1, 6)), arr("design_left_torso0", (6,)), float(arr("design_left_period", ()))
            )
            t_left = arr("t_samples_left", (n,))
        subject = header.get("subject")
        if subject is not None and not (isinstance(subject, dict) and "fingerprint" in subject):
            raise GaitFileError(f"{path}: the header's subject entry is malformed (no fingerprint); regenerate the gait")
        phases = {}
        for stance in (Stance.RIGHT, Stance.LEFT):
            key = stance.name.lower()
            theta = arr(f"{key}_theta_nodes", (None,))
            m = theta.size
            if not np.all(np.diff(theta) > 0):
                raise GaitFileError(f"{path}: {key}_theta_nodes is not strictly increasing")
            rng = arr(f"{key}_theta_range", (2,))
            phases[stance] = PhaseFunctions(
                stance=stance,
                theta_nodes=theta,
                theta_start=float(rng[0]),
                theta_end=float(rng[1]),
                q_spline=make_interp_spline(theta, arr(f"{key}_q_nodes", (m, NQ)), k=5),
                psi_spline=make_interp_spline(theta, arr(f"{key}_psi_nodes", (m, N_PSI)), k=5),
                u_spline=make_interp_spline(theta, arr(f"{key}_u_nodes", (m, NU)), k=5),
            )
        return cls(
            design=design,
            spec=spec,
            x_star=arr("x_star", (NX,)),
            periods=arr("periods", (2,)),
            t_samples=t_samples,
            x_samples=arr("x_samples", (2, n, NX)),
            u_samples=arr("u_samples", (2, n, NU)),
            phases=phases,
            info=dict(header.get("info", {})),
            design_left=design_left,
            t_samples_left=t_left,
            subject=subject,
        )
