"""Verification of a gait through the full nonlinear hybrid model, and its pictures."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from .closed_loop import decentralized_controller
from .gait import Gait
from .kinematics import phase
from .layout import ACTUATED_IDX, NQ, NX, Stance
from .model import GRAVITY, BipedModel
from .simulate import SimOptions, simulate

#: Integrator tolerance of the check: the orbit is unstable under xi0 (rho > 1), so the re-simulation
#: amplifies integration error by at most ~max ||A^k||; 1e-12 keeps the periodicity residual near 1e-10.
CHECK_RTOL = 1e-12


@dataclass(frozen=True)
class GaitCheck:
    """Figures of a gait re-simulated through the full model (two steps from x*).

    Attributes
    ----------
    n_states : int
    speed_mps : float
        Total forward distance over total time.
    periodicity_residual : float
        ||P(x*) - x*||_inf after the two steps.
    min_normal_force_n, max_friction_ratio : float
    cmt : float
        Positive mechanical work of the six joints per weight and distance.
    theta_monotonic : bool
        dtheta/dt > 0 at every sample of both stance phases.
    step_periods_s, step_lengths_m, step_widths_m : list of float
    max_abs_torque_nm : float
    min_swing_clearance_m : float
        Lowest swing-foot height between 15 % and 85 % of each step.
    min_kinetic_energy_j : float
        J. The smallest kinetic energy of the whole robot along the orbit (every sample of the two
        re-simulated steps).
    step_up_energy_height_m : float
        m. ``min_kinetic_energy_j / (m g)``: the ground step up whose potential energy m g h equals that
        smallest kinetic energy. A scale, not a bound (the joints do work within a step): a step up
        higher than this needs the actuators to add energy that the fixed orbit does not plan for.
    """

    n_states: int
    speed_mps: float
    periodicity_residual: float
    min_normal_force_n: float
    max_friction_ratio: float
    cmt: float
    theta_monotonic: bool
    step_periods_s: list
    step_lengths_m: list
    step_widths_m: list
    max_abs_torque_nm: float
    min_swing_clearance_m: float
    min_kinetic_energy_j: float
    step_up_energy_height_m: float

    def as_dict(self) -> dict:
        return asdict(self)


def check_gait(model: BipedModel, gait: Gait, controller=None) -> GaitCheck:
    """Re-simulate the two steps of ``gait`` from x* with the decentralized controllers at xi0.

    The controller (default: :func:`~biped_core.closed_loop.decentralized_controller` with xi0) vanishes
    on the orbit, so a periodic orbit is reproduced up to integration and interpolation error.
    """
    from .dynamics import energies
    from .kinematics import swing_height

    ctrl = controller or decentralized_controller(model, gait)
    res = simulate(model, gait.x_star, ctrl, 2, options=SimOptions(rtol=CHECK_RTOL, atol=CHECK_RTOL))
    ws = model.create_workspace()
    t, x, u, st = res.t, res.x, res.u, res.stance
    dth = np.array([phase(model, ws, xi, Stance(s))[1] for xi, s in zip(x, st)])
    power = np.abs(u * x[:, NQ:][:, list(ACTUATED_IDX)]).sum(axis=1)
    work = float(np.trapezoid(power, t))
    lengths = [float(s.step_vector[0]) for s in res.steps]
    widths = [float(abs(s.step_vector[1])) for s in res.steps]
    periods = [float(s.t_impact - s.t_start) for s in res.steps]
    clear = []
    for s in res.steps:
        m = (t > s.t_start + 0.15 * (s.t_impact - s.t_start)) & (t < s.t_start + 0.85 * (s.t_impact - s.t_start))
        clear += [swing_height(model, ws, xi[:NQ], s.stance) for xi in x[m]]
    kinetic = min(energies(model, ws, xi, Stance(s))[0] for xi, s in zip(x, st))
    return GaitCheck(
        n_states=NX,
        speed_mps=float(sum(lengths) / sum(periods)),
        periodicity_residual=float(np.abs(res.steps[-1].x_plus - gait.x_star).max()),
        min_normal_force_n=float(res.normal_force.min()),
        max_friction_ratio=float(res.friction_ratio.max()),
        cmt=work / (model.total_mass * GRAVITY * sum(lengths)),
        theta_monotonic=bool(np.all(dth > 0)),
        step_periods_s=periods,
        step_lengths_m=lengths,
        step_widths_m=widths,
        max_abs_torque_nm=float(np.abs(u).max()),
        min_swing_clearance_m=float(min(clear)),
        min_kinetic_energy_j=float(kinetic),
        step_up_energy_height_m=float(kinetic / (model.total_mass * GRAVITY)),
    )


def plot_gait(model: BipedModel, gait: Gait, out_dir) -> list:
    """Write PNGs: joint trajectories, torques, ground reaction forces, stick figures (side/front).

    Returns the list of written paths.
    """
    from pathlib import Path

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .dynamics import contact_force
    from .kinematics import frame_positions
    from .layout import ACTUATED_NAMES, COORDINATE_NAMES

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ws = model.create_workspace()
    T = gait.periods[0]
    t = np.concatenate([gait.step_times(0), T + gait.step_times(1)])
    x = np.concatenate([gait.x_samples[0], gait.x_samples[1]])
    u = np.concatenate([gait.u_samples[0], gait.u_samples[1]])
    stance = np.concatenate([np.zeros(len(gait.t_samples), int), np.ones(len(gait.t_samples), int)])
    paths = []

    fig, axes = plt.subplots(3, 3, figsize=(12, 8), sharex=True)
    for i, ax in enumerate(axes.ravel()):
        ax.plot(t, np.degrees(x[:, i]))
        ax.set_title(COORDINATE_NAMES[i])
        ax.set_ylabel("deg")
        ax.axvline(T, color="0.7", lw=0.8)
    for ax in axes[-1]:
        ax.set_xlabel("t (s)")
    fig.suptitle("Joint trajectories over one gait cycle (right stance, then left stance)")
    fig.tight_layout()
    p = out / "gait_joints.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)

    fig, axes = plt.subplots(2, 3, figsize=(12, 6), sharex=True)
    for i, ax in enumerate(axes.ravel()):
        ax.plot(t, u[:, i])
        ax.set_title(ACTUATED_NAMES[i])
        ax.set_ylabel("N m")
        ax.axvline(T, color="0.7", lw=0.8)
    fig.suptitle("Nominal joint torques u*(t)")
    fig.tight_layout()
    p = out / "gait_torques.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)

    forces = np.array([contact_force(model, ws, xi, ui, Stance(s))[0] for xi, ui, s in zip(x, u, stance)])
    fig, ax = plt.subplots(figsize=(8, 4))
    for k, lab in enumerate(("f_x (forward)", "f_y (lateral)", "f_z (normal)")):
        ax.plot(t, forces[:, k], label=lab)
    ax.axvline(T, color="0.7", lw=0.8)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("N")
    ax.legend()
    ax.set_title("Ground reaction force on the stance foot")
    fig.tight_layout()
    p = out / "gait_grf.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)

    # Stick figures: world positions with the stance foot fixed, the second step shifted by the first.
    fig, (ax_s, ax_f) = plt.subplots(1, 2, figsize=(12, 5))
    offset = np.zeros(3)
    for k in range(2):
        idx = np.linspace(0, len(gait.t_samples) - 1, 6).astype(int)
        for j, i in enumerate(idx):
            xi = gait.x_samples[k][i]
            pos = frame_positions(model, ws, xi[:NQ])
            st_foot = pos["right_foot" if k == 0 else "left_foot"]
            shift = offset - st_foot
            pts = {kk: v + shift for kk, v in pos.items()}
            pelvis = shift
            from .kinematics import rot_zxy

            R = rot_zxy(*xi[:3])
            head = pelvis + R @ np.array([0.0, 0.0, model.segments["torso"].com[2] * 2.2])
            shade = 0.25 + 0.6 * j / len(idx)
            for side, col in (("right", (0.8, 0.2, 0.2)), ("left", (0.2, 0.3, 0.8))):
                knee = _knee_position(model, ws, xi[:NQ], side) + shift
                chain = np.array([pts[f"{side}_hip"], knee, pts[f"{side}_foot"]])
                c = tuple(min(1, v * (0.5 + shade)) for v in col)
                ax_s.plot(chain[:, 0], chain[:, 2], color=c)
                ax_f.plot(chain[:, 1], chain[:, 2], color=c)
            trunk = np.array([pts["right_hip"], pts["left_hip"]])
            ax_s.plot([pelvis[0], head[0]], [pelvis[2], head[2]], color=(0.2, 0.2, 0.2, shade))
            ax_f.plot(trunk[:, 1], trunk[:, 2], color=(0.2, 0.2, 0.2, shade))
            ax_f.plot([pelvis[1], head[1]], [pelvis[2], head[2]], color=(0.2, 0.2, 0.2, shade))
        step = frame_positions(model, ws, gait.x_samples[k][-1][:NQ])
        sv = step["left_foot"] - step["right_foot"] if k == 0 else step["right_foot"] - step["left_foot"]
        offset = offset + sv
    for ax, lab in ((ax_s, "x forward (m)"), (ax_f, "y left (m)")):
        ax.set_aspect("equal")
        ax.axhline(0, color="k", lw=0.8)
        ax.set_xlabel(lab)
        ax.set_ylabel("z (m)")
    ax_s.set_title("Side view, two steps (red right leg, blue left leg)")
    ax_f.set_title("Front view")
    fig.tight_layout()
    p = out / "gait_stick_figure.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)
    return paths


def _knee_position(model, ws, q, side):
    import pinocchio as pin

    from .dynamics import pin_q

    pm, data = model.pin_model, ws.data
    pin.forwardKinematics(pm, data, pin_q(q))
    return data.oMi[model.knee_joint[Stance.RIGHT if side == "right" else Stance.LEFT]].translation.copy()
