"""Parameters of the decentralized controllers: output matrices per stance phase and PD gains.

The paper's xi in R^78: for each stance phase (right, then left) the 39 entries
``H_1 (3x6) | H_2 (3x3) | Hhat_2 (3x4)``, each matrix row-major. ``Hhat_1 = 0`` (the human has no IMUs).

ROS parameter names (and YAML keys) match the attribute names here:
``right_stance.H``, ``right_stance.H_imu``, ``left_stance.H``, ``left_stance.H_imu`` (flat row-major
double arrays) and ``k0``, ``k1``. The human controller has no ``*.H_imu``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import ParameterError
from .layout import HUMAN, N_PSI, PROSTHESIS, Stance, Subsystem

N_XI_PER_STANCE = HUMAN.nu * HUMAN.nq + PROSTHESIS.nu * PROSTHESIS.nq + PROSTHESIS.nu * N_PSI  # 39
N_XI = 2 * N_XI_PER_STANCE  # 78

#: Bounds on every output-matrix entry (dimensionless: rad per rad). Far outside any useful gain; it
#: only rejects absurd sets that would make the decoupling matrix numerically meaningless.
H_ENTRY_BOUND = 1e3
#: Bounds of the PD gains of the output dynamics ddy + k1 dy + k0 y = 0.
#: The default gains of the output dynamics ddy + k1 dy + k0 y = 0: k0 (1/s^2) and k1 (1/s), critically
#: damped (k1^2 = 4 k0), a time constant of 2/k1 = 33 ms.
DEFAULT_K0, DEFAULT_K1 = 900.0, 60.0
K0_BOUNDS = (1.0, 1e6)  # 1/s^2
K1_BOUNDS = (0.1, 2e3)  # 1/s


def _matrix(name: str, value, shape: tuple[int, int]) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 1 and arr.size == shape[0] * shape[1]:
        arr = arr.reshape(shape)
    if arr.shape != shape:
        raise ParameterError(
            f"{name} must be a {shape[0]}x{shape[1]} matrix (or {shape[0] * shape[1]} row-major values), "
            f"got shape {np.shape(value)}"
        )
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
    H : (m_i, n_i) array
        Weights of the local configuration error q_i - q_d,i(theta).
    H_imu : (m_i, 4) array
        Weights of the IMU-angle error psi - psi_d(theta) (prosthesis); shape (m_i, 0) for the human.
    """

    H: np.ndarray
    H_imu: np.ndarray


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
    """

    subsystem: str
    right_stance: StanceGains
    left_stance: StanceGains
    k0: float = DEFAULT_K0
    k1: float = DEFAULT_K1

    def __post_init__(self):
        if self.subsystem not in ("human", "prosthesis"):
            raise ParameterError(f"subsystem must be 'human' or 'prosthesis', got {self.subsystem!r}")
        sub = HUMAN if self.subsystem == "human" else PROSTHESIS
        n_imu = 0 if self.subsystem == "human" else N_PSI
        for st_name in ("right_stance", "left_stance"):
            sg = getattr(self, st_name)
            H = _matrix(f"{st_name}.H", sg.H, (sub.nu, sub.nq))
            Hi = _matrix(f"{st_name}.H_imu", sg.H_imu, (sub.nu, n_imu)) if n_imu else np.zeros((sub.nu, 0))
            object.__setattr__(self, st_name, StanceGains(H, Hi))
        for name, (lo, hi) in (("k0", K0_BOUNDS), ("k1", K1_BOUNDS)):
            v = getattr(self, name)
            if not (isinstance(v, (int, float, np.floating)) and np.isfinite(v) and lo <= v <= hi):
                raise ParameterError(f"{name} = {v!r} must be a finite number in [{lo:g}, {hi:g}]")
            object.__setattr__(self, name, float(v))

    def for_stance(self, stance: Stance) -> StanceGains:
        return self.right_stance if Stance(stance) is Stance.RIGHT else self.left_stance

    # --- ROS parameter form -------------------------------------------------------------------------

    def to_parameters(self) -> dict:
        """Flat ROS parameter dict: ``{'right_stance.H': [...], ..., 'k0': ..., 'k1': ...}``."""
        out = {"k0": self.k0, "k1": self.k1}
        for st_name in ("right_stance", "left_stance"):
            sg = getattr(self, st_name)
            out[f"{st_name}.H"] = [float(v) for v in sg.H.ravel()]
            if self.subsystem == "prosthesis":
                out[f"{st_name}.H_imu"] = [float(v) for v in sg.H_imu.ravel()]
        return out

    @classmethod
    def from_parameters(cls, subsystem: str, params: dict) -> "LocalGains":
        """Inverse of :meth:`to_parameters`; raises :class:`ParameterError` naming a missing or bad key."""
        names = cls.parameter_names(subsystem)
        unknown = sorted(set(params) - set(names))
        if unknown:
            raise ParameterError(f"unknown {subsystem} controller parameter(s) {unknown}; known: {sorted(names)}")
        missing = sorted(set(names) - set(params))
        if missing:
            raise ParameterError(f"missing {subsystem} controller parameter(s) {missing}")
        stances = {}
        for st_name in ("right_stance", "left_stance"):
            imu = params.get(f"{st_name}.H_imu", [])
            stances[st_name] = StanceGains(params[f"{st_name}.H"], imu)
        return cls(subsystem, stances["right_stance"], stances["left_stance"], params["k0"], params["k1"])

    @staticmethod
    def parameter_names(subsystem: str) -> tuple[str, ...]:
        names = ["k0", "k1", "right_stance.H", "left_stance.H"]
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
    """Stack the output matrices into xi (78,): per stance (right, left): H_1, H_2, Hhat_2 row-major."""
    parts = []
    for stance in (Stance.RIGHT, Stance.LEFT):
        parts += [
            human.for_stance(stance).H.ravel(),
            prosthesis.for_stance(stance).H.ravel(),
            prosthesis.for_stance(stance).H_imu.ravel(),
        ]
    return np.concatenate(parts)


def gains_from_xi(xi, *, k0: float = DEFAULT_K0, k1: float = DEFAULT_K1) -> tuple[LocalGains, LocalGains]:
    """Inverse of :func:`xi_from_gains` (the PD gains are not part of xi)."""
    xi = np.asarray(xi, dtype=float)
    if xi.shape != (N_XI,):
        raise ParameterError(f"xi must have shape ({N_XI},), got {xi.shape}")
    n1 = HUMAN.nu * HUMAN.nq
    n2 = PROSTHESIS.nu * PROSTHESIS.nq
    n3 = PROSTHESIS.nu * N_PSI
    hum, pro = {}, {}
    for j, st_name in enumerate(("right_stance", "left_stance")):
        block = xi[j * N_XI_PER_STANCE : (j + 1) * N_XI_PER_STANCE]
        hum[st_name] = StanceGains(block[:n1].reshape(HUMAN.nu, HUMAN.nq), np.zeros((HUMAN.nu, 0)))
        pro[st_name] = StanceGains(
            block[n1 : n1 + n2].reshape(PROSTHESIS.nu, PROSTHESIS.nq),
            block[n1 + n2 : n1 + n2 + n3].reshape(PROSTHESIS.nu, N_PSI),
        )
    return (
        LocalGains("human", hum["right_stance"], hum["left_stance"], k0, k1),
        LocalGains("prosthesis", pro["right_stance"], pro["left_stance"], k0, k1),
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
