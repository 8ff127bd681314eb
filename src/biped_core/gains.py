"""Parameters of the decentralized controllers: output matrices per stance phase and PD gains.

The paper's xi in R^78: for each stance phase (right, then left) the 39 entries
``H_1 (3x6) | H_2 (3x3) | Hhat_2 (3x4)``, each matrix row-major. ``Hhat_1 = 0`` (the human has no IMUs).

Phase-scheduled outputs (an extension beyond the paper, ``output_degree`` D >= 1): each H_i and Hhat_i
is a Bezier polynomial of degree D in the normalized phase s = (theta - theta_start) / (theta_end -
theta_start) of its stance phase,

    H_i(s) = sum_{j=0..D} B_j^D(s) H_i^(j),    B_j^D(s) = C(D, j) s^j (1 - s)^(D - j),

with D + 1 coefficient matrices H_i^(j). xi of degree D is (D + 1) * 78 long: the 78-entry layout above
for coefficient 0, then for coefficient 1, and so on (so xi[:78] of a degree-D xi is its value at s = 0,
and a degree-0 xi repeated D + 1 times is the same constant law at degree D). D = 0 is the paper's.

ROS parameter names (and YAML keys) match the attribute names here:
``right_stance.H``, ``right_stance.H_imu``, ``left_stance.H``, ``left_stance.H_imu`` (flat double
arrays: the D + 1 coefficient matrices one after the other, each row-major) and ``k0``, ``k1``,
``output_degree`` (an integer, 0 when absent). The human controller has no ``*.H_imu``.
"""

from __future__ import annotations

from dataclasses import dataclass
from math import comb

import numpy as np

from .errors import ParameterError
from .layout import HUMAN, N_PSI, PROSTHESIS, Stance, Subsystem

N_XI_PER_STANCE = HUMAN.nu * HUMAN.nq + PROSTHESIS.nu * PROSTHESIS.nq + PROSTHESIS.nu * N_PSI  # 39
N_XI = 2 * N_XI_PER_STANCE  # 78 (per Bezier coefficient)

#: Largest accepted ``output_degree``. Degree 3 already gives 312 parameters; beyond ~8 the Bernstein
#: basis is badly conditioned for the tuner and a polynomial in theta stops being a sensible gain schedule.
MAX_OUTPUT_DEGREE = 8

#: Bounds on every output-matrix entry (dimensionless: rad per rad). Far outside any useful gain; it
#: only rejects absurd sets that would make the decoupling matrix numerically meaningless.
H_ENTRY_BOUND = 1e3
#: Bounds of the PD gains of the output dynamics ddy + k1 dy + k0 y = 0.
#: The default gains of the output dynamics ddy + k1 dy + k0 y = 0: k0 (1/s^2) and k1 (1/s), critically
#: damped (k1^2 = 4 k0), a time constant of 2/k1 = 33 ms.
DEFAULT_K0, DEFAULT_K1 = 900.0, 60.0
K0_BOUNDS = (1.0, 1e6)  # 1/s^2
K1_BOUNDS = (0.1, 2e3)  # 1/s
#: Bounds of ``impact_correction`` (fraction of a stance phase's theta range, see
#: :class:`LocalGains`): 0 is the paper's law; 1 blends the post-impact error out over the whole step.
IMPACT_CORRECTION_BOUNDS = (0.0, 1.0)
#: Shortest correction window when it is on: below 1 % of a step the blend's curvature, ~e_0 / d^2,
#: is a torque spike again (and d = 0 would divide by zero); 0 < beta < this is refused.
MIN_IMPACT_CORRECTION = 0.01


def n_xi(degree: int = 0) -> int:
    """Length of xi for ``output_degree`` = degree: (degree + 1) * 78."""
    return (check_degree(degree) + 1) * N_XI


def check_degree(degree, name: str = "output_degree") -> int:
    """``degree`` as an int in [0, :data:`MAX_OUTPUT_DEGREE`]; :class:`ParameterError` naming it otherwise."""
    if isinstance(degree, bool) or not isinstance(degree, (int, np.integer)):
        raise ParameterError(f"{name} must be an integer in [0, {MAX_OUTPUT_DEGREE}], got {degree!r}")
    if not 0 <= degree <= MAX_OUTPUT_DEGREE:
        raise ParameterError(f"{name} = {degree} must be in [0, {MAX_OUTPUT_DEGREE}] (0: constant output matrices)")
    return int(degree)


