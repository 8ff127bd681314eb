"""The "physically intuitive" initial output matrices of the biped (what each local controller regulates).

Shared by ``bench/handover.py`` (how unstable an intuitive start is) and ``bench/intuitive_starts.py``
(whether the tuner stabilizes every one of them). Each human controller's three outputs per stance are
a roll output, a pitch output and the knee, chosen from five families; each prosthesis controller
tracks its own joints or replaces the hip roll by the absolute thigh roll of its IMU: 5 x 5 x 2 x 2 =
100 combinations (own stance / own swing for each controller).
"""

from __future__ import annotations

import itertools

import numpy as np

#: Output families of the human controller (rows: roll, pitch, knee; names of biped_core.layout).
HUMAN_KINDS = ("joints", "torso", "thigh", "torso-roll", "thigh-roll")
#: Output families of the prosthesis controller.
PROSTHESIS_KINDS = ("joints", "thigh-roll")


def _human(kind):
    from biped_core.gains import HUMAN_THIGH_OUTPUTS, HUMAN_TORSO_OUTPUTS, output_rows
    from biped_core.layout import HUMAN

    roll, pitch = {
        "joints": (("right_hip_roll",), ("right_hip_pitch",)),  # the right leg's own joint angles
        "torso": HUMAN_TORSO_OUTPUTS[:2],  # torso roll and pitch (the stance hip keeps the trunk upright)
        "thigh": HUMAN_THIGH_OUTPUTS[:2],  # absolute thigh roll and pitch (torso + hip)
        "torso-roll": (("torso_roll",), ("right_hip_pitch",)),  # torso roll, hip pitch
        "thigh-roll": (("torso_roll", "right_hip_roll"), ("right_hip_pitch",)),  # absolute thigh roll, hip pitch
    }[kind]
    return output_rows(HUMAN, (roll, pitch, ("right_knee",)))


def _prosthesis(kind):
    from biped_core.layout import IMU_ANGLE_NAMES, N_PSI, PROSTHESIS

    H, Hh = np.eye(3), np.zeros((3, N_PSI))
    if kind == "thigh-roll":  # absolute thigh roll from the left thigh IMU instead of the hip roll joint
        H[0, PROSTHESIS.coordinate_names.index("left_hip_roll")] = 0.0
        Hh[0, IMU_ANGLE_NAMES.index("left_thigh_roll")] = 1.0
    return H, Hh


def intuitive_starts(k0: float | None = None, k1: float | None = None) -> list[tuple[str, np.ndarray]]:
    """All 100 intuitive starts as ``(label, xi0)`` with xi0 of shape (78,), in a fixed order.

    ``k0``, ``k1``: PD gains of the output dynamics (default: those of :func:`biped_core.gains.initial_gains`).
    """
    from biped_core.gains import LocalGains, StanceGains, initial_gains, xi_from_gains

    if k0 is None or k1 is None:
        ref = initial_gains()[0]
        k0 = ref.k0 if k0 is None else k0
        k1 = ref.k1 if k1 is None else k1
    z = np.zeros((3, 0))
    out = []
    for hs, hw, ps, pw in itertools.product(HUMAN_KINDS, HUMAN_KINDS, PROSTHESIS_KINDS, PROSTHESIS_KINDS):
        hum = LocalGains("human", StanceGains(_human(hs), z), StanceGains(_human(hw), z), k0, k1)
        pro = LocalGains("prosthesis", StanceGains(*_prosthesis(ps)), StanceGains(*_prosthesis(pw)), k0, k1)
        out.append((f"human {hs} (own stance) / {hw} (own swing); prosthesis {ps} / {pw}", xi_from_gains(hum, pro)))
    return out


def intuitive_scan(lin) -> list[tuple[float, str]]:
    """rho(A(xi0)) of every intuitive start with a regular decoupling matrix; sorted, smallest first."""
    from biped_core.poincare import jacobian

    out = []
    for label, xi in intuitive_starts():
        try:
            rho = jacobian(lin, xi).spectral_radius
        except (ValueError, np.linalg.LinAlgError):  # a singular decoupling matrix along the orbit
            continue
        out.append((float(rho), label))
    return sorted(out)
