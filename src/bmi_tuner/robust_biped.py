"""The robust tuner (:mod:`bmi_tuner.robust`) applied to the biped's stride map with disturbances.

The system is the section model of :func:`biped_core.disturbances.stride_disturbances`,
``a_{k+1} = A_section a_k + E_section d_k``, in the balanced coordinates of
:class:`bmi_tuner.biped.BipedJacobian` (``a = T a_bal``), with

* the disturbances normalized by their study levels and weighted: ``d = diag(level * weight) d_n``
  (:data:`biped_core.disturbances.CHANNELS`; weight 0 drops a channel), so ``||G||_inf = 1`` means a
  disturbance sequence at the issue's levels moves the section state by as much (l2 over strides) in
  rad and rad/s;
* the performance output z = a, the physical section deviation (C = diag(T) in balanced coordinates),
  counted from the second stride after the disturbance on (``skip_first_stride``, default): the input
  matrix is ``A E`` instead of ``E``, i.e. G = C (zI - A)^{-1} A E. Reason (measured): the ground height
  at the impact that ends a stride moves the next section state by ``D_L f^- / (s_x f^-)``, a term no
  gain can change (the impact map and the guard are fixed), and at the tuned gains it alone is 4.9 of the
  total 6.2 -- an objective with it spends its effort on a floor. What the gains shape is the recovery.

A scenario file (YAML) may set the channel weights, ``rho_max`` and the iteration budget::

    weights: {ground_0: 1.0, ground_1: 1.0, prosthesis_mass: 1.0, human_mass: 1.0, imu_bias: 1.0, torque: 0.0}
    rho_max: 0.5
    max_iter: 20
    trust_radius: 0.05

``imu_bias`` / ``torque`` set all channels of that kind; a full channel name overrides.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from biped_core.disturbances import CHANNEL_NAMES, CHANNELS, DisturbanceLinearization, stride_disturbances
from biped_core.gains import DEFAULT_K0, DEFAULT_K1

from .biped import BipedJacobian
from .errors import BMIOptionError
from .robust import RobustModel, RobustResult, dc_gain, h2_norm, hinf_norm, robust_tune

#: Keys of a scenario file.
SCENARIO_KEYS = ("weights", "skip_first_stride", "max_decoupling_condition", "rho_max", "max_iter", "trust_radius", "ftol", "time_limit")


def channel_weights(weights: dict | None = None) -> np.ndarray:
    """(N_CHANNELS,) weights from a dict of channel names or kinds (``imu_bias``, ``torque``); default 1."""
    w = np.ones(len(CHANNELS))
    for key, value in (weights or {}).items():
        try:
            val = float(value)
        except (TypeError, ValueError):
            raise BMIOptionError(f"weight of {key!r} must be a number >= 0, got {value!r}") from None
        if not np.isfinite(val) or val < 0:
            raise BMIOptionError(f"weight of {key!r} must be a finite number >= 0, got {value!r}")
        hit = [i for i, n in enumerate(CHANNEL_NAMES) if n == key or n.startswith(key + "_")]
        if not hit:
            raise BMIOptionError(f"unknown disturbance channel {key!r}; known: {', '.join(CHANNEL_NAMES)} "
                                 "(or the kinds imu_bias, torque)")
        w[hit] = val
    if not np.any(w > 0):
        raise BMIOptionError("every channel weight is 0: the robust objective would be empty")
    return w


def load_scenarios(path) -> dict:
    """Read and check a scenario YAML file (keys :data:`SCENARIO_KEYS`)."""
    import yaml

    try:
        with open(path) as fh:
            data = yaml.safe_load(fh) or {}
    except FileNotFoundError:
        raise FileNotFoundError(f"scenario file {path} not found; pass an existing YAML file to --scenarios") from None
    if not isinstance(data, dict):
        raise BMIOptionError(f"scenario file {path} must hold a mapping with keys {', '.join(SCENARIO_KEYS)}")
    unknown = sorted(set(data) - set(SCENARIO_KEYS))
    if unknown:
        raise BMIOptionError(f"scenario file {path}: unknown key(s) {unknown}; known: {', '.join(SCENARIO_KEYS)}")
    channel_weights(data.get("weights"))  # validate now
    return data


@dataclass
class BipedRobustSystem:
    """evaluate(xi, sensitivity) -> RobustModel of the biped (balanced section coordinates, scaled d)."""

    dlin: DisturbanceLinearization
    k0: float = DEFAULT_K0
    k1: float = DEFAULT_K1
    weights: np.ndarray = field(default_factory=lambda: np.ones(len(CHANNELS)))
    skip_first_stride: bool = True
    evaluations: int = 0
    seconds: float = 0.0
    impact_correction: float = 0.0

    def __post_init__(self):
        self.bj = BipedJacobian(self.dlin.lin, self.k0, self.k1, impact_correction=self.impact_correction)
        self.T = self.bj.T
        self.scale = np.array([c.level for c in CHANNELS]) * self.weights
        self.cols = np.flatnonzero(self.weights > 0)
        self.C = np.diag(self.T)

    def evaluate(self, xi, sensitivity: bool) -> RobustModel:
        t0 = time.perf_counter()
        r = stride_disturbances(self.dlin, xi, k0=self.k0, k1=self.k1, sensitivity=sensitivity, impact_correction=self.impact_correction)
        T, s, c = self.T, self.scale, self.cols
        A = (r.A_section / T[:, None]) * T[None, :]
        E = (r.E_section / T[:, None])[:, c] * s[c]
        dA = dE = None
        if sensitivity:
            dA = (r.dA_section / T[None, :, None]) * T[None, None, :]
            dE = (r.dE_section / T[None, :, None])[:, :, c] * s[c]
        if self.skip_first_stride:
            if sensitivity:
                dE = dA @ E + A[None] @ dE
            E = A @ E
        self.evaluations += 1
        self.seconds += time.perf_counter() - t0
        return RobustModel(A, E, dA, dE)

    def per_channel(self, xi) -> dict:
        """{channel: {"hinf", "h2", "dc"}} of each weighted channel alone at xi (normalized d)."""
        M = self.evaluate(xi, False)
        out = {}
        for j, ci in enumerate(self.cols):
            Ej = M.E[:, [j]]
            out[CHANNEL_NAMES[ci]] = {"hinf": hinf_norm(M.A, Ej, self.C), "h2": h2_norm(M.A, Ej, self.C), "dc": dc_gain(M.A, Ej, self.C)}
        return out


#: Bound on the condition number of every decoupling matrix D_i(theta) = L_i Gamma_i(theta) along the
#: orbit (an exact constraint of the robust tuner). Why: the linearization does not see D_i's
#: conditioning (its derivative is multiplied by the output error, zero on the orbit), but off the orbit
#: u = u* - D^-1 L (k0 e + k1 de) amplifies errors by it. Measured: without the bound, 12 robust
#: iterations drove the human's left-stance D to cond 1.9e4; those gains commanded 1257 N m and lifted
#: the stance foot in step 3 after the paper's -2 deg/s torso-roll perturbation (the tuned gains: cond
#: <= 62, 76 N m, walking).
MAX_DECOUPLING_CONDITION = 65.0


def decoupling_condition(lin, xi, n_theta: int = 101) -> dict:
    """{(subsystem, stance): max_theta cond(L_i Gamma_i(theta))} for xi (:func:`bmi_tuner.conditioning.decoupling_conditions`)."""
    from .conditioning import decoupling_conditions

    return decoupling_conditions(lin, xi, n_theta)


@dataclass(frozen=True)
class BipedRobustTuning:
    """Outcome of :func:`robust_tune_biped`: the generic result plus per-channel figures before/after."""

    result: RobustResult
    xi0: np.ndarray
    xi: np.ndarray
    channels_initial: dict
    channels_final: dict
    weights: dict
    wall_s: float
    evaluation_s: float
    decoupling_initial: dict = field(default_factory=dict)
    decoupling_final: dict = field(default_factory=dict)


def robust_tune_biped(dlin: DisturbanceLinearization, xi0, *, k0=DEFAULT_K0, k1=DEFAULT_K1, weights: dict | None = None,
                      skip_first_stride: bool = True, max_decoupling_condition: float = MAX_DECOUPLING_CONDITION, rho_max: float = 0.5, max_iter: int = 20, trust_radius: float = 0.05, ftol: float = 1e-3,
                      time_limit: float | None = None, progress=None, verbose=False, impact_correction: float = 0.0) -> BipedRobustTuning:
    """Minimize the biped's H-infinity bound from d (scaled, weighted) to the section state, rho <= rho_max
    (for the law with the post-impact correction when ``impact_correction`` > 0)."""
    t0 = time.perf_counter()
    w = channel_weights(weights)
    sysm = BipedRobustSystem(dlin, k0, k1, w, skip_first_stride, impact_correction=impact_correction)
    xi0 = np.asarray(xi0, dtype=float)
    before = sysm.per_channel(xi0)
    bound = max(float(max_decoupling_condition), 1.0)

    def conditioning(xi):
        worst = max(decoupling_condition(dlin.lin, xi).values())
        return "" if worst <= bound else f"decoupling matrix cond {worst:.3g} > {bound:g}"

    res = robust_tune(sysm.evaluate, xi0, C=sysm.C, rho_max=rho_max, max_iter=max_iter, trust_radius=trust_radius,
                      ftol=ftol, time_limit=time_limit, constraint=conditioning, progress=progress, verbose=verbose)
    after = sysm.per_channel(res.xi)
    key = lambda d: {f"{a}_{b}": v for (a, b), v in d.items()}  # noqa: E731
    return BipedRobustTuning(res, xi0, np.asarray(res.xi), before, after, dict(zip(CHANNEL_NAMES, w.tolist())),
                             time.perf_counter() - t0, sysm.seconds, key(decoupling_condition(dlin.lin, xi0)),
                             key(decoupling_condition(dlin.lin, res.xi)))