def degree_of_xi(xi) -> int:
    """The output degree D of a parameter vector of length (D + 1) * 78; :class:`ParameterError` otherwise."""
    size = int(np.size(xi))
    if np.ndim(xi) != 1 or size == 0 or size % N_XI:
        raise ParameterError(
            f"xi must be a vector of (D + 1) * {N_XI} values (D = output degree), got shape {np.shape(xi)}"
        )
    return check_degree(size // N_XI - 1, "the output degree of xi")


def bernstein(degree: int, s) -> tuple[np.ndarray, np.ndarray]:
    """Bernstein weights B_j^D(s) and their derivatives dB_j^D/ds.

    Parameters
    ----------
    degree : int
        D >= 0.
    s : float or (G,) array
        Normalized phase (any real: outside [0, 1] the polynomial is extrapolated).

    Returns
    -------
    w, dw : (D + 1,) or (G, D + 1) arrays
        ``H(s) = sum_j w[j] H^(j)``, ``dH/ds = sum_j dw[j] H^(j)``; dB_j^D = D (B_{j-1}^{D-1} - B_j^{D-1}).
    """
    s_arr = np.atleast_1d(np.asarray(s, dtype=float))

    def basis(m):
        return np.stack([comb(m, j) * s_arr**j * (1.0 - s_arr) ** (m - j) for j in range(m + 1)], axis=-1)

    w = basis(degree)
    dw = np.zeros_like(w)
    if degree > 0:
        lower = basis(degree - 1)
        dw[:, 1:] += degree * lower
        dw[:, :-1] -= degree * lower
    return (w[0], dw[0]) if np.ndim(s) == 0 else (w, dw)


def elevate_xi(xi, degree: int) -> np.ndarray:
    """The same output matrices H(s) written at a higher Bezier degree (exact degree elevation).

    Raising by one: b'_i = (i / (m + 1)) b_{i-1} + (1 - i / (m + 1)) b_i for i = 0..m + 1. From degree 0
    this repeats the coefficients, so the law is unchanged.
    """
    xi = np.asarray(xi, dtype=float)
    m = degree_of_xi(xi)
    target = check_degree(degree, "degree")
    if target < m:
        raise ParameterError(f"cannot elevate xi of degree {m} to the lower degree {target}")
    b = xi.reshape(m + 1, N_XI)
    while b.shape[0] - 1 < target:
        k = b.shape[0]  # m + 1
        i = np.arange(k + 1)[:, None] / k
        up = np.zeros((k + 1, N_XI))
        up[1:] += i[1:] * b
        up[:-1] += (1.0 - i[:-1]) * b
        b = up
    return b.ravel()


def _coefficients(name: str, value, shape: tuple[int, int], degree: int) -> np.ndarray:
    """Validated (D + 1, m, n) coefficients (D > 0) or (m, n) matrix (D = 0) from any accepted form."""
    if degree == 0:
        return _matrix(name, value, shape)
    full = (degree + 1, *shape)
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 1 and arr.size == int(np.prod(full)):
        arr = arr.reshape(full)
    if arr.shape != full:
        raise ParameterError(
            f"{name} must hold output_degree + 1 = {degree + 1} coefficient matrices of {shape[0]}x{shape[1]}: "
            f"shape {full} or {int(np.prod(full))} values (coefficient after coefficient, each row-major), "
            f"got shape {np.shape(value)}"
        )
    return _check_entries(name, arr)


def _matrix(name: str, value, shape: tuple[int, int]) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 1 and arr.size == shape[0] * shape[1]:
        arr = arr.reshape(shape)
    if arr.shape != shape:
        raise ParameterError(
            f"{name} must be a {shape[0]}x{shape[1]} matrix (or {shape[0] * shape[1]} row-major values), "
            f"got shape {np.shape(value)}"
        )
    return _check_entries(name, arr)


def _check_entries(name: str, arr: np.ndarray) -> np.ndarray:
    if arr.size == 0:
        arr.setflags(write=False)
        return arr
    if not np.all(np.isfinite(arr)):
        raise ParameterError(f"{name} has non-finite entries; every entry must be a finite number")
    if np.abs(arr).max() > H_ENTRY_BOUND:
        raise ParameterError(f"{name} has an entry of magnitude {np.abs(arr).max():.3g} > {H_ENTRY_BOUND:g}")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class StanceGains:
    """Output matrices of one subsystem for one stance phase.

    Attributes
    ----------
    H : (m_i, n_i) array, or (D + 1, m_i, n_i) for output degree D > 0
        Weights of the local configuration error q_i - q_d,i(theta) (Bezier coefficients in the
        normalized phase for D > 0).
    H_imu : (m_i, 4) array, or (D + 1, m_i, 4)
        Weights of the IMU-angle error psi - psi_d(theta) (prosthesis); m_i x 0 for the human.
    """

    H: np.ndarray
    H_imu: np.ndarray

    def output_coefficients(self) -> np.ndarray:
        """L^(j) = [H^(j) H_imu^(j)] stacked: (D + 1, m_i, n_i + v_i) (D = 0 gives one matrix)."""
        H, Hi = np.asarray(self.H), np.asarray(self.H_imu)
        if H.ndim == 2:
            H, Hi = H[None], Hi[None]
        return np.concatenate([H, Hi], axis=2)


@dataclass(frozen=True)
class LocalGains:
    """All parameters of one local controller.

    Attributes
    ----------
    subsystem : str
        ``"human"`` or ``"prosthesis"``.
    right_stance, left_stance : StanceGains
    k0 : float
        1/s^2, > 0. Default 900 (omega = 30 rad/s).
    k1 : float
        1/s, > 0. Default 60 (critically damped with k0 = 900).
    output_degree : int
        Bezier degree D of the output matrices in the normalized phase, 0..:data:`MAX_OUTPUT_DEGREE`.
        Default 0 (constant matrices, the paper's controller).
    impact_correction : float
        Dimensionless: 0, or in [:data:`MIN_IMPACT_CORRECTION`, 1]. Post-impact output correction (an extension
        beyond the paper, :class:`biped_core.controllers.OutputZeroingController`): the output error
        measured at the start of a step is blended out over this fraction of the step's theta range
        instead of being fed back at once. Default 0 (the paper's law). It changes the Poincaré map, so
        it is part of the gain set (the tuner tunes xi for a given value).
    """

    subsystem: str
    right_stance: StanceGains
    left_stance: StanceGains
    k0: float = DEFAULT_K0
    k1: float = DEFAULT_K1
    output_degree: int = 0
    impact_correction: float = 0.0

    def __post_init__(self):
        if self.subsystem not in ("human", "prosthesis"):
            raise ParameterError(f"subsystem must be 'human' or 'prosthesis', got {self.subsystem!r}")
        degree = check_degree(self.output_degree)
        object.__setattr__(self, "output_degree", degree)
        sub = HUMAN if self.subsystem == "human" else PROSTHESIS
        n_imu = 0 if self.subsystem == "human" else N_PSI
        empty = np.zeros((sub.nu, 0)) if degree == 0 else np.zeros((degree + 1, sub.nu, 0))
        for st_name in ("right_stance", "left_stance"):
            sg = getattr(self, st_name)
            H = _coefficients(f"{st_name}.H", sg.H, (sub.nu, sub.nq), degree)
            Hi = _coefficients(f"{st_name}.H_imu", sg.H_imu, (sub.nu, n_imu), degree) if n_imu else empty
            object.__setattr__(self, st_name, StanceGains(H, Hi))
        for name, (lo, hi) in (("k0", K0_BOUNDS), ("k1", K1_BOUNDS), ("impact_correction", IMPACT_CORRECTION_BOUNDS)):
            v = getattr(self, name)
            if not (isinstance(v, (int, float, np.floating)) and np.isfinite(v) and lo <= v <= hi):
                raise ParameterError(f"{name} = {v!r} must be a finite number in [{lo:g}, {hi:g}]")
            object.__setattr__(self, name, float(v))
        if 0.0 < self.impact_correction < MIN_IMPACT_CORRECTION:
            raise ParameterError(f"impact_correction = {self.impact_correction!r} is too short a window: use 0 (off) "
                                 f"or a value in [{MIN_IMPACT_CORRECTION:g}, 1]")

    def for_stance(self, stance: Stance) -> StanceGains:
        return self.right_stance if Stance(stance) is Stance.RIGHT else self.left_stance

    # --- ROS parameter form -------------------------------------------------------------------------

    def to_parameters(self) -> dict:
        """Flat ROS parameter dict: ``{'right_stance.H': [...], ..., 'k0': ..., 'k1': ..., 'output_degree': D}``."""
        out = {"k0": self.k0, "k1": self.k1, "output_degree": self.output_degree, "impact_correction": self.impact_correction}
        for st_name in ("right_stance", "left_stance"):
            sg = getattr(self, st_name)
            out[f"{st_name}.H"] = [float(v) for v in sg.H.ravel()]
            if self.subsystem == "prosthesis":
                out[f"{st_name}.H_imu"] = [float(v) for v in sg.H_imu.ravel()]
        return out

    @classmethod
    def from_parameters(cls, subsystem: str, params: dict) -> "LocalGains":
        """Inverse of :meth:`to_parameters`; raises :class:`ParameterError` naming a missing or bad key.

        ``output_degree`` and ``impact_correction`` may be left out (then 0: the files written before they
        existed load unchanged).
        """
        names = cls.parameter_names(subsystem)
        unknown = sorted(set(params) - set(names))
        if unknown:
            raise ParameterError(f"unknown {subsystem} controller parameter(s) {unknown}; known: {sorted(names)}")
        missing = sorted(set(names) - set(params) - {"output_degree", "impact_correction"})
        if missing:
            raise ParameterError(f"missing {subsystem} controller parameter(s) {missing}")
        stances = {}
        for st_name in ("right_stance", "left_stance"):
            imu = params.get(f"{st_name}.H_imu", [])
            stances[st_name] = StanceGains(params[f"{st_name}.H"], imu)
        return cls(subsystem, stances["right_stance"], stances["left_stance"], params["k0"], params["k1"],
                   params.get("output_degree", 0), params.get("impact_correction", 0.0))

    @staticmethod
    def parameter_names(subsystem: str) -> tuple[str, ...]:
        names = ["k0", "k1", "output_degree", "impact_correction", "right_stance.H", "left_stance.H"]
        if subsystem == "prosthesis":
            names += ["right_stance.H_imu", "left_stance.H_imu"]
        return tuple(names)

    def with_changes(self, **params) -> "LocalGains":
        """A copy with some ROS parameters replaced (validated as a whole)."""
        merged = self.to_parameters()
        merged.update(params)
        return LocalGains.from_parameters(self.subsystem, merged)


# --- the paper's parameter vector xi ------------------------------------------------------------------


def xi_from_gains(human: LocalGains, prosthesis: LocalGains) -> np.ndarray:
    """Stack the output matrices into xi ((D + 1) * 78,): per Bezier coefficient j = 0..D, per stance
    (right, left): H_1^(j), H_2^(j), Hhat_2^(j) row-major (D = 0: the paper's 78)."""
    if human.output_degree != prosthesis.output_degree:
        raise ParameterError(
            f"the human gains have output_degree {human.output_degree} and the prosthesis gains "
            f"{prosthesis.output_degree}; xi needs one degree for both (see elevate_xi)"
        )
    degree = human.output_degree
    parts = []
    for j in range(degree + 1):
        for stance in (Stance.RIGHT, Stance.LEFT):
            h, p = human.for_stance(stance), prosthesis.for_stance(stance)
            pick = (lambda a: a) if degree == 0 else (lambda a: a[j])  # noqa: E731
            parts += [pick(h.H).ravel(), pick(p.H).ravel(), pick(p.H_imu).ravel()]
    return np.concatenate(parts)


def gains_from_xi(xi, *, k0: float = DEFAULT_K0, k1: float = DEFAULT_K1, degree: int | None = None,
                  impact_correction: float = 0.0) -> tuple[LocalGains, LocalGains]:
    """Inverse of :func:`xi_from_gains` (the PD gains and the impact correction are not part of xi).

    The output degree is read from the length of xi ((D + 1) * 78); pass ``degree`` to insist on one.
    """
    xi = np.asarray(xi, dtype=float)
    if xi.ndim != 1:
        raise ParameterError(f"xi must be a vector of (D + 1) * {N_XI} values, got shape {xi.shape}")
    found = degree_of_xi(xi)
    if degree is not None and found != check_degree(degree, "degree"):
        raise ParameterError(f"xi must have shape ({n_xi(degree)},) for output degree {degree}, got {xi.shape}")
    n1 = HUMAN.nu * HUMAN.nq
    n2 = PROSTHESIS.nu * PROSTHESIS.nq
    n3 = PROSTHESIS.nu * N_PSI
    coeff = xi.reshape(found + 1, 2, N_XI_PER_STANCE)
    hum, pro = {}, {}
    for j, st_name in enumerate(("right_stance", "left_stance")):
        block = coeff[:, j]  # (D + 1, 39)
        H1 = block[:, :n1].reshape(-1, HUMAN.nu, HUMAN.nq)
        H2 = block[:, n1 : n1 + n2].reshape(-1, PROSTHESIS.nu, PROSTHESIS.nq)
        Hh = block[:, n1 + n2 : n1 + n2 + n3].reshape(-1, PROSTHESIS.nu, N_PSI)
        if found == 0:
            H1, H2, Hh = H1[0], H2[0], Hh[0]
        hum[st_name] = StanceGains(H1, np.zeros(H1.shape[:-1] + (0,)))
        pro[st_name] = StanceGains(H2, Hh)
    return (
        LocalGains("human", hum["right_stance"], hum["left_stance"], k0, k1, found, impact_correction),
        LocalGains("prosthesis", pro["right_stance"], pro["left_stance"], k0, k1, found, impact_correction),
    )


def output_rows(subsystem: Subsystem, rows) -> np.ndarray:
    """H (m, n_i) whose row k sums the local coordinates named in ``rows[k]`` (unit weights).

    ``output_rows(HUMAN, [("torso_roll", "right_hip_roll"), ...])`` is the absolute thigh roll, etc.
    Names are :data:`biped_core.layout.COORDINATE_NAMES` of the subsystem's own coordinates.
    """
    names = subsystem.coordinate_names
    H = np.zeros((len(rows), subsystem.nq))
    for k, row in enumerate(rows):
        for name in row:
            if name not in names:
                raise ParameterError(f"{name!r} is not a coordinate of the {subsystem.name} subsystem; use one of {names}")
            H[k, names.index(name)] += 1.0
    return H


#: xi0, human, own stance: the stance hip keeps the trunk upright (torso roll, torso pitch, knee).
HUMAN_TORSO_OUTPUTS = (("torso_roll",), ("torso_pitch",), ("right_knee",))
#: xi0, human, own swing: the thigh placed in space (absolute thigh roll and pitch, knee).
HUMAN_THIGH_OUTPUTS = (("torso_roll", "right_hip_roll"), ("torso_pitch", "right_hip_pitch"), ("right_knee",))


def initial_gains(*, k0: float = DEFAULT_K0, k1: float = DEFAULT_K1) -> tuple[LocalGains, LocalGains]:
    """xi0 "from physical intuition", the usual virtual-constraint choice for a 3D walker.

    Human, own stance (right stance): the stance hip keeps the trunk upright -- torso roll and pitch
    and the right knee (:data:`HUMAN_TORSO_OUTPUTS`). Own swing (left stance): the swing thigh is
    placed in space -- absolute thigh roll (torso roll + hip roll), absolute thigh pitch (torso pitch +
    hip pitch) and the knee (:data:`HUMAN_THIGH_OUTPUTS`). Prosthesis: its own joint angles in both
    phases, H_2 = I, Hhat_2 = 0 (a prosthesis has no trunk sensor). rho(A(xi0)) = 3.89 on the shipped
    gait (a complex dominant pair, as the paper's 1.7253 is); the earlier choice, both controllers
    tracking their own joints, had 19.35 (``python bench/handover.py`` scans 100 such choices).
    """
    none = np.zeros((HUMAN.nu, 0))
    pro = StanceGains(np.eye(PROSTHESIS.nu), np.zeros((PROSTHESIS.nu, N_PSI)))
    return (
        LocalGains("human", StanceGains(output_rows(HUMAN, HUMAN_TORSO_OUTPUTS), none),
                   StanceGains(output_rows(HUMAN, HUMAN_THIGH_OUTPUTS), none), k0, k1),
        LocalGains("prosthesis", pro, pro, k0, k1),
    )
