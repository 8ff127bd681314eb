"""Robustness of the decentralized controllers (project issue 8): perturbed 50-step walks of the full
nonlinear model under model mismatch, ground steps, IMU noise, command latency and a slower control rate,
for the TUNED and the INITIAL gains.

    python bench/robustness.py [--workers 2] [--steps 50] [--gains tuned initial] [--readings a b c]
                               [--components 0,1,...,8] [--conditions NAME ...] [--list]
                               [--json ros2_ws/out/robustness.json] [--markdown FILE]
    python bench/robustness.py --set sweep     # further levels, reading (c), tuned gains:
                                               # -> ros2_ws/out/robustness_sweep.json

Every walk starts at the beginning of a right stance. Readings of the paper's perturbation (-2 deg/s
"on the velocity components", section IV-B) as in :mod:`biped_core.verification`:

* (a) one velocity component at a time, at -2 and at +2 deg/s: 9 x 2 = 18 walks per condition
  (``--components`` runs a subset);
* (b) all nine components at -2 deg/s together: 1 walk;
* (c) no perturbation: the walk starts at x* and the condition itself is the only disturbance (the
  response to a ground step, to a mass error, to noise alone). Not in the paper; one walk.

Conditions (:data:`CONDITIONS`; the controllers always keep the NOMINAL gait x*, u*(theta) and the
nominal decoupling matrices, built on the nominal model):

* ``nominal``: the plant is the model the gait was designed on; continuous control (DOP853, rtol 1e-9),
  as in the paper.
* ``sampled_1kHz``: the same with zero-order hold at 1 kHz (what the ROS graph runs): the reference of
  the sampled rows below.
* ``prosthesis_mass_+-20``: mass and inertia of the left thigh + shank (the prosthesis) x 1.2 / x 0.8 in
  the PLANT (``BodyParameters.prosthesis_mass_scale``); ``human_mass_+-10``: torso + right leg x 1.1 /
  x 0.9 (``human_mass_scale``). Continuous control. x* is no longer a fixed point of the plant.
* ``ground_+-1cm``, ``ground_+-2cm``: ONE step at step :data:`GROUND_STEP_INDEX` (a right stance: the
  left, prosthetic foot lands that much higher or lower; the ground stays at the new level afterwards,
  ``SimOptions.ground_heights``). After the step x* is the fixed point again. Continuous control.
* ``imu_noise_0.5`` / ``imu_noise_2``: white Gaussian noise, drawn every control period (1 kHz, sampled
  simulation), on the 4 thigh-IMU angles psi_2 (0.5 / 2 deg, 1 sigma) and the 4 rates dpsi_2 (0.5 / 2
  deg/s) that the prosthesis controller uses (:class:`biped_core.perturbations.NoisyProsthesisImu`);
  joint encoders and the phase are exact. Level: 0.5 deg is the static roll/pitch accuracy of a
  commercial MEMS AHRS (Xsens MTi/MTx user manual MT0100P: static 0.5 deg, dynamic 2 deg RMS), here
  applied as *white* noise, which is pessimistic (a fused orientation error is mostly slow); 0.5 deg/s
  is 5-10x the white rate noise of MEMS gyros at this bandwidth (MPU-6050: 0.05 deg/s total RMS;
  MPU-9250: 0.1 deg/s; Xsens MTi-1: 0.007 deg/s/sqrt(Hz) x sqrt(255 Hz) = 0.11 deg/s). The 2 deg /
  2 deg/s row is the AHRS's dynamic accuracy as white noise: a stress level.
  ``--imu-filter-tau S`` runs the prosthesis's thigh angles through the complementary filter of
  :mod:`biped_core.estimation` (time constant S) in every sampled condition, for every gain set of the
  run (it is part of the controller, not of the gains; the results file records it).
  ``--feedback-torque-limit N`` clips each joint's feedback torque of both controllers at +-N N m
  (:class:`biped_core.controllers.OutputZeroingController`; the feedforward is never clipped), in every
  condition, for every gain set of the run; the results file records it.
* ``latency_{1,2,5}ms``: both controllers' commands applied 1, 2, 5 control periods late at 1 kHz
  (``simulate_sampled(latency_ticks=n)``), on top of the zero-order hold.
* ``prosthesis_latency_{5,10}ms``: only the prosthesis's commands late (its own computer behind a link:
  :class:`biped_core.perturbations.DelayedCommand`), the human's on time; 1 kHz.
* ``control_500Hz``: zero-order hold at 2 ms.

``--set sweep`` runs :data:`SWEEP_CONDITIONS` instead (larger mass errors, ground steps between 1 and 2 cm,
1 deg of noise, longer latencies) to locate where each disturbance alone -- reading (c) -- breaks the
tuned walk.

Measured per walk, on the Poincare section (start of each right stance; the exact post-impact states
the simulator recorded; K = steps / 2 + 1 states with the initial one):

* steps walked without falling (and the reason of a fall);
* d_k = ||x_k - x*|| and s_k = ||x_{k+1} - x_k|| (Euclidean over the 18 states, rad and rad/s);
* rho_d, rho_s: contraction rate per stride, exp(slope) of the least-squares line through log d_k
  (log s_k) -- :func:`biped_core.stride_analysis.fit_contraction` with a transient of
  :data:`TRANSIENT` strides (the tuned map's transient growth peaks at stride 1-2) and the fit ended
  at the first stride within :data:`FLOOR_FACTOR` x the floor. Floors: :data:`NUM_FLOOR` (the DOP853
  tolerance) for continuous control; for sampled control s_k never goes below the jitter of the hold
  (the impacts do not fall on the control grid) and the noise, so its floor is the median of its last
  :data:`TAIL` strides, with a factor :data:`TAIL_FLOOR_FACTOR`. For the ground steps the fit starts at
  the first stride the step changes.
* The table's rho is rho_d where x* is still the fixed point (``nominal``, ``ground_*``) and rho_s
  (convergence to a nearby periodic walk) everywhere else; d_K (the final deviation from x*) is given
  for every walk: for mismatch it is the distance of the nearby walk from x*.

The tables go to stdout (markdown); everything (each walk's d_k, s_k, fits, wall time) to ``--json``.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from campaign import CampaignError, ResultsFile, add_arguments, identity_seed, job_key, pending, progress_line, run_jobs  # noqa: E402

from biped_core.provenance import git_commit  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
DEFAULT_JSON = REPO / "ros2_ws" / "out" / "robustness.json"
TUNED_YAML = REPO / "ros2_ws" / "config" / "tuned.yaml"
ROBUST_YAML = REPO / "ros2_ws" / "config" / "robust.yaml"

#: Integrator tolerance of the continuous walks (as biped_core.verification.WALK_RTOL).
WALK_RTOL = 1e-9
#: Deviation floor of a continuous walk at that tolerance.
NUM_FLOOR = 1e-9
FLOOR_FACTOR = 10.0
#: Strides at the end of a sampled walk whose median stride difference is its floor.
TAIL = 10
TAIL_FLOOR_FACTOR = 3.0
#: Strides skipped at the start of every fit.
TRANSIENT = 2
#: The ground step: step 20 (right stance; the prosthetic foot lands on the new level), stride 10.
GROUND_STEP_INDEX = 20
AMPLITUDE_DEG_S = 2.0


@dataclass(frozen=True)
class Condition:
    """One row of the table: the plant, the simulation and the disturbance (see the module docstring)."""

    name: str
    label: str
    prosthesis_mass_scale: float = 1.0
    human_mass_scale: float = 1.0
    sampled: bool = False
    dt: float = 1e-3
    latency_ticks: int = 0
    prosthesis_delay_ticks: int = 0
    ground_height_m: float = 0.0
    imu_angle_deg: float = 0.0
    imu_rate_deg_s: float = 0.0
    terrain_m: float = 0.0  # > 0: every step lands U(-terrain_m, terrain_m) above the previous patch (seeded)

    @property
    def exact_orbit(self) -> bool:
        """x* is still the plant's fixed point (after the event): rho_d is the rate."""
        return not self.sampled and self.prosthesis_mass_scale == 1.0 and self.human_mass_scale == 1.0 and not self.terrain_m

    @property
    def first_stride(self) -> int:
        from biped_core.perturbations import first_affected_stride

        return first_affected_stride(GROUND_STEP_INDEX) if self.ground_height_m else 0

    @property
    def simulation(self) -> str:
        return f"ZOH {1 / self.dt:g} Hz" if self.sampled else "continuous"


CONDITIONS = [
    Condition("nominal", "nominal"),
    Condition("sampled_1kHz", "nominal, sampled 1 kHz", sampled=True),
    Condition("prosthesis_mass_+20", "prosthesis mass +20 %", prosthesis_mass_scale=1.2),
    Condition("prosthesis_mass_-20", "prosthesis mass -20 %", prosthesis_mass_scale=0.8),
    Condition("human_mass_+10", "human mass +10 %", human_mass_scale=1.1),
    Condition("human_mass_-10", "human mass -10 %", human_mass_scale=0.9),
    Condition("ground_+1cm", "ground step +1 cm", ground_height_m=0.01),
    Condition("ground_-1cm", "ground step -1 cm", ground_height_m=-0.01),
    Condition("ground_+2cm", "ground step +2 cm", ground_height_m=0.02),
    Condition("ground_-2cm", "ground step -2 cm", ground_height_m=-0.02),
    Condition("imu_noise_0.5", "IMU noise 0.5 deg, 0.5 deg/s", sampled=True, imu_angle_deg=0.5, imu_rate_deg_s=0.5),
    Condition("imu_noise_2", "IMU noise 2 deg, 2 deg/s", sampled=True, imu_angle_deg=2.0, imu_rate_deg_s=2.0),
    Condition("latency_1ms", "latency 1 ms (both)", sampled=True, latency_ticks=1),
    Condition("latency_2ms", "latency 2 ms (both)", sampled=True, latency_ticks=2),
    Condition("latency_5ms", "latency 5 ms (both)", sampled=True, latency_ticks=5),
    Condition("prosthesis_latency_5ms", "latency 5 ms (prosthesis only)", sampled=True, prosthesis_delay_ticks=5),
    Condition("prosthesis_latency_10ms", "latency 10 ms (prosthesis only)", sampled=True, prosthesis_delay_ticks=10),
    Condition("control_500Hz", "control at 500 Hz", sampled=True, dt=2e-3),
    # issue 17: a landing height at EVERY step, uniform in +/-2 cm relative to the previous patch, seeded
    # (reading (c) runs --seeds of them); continuous control
    Condition("terrain_2cm", "terrain +/-2 cm every step", terrain_m=0.02),
]

#: Further levels, to find where each disturbance breaks the walk (``--set sweep``: reading (c), tuned gains).
SWEEP_CONDITIONS = [
    # Levels beyond the main set's, where the tuned gains of the shipped xi0 start to fail (the main
    # set's +/-20 % prosthesis, +/-10 % human, 1 cm ground, 0.5 deg noise and 10 ms prosthesis latency
    # all walk in reading (c)).
    *(Condition(f"prosthesis_mass_{p:+d}", f"prosthesis mass {p:+d} %", prosthesis_mass_scale=1 + p / 100) for p in (30, -30, 40, -40)),
    *(Condition(f"human_mass_{p:+d}", f"human mass {p:+d} %", human_mass_scale=1 + p / 100) for p in (20, -20, 30, -30)),
    *(Condition(f"ground_{m:+d}mm", f"ground step {m:+d} mm", ground_height_m=m / 1000) for m in (12, -12, 15, -15, 17, 19, -25)),
    Condition("imu_noise_1", "IMU noise 1 deg, 1 deg/s", sampled=True, imu_angle_deg=1.0, imu_rate_deg_s=1.0),
    Condition("latency_10ms", "latency 10 ms (both)", sampled=True, latency_ticks=10),
    Condition("prosthesis_latency_20ms", "latency 20 ms (prosthesis only)", sampled=True, prosthesis_delay_ticks=20),
]
SETS = {"main": CONDITIONS, "sweep": SWEEP_CONDITIONS}
CONDITION_BY_NAME = {c.name: c for c in CONDITIONS + SWEEP_CONDITIONS}
assert len(CONDITION_BY_NAME) == len(CONDITIONS) + len(SWEEP_CONDITIONS), "condition names must be unique"


# --- one walk (in a worker) -------------------------------------------------------------------------

_W: dict = {}


def _init_worker(tuned_path: str, robust_path: str = str(ROBUST_YAML), subject_path=None, gait_path=None,
                 plant_subject_path=None, imu_filter_tau: float = 0.0, feedback_torque_limit: float = 0.0):
    from biped_core.controllers import orbit_decoupling
    from biped_core.gait import Gait
    from biped_core.model import build_model
    from biped_core.subject import subject_or_default

    _W["subject"] = subject_or_default(subject_path)
    _W["plant_subject"] = subject_or_default(plant_subject_path) if plant_subject_path else _W["subject"]
    _W["model"] = build_model(_W["subject"])
    _W["gait"] = Gait.load(gait_path)
    _W["dec"] = orbit_decoupling(_W["model"], _W["gait"])
    _W["tuned_path"] = tuned_path
    _W["robust_path"] = robust_path
    _W["plants"] = {}
    _W["imu_filter_tau"] = float(imu_filter_tau)
    _W["feedback_torque_limit"] = float(feedback_torque_limit)


def _gains(name: str):
    from biped_core.gains import initial_gains
    from biped_core.gains_io import load_gains_yaml

    if name == "robust":
        return load_gains_yaml(_W["robust_path"])
    return load_gains_yaml(_W["tuned_path"]) if name == "tuned" else initial_gains()


def _plant(cond: Condition):
    from biped_core.model import build_model

    key = (cond.prosthesis_mass_scale, cond.human_mass_scale)
    if key not in _W["plants"]:
        subject = _W["plant_subject"]
        _W["plants"][key] = build_model(subject.body_parameters(prosthesis_mass_scale=key[0], human_mass_scale=key[1]),
                                        subject=subject)
    return _W["plants"][key]


def _fit(values, floor, factor, start):
    from biped_core.stride_analysis import fit_contraction

    v = np.asarray(values, float)[start:]
    fl = np.full(v.shape, floor)
    return fit_contraction(v, fl, transient=TRANSIENT, floor_factor=factor).as_dict()


def section_metrics(states: np.ndarray, x_star: np.ndarray, cond: Condition) -> dict:
    """d_k, s_k and both fits of one walk's section states (see the module docstring)."""
    from biped_core.perturbations import stride_differences

    d = np.linalg.norm(states - x_star, axis=1)
    s = stride_differences(states)
    first = cond.first_stride
    if cond.sampled:
        s_floor = float(np.median(s[-TAIL:])) if s.size >= TAIL else NUM_FLOOR
        s_factor = TAIL_FLOOR_FACTOR
    else:
        s_floor, s_factor = NUM_FLOOR, FLOOR_FACTOR
    fit_d = _fit(d, NUM_FLOOR, FLOOR_FACTOR, first) if cond.exact_orbit else None
    fit_s = _fit(s, s_floor, s_factor, max(first - 1, 0))
    fit = fit_d if cond.exact_orbit else fit_s
    return {
        "deviation": [float(v) for v in d],
        "stride_difference": [float(v) for v in s],
        "fit_d": fit_d,
        "fit_s": fit_s,
        "s_floor": s_floor,
        "rate": fit["rate"],
        "rate_of": "d" if cond.exact_orbit else "s",
        "final_deviation": float(d[-1]),
        "peak_deviation": float(d.max()),
        "final_stride_difference": float(s[-1]) if s.size else None,
    }


def run_walk(job: tuple) -> dict:
    """One walk: ``(condition name, gains name, reading, component, amplitude deg/s, steps, seed)``."""
    import dataclasses

    from biped_core.closed_loop import decentralized_controller
    from biped_core.estimation import ComplementaryFilter, FilteredProsthesis
    from biped_core.layout import PROSTHESIS
    from biped_core.perturbations import (
        DelayedCommand,
        ImuAngleNoise,
        NoisyProsthesisImu,
        ground_step,
        impact_section_states,
    )
    from biped_core.simulate import SimOptions, simulate, simulate_sampled
    from biped_core.verification import perturbed_state

    cname, gname, reading, comp, amp, n_steps, seed = job
    cond = CONDITION_BY_NAME[cname]
    model, gait = _W["model"], _W["gait"]
    h, p = _gains(gname)
    ctrl = decentralized_controller(model, gait, h, p, decoupling=_W["dec"],  # nominal model: nominal decoupling
                                    feedback_torque_limit=_W.get("feedback_torque_limit", 0.0))
    tau = _W.get("imu_filter_tau", 0.0)
    if tau and cond.sampled:  # the filter needs one call per control period: sampled conditions only
        ctrl = dataclasses.replace(ctrl, prosthesis=FilteredProsthesis(ctrl.prosthesis, ComplementaryFilter(tau, cond.dt)))
    if cond.imu_angle_deg or cond.imu_rate_deg_s:
        ctrl = NoisyProsthesisImu(ctrl, ImuAngleNoise.from_degrees(cond.imu_angle_deg, cond.imu_rate_deg_s, seed))
    if cond.prosthesis_delay_ticks:
        ctrl = DelayedCommand(ctrl, PROSTHESIS, cond.prosthesis_delay_ticks)
    plant = _plant(cond)
    x0 = perturbed_state(gait, comp, amp)
    ground = ground_step(GROUND_STEP_INDEX, cond.ground_height_m) if cond.ground_height_m else ()
    if cond.terrain_m:
        ground = tuple(float(h) for h in np.random.default_rng(seed).uniform(-cond.terrain_m, cond.terrain_m, n_steps))
    t0 = time.perf_counter()
    if cond.sampled:
        res = simulate_sampled(plant, x0, ctrl, n_steps, dt=cond.dt, options=SimOptions(ground_heights=ground),
                               raise_on_fall=False, latency_ticks=cond.latency_ticks)
    else:
        res = simulate(plant, x0, ctrl, n_steps, options=SimOptions(rtol=WALK_RTOL, atol=WALK_RTOL, ground_heights=ground),
                       raise_on_fall=False)
    wall = time.perf_counter() - t0
    states = impact_section_states(res.steps, x0)
    out = {
        "condition": cname,
        "gains": gname,
        "reading": reading,
        "component": comp,
        "amplitude_deg_s": amp,
        "seed": seed,
        "steps": res.n_steps,
        "status": res.status,
        "reason": res.reason,
        "completed": res.status == "completed" and res.n_steps >= n_steps,
        "wall_s": wall,
        "sim_time_s": float(res.t[-1]) if res.t.size else 0.0,
        "imu_filter_tau": tau if cond.sampled else 0.0,
        "feedback_torque_limit": _W.get("feedback_torque_limit", 0.0),
    }
    out.update(section_metrics(states, gait.x_star, cond))
    return out


# --- jobs and summaries -----------------------------------------------------------------------------


def walk_key(condition: str, gains: str, reading: str, component, amplitude_deg_s: float, terrain_seed=None) -> str:
    """The identity of a walk (:func:`campaign.job_key`): condition, gains, reading, component, amplitude, and
    for a terrain condition the terrain seed (each seed is another walk)."""
    ident = (condition, gains, reading, component, float(amplitude_deg_s))
    return job_key(ident if terrain_seed is None else (*ident, int(terrain_seed)))


def _terrain_seed(condition: str, seed):
    """The seed is part of a terrain walk's identity (it draws the ground), and of no other walk's."""
    cond = CONDITION_BY_NAME.get(condition)
    return seed if cond is not None and cond.terrain_m else None


def job_walk_key(job: tuple) -> str:
    return walk_key(*job[:5], _terrain_seed(job[0], job[6]))


def result_walk_key(w: dict) -> str:
    return walk_key(w["condition"], w["gains"], w["reading"], w["component"], w["amplitude_deg_s"],
                    _terrain_seed(w["condition"], w.get("seed")))


def make_jobs(conditions, gains, readings, components, n_steps, seeds: int = 10) -> list[tuple]:
    """``(condition, gains, reading, component, amplitude deg/s, steps, seed)`` of every walk; the noise seed is
    :func:`campaign.identity_seed` of the walk's identity, so any subset of a campaign draws the same noise
    for its walks as the full campaign. A terrain condition runs reading (c) once per terrain seed 0..seeds-1
    (the seed draws the landing heights and is part of the walk's identity)."""
    jobs = []
    for cond in conditions:
        for g in gains:
            if cond.terrain_m:  # reading (c) only, one walk per terrain seed
                jobs += [(cond.name, g, "c", None, 0.0, n_steps, k) for k in range(seeds)] if "c" in readings else []
                continue
            walks = []
            if "a" in readings:
                walks += [("a", c, a) for c in components for a in (-AMPLITUDE_DEG_S, AMPLITUDE_DEG_S)]
            if "b" in readings:
                walks.append(("b", None, -AMPLITUDE_DEG_S))
            if "c" in readings:
                walks.append(("c", None, 0.0))
            for reading, comp, amp in walks:
                jobs.append((cond.name, g, reading, comp, amp, n_steps, identity_seed(walk_key(cond.name, g, reading, comp, amp))))
    return jobs


def summarize(walks: list[dict], conditions, gains) -> list[dict]:
    rows = []
    for cond in conditions:
        for g in gains:
            mine = [w for w in walks if w["condition"] == cond.name and w["gains"] == g]
            row = {"condition": cond.name, "label": cond.label, "gains": g, "simulation": cond.simulation,
                   "rate_of": "d" if cond.exact_orbit else "s"}
            a = [w for w in mine if w["reading"] == "a"]
            if a:
                done = [w for w in a if w["completed"]]
                rates = [w["rate"] for w in done if w["rate"] is not None]
                row["a"] = {
                    "walks": len(a),
                    "completed": len(done),
                    "steps_min": min(w["steps"] for w in a),
                    "steps_median": float(np.median([w["steps"] for w in a])),
                    "rate_median": float(np.median(rates)) if rates else None,
                    "rate_max": float(max(rates)) if rates else None,
                    "rates_fitted": len(rates),
                    "final_deviation_max": max(w["final_deviation"] for w in done) if done else None,
                    "fell": sorted({f"{w['component']}:{w['amplitude_deg_s']:+g}" for w in a if not w["completed"]}),
                }
            for r in ("b", "c"):
                one = [w for w in mine if w["reading"] == r]
                if one:
                    w = one[0]
                    row[r] = {k: w[k] for k in ("steps", "completed", "status", "reason", "rate", "final_deviation",
                                                "peak_deviation", "final_stride_difference")}
                    if len(one) > 1:  # terrain seeds: the table shows completed / walks
                        row[r].update(walks=len(one), walked=sum(x["completed"] for x in one),
                                      steps=min(x["steps"] for x in one), completed=all(x["completed"] for x in one),
                                      fell_seeds=[x["seed"] for x in one if not x["completed"]],
                                      reasons=sorted({x["reason"] for x in one if x["reason"]}))
            rows.append(row)
    return rows


def _f(v, fmt=".2f"):
    return "—" if v is None else format(v, fmt)


def _steps(r: dict, n: int) -> str:
    if "walks" in r:
        return f"{r['walked']}/{r['walks']} seeds (min {r['steps']})"
    return f"{r['steps']}" if r["completed"] else f"**{r['steps']}** (fell)"


def markdown_tables(rows: list[dict], n_steps: int, n_a: int, readings=("a", "b", "c")) -> str:
    out = []
    for g in dict.fromkeys(r["gains"] for r in rows):
        mine = [r for r in rows if r["gains"] == g]
        out.append(f"\n**{g.upper()} gains** ({n_steps}-step walks; rho = contraction per stride, of d_k = ||x_k - x*|| "
                   "on the rows marked d, of s_k = ||x_k+1 - x_k|| on the rows marked s; d_K = final ||x_K - x*||)\n")
        head = ["condition", "control"]
        if "a" in readings:
            head += [f"(a) walks of {n_steps} steps", "(a) min steps", "(a) rho median / max"]
        for r in ("b", "c"):
            if r in readings:
                head += [f"({r}) steps", f"({r}) rho", f"({r}) d_K"]
        head.append("rho of")
        out.append("| " + " | ".join(head) + " |")
        out.append("|" + "---|" * len(head))
        for r in mine:
            a = r.get("a")
            cells = [r["label"], r["simulation"]]
            if "a" in readings:
                if a:
                    cells += [f"{a['completed']}/{a['walks']}", str(a["steps_min"]),
                              f"{_f(a['rate_median'])} / {_f(a['rate_max'])}" if a["rates_fitted"] else "—"]
                else:
                    cells += ["—"] * 3
            for key in ("b", "c"):
                if key not in readings:
                    continue
                x = r.get(key)
                cells += [_steps(x, n_steps), _f(x["rate"]), _f(x["final_deviation"], ".1e")] if x else ["—"] * 3
            cells.append(r["rate_of"])
            out.append("| " + " | ".join(cells) + " |")
    return "\n".join(out)


def linear_prediction(tuned_path, subject_path=None, gait_path=None) -> dict:
    """rho(A) and the largest ||A^k|| of the linearized two-step map for both gain sets (nominal model)."""
    from biped_core.gait import Gait
    from biped_core.gains import initial_gains, xi_from_gains
    from biped_core.gains_io import load_gains_yaml
    from biped_core.model import build_model
    from biped_core.poincare import jacobian, linearize_orbit
    from biped_core.verification import max_transient_gain

    from biped_core.subject import subject_or_default

    lin = linearize_orbit(build_model(subject_or_default(subject_path)), Gait.load(gait_path))
    out = {}
    for name, (h, p) in (("tuned", load_gains_yaml(tuned_path)), ("initial", initial_gains())):
        J = jacobian(lin, xi_from_gains(h, p), k0=h.k0, k1=h.k1)
        g = max_transient_gain(J.A)
        out[name] = {"rho": J.spectral_radius, "max_transient_gain": None if not np.isfinite(g) else g}
    return out



def build_parser():
    from biped_core.cli_text import plain

    ap = argparse.ArgumentParser(prog="bench/robustness.py", description=plain(__doc__.split("\n\n")[0]))
    ap.add_argument("--steps", type=int, default=50, help="steps per walk (50)")
    ap.add_argument("--gains", nargs="+", choices=["tuned", "robust", "initial"], help="(tuned initial; sweep: tuned)")
    ap.add_argument("--tuned", default=str(TUNED_YAML), help="parameter YAML of the tuned gains")
    ap.add_argument("--robust", default=str(ROBUST_YAML), help="parameter YAML of the robust gains (--gains robust)")
    ap.add_argument("--seeds", type=int, default=10, help="terrain seeds of reading (c) of terrain_* conditions (10)")
    ap.add_argument("--readings", nargs="+", choices=["a", "b", "c"], help="(a b c; sweep: c)")
    ap.add_argument("--components", default="0,1,2,3,4,5,6,7,8", help="velocity components of reading (a)")
    ap.add_argument("--set", choices=sorted(SETS), default="main",
                    help="main: the issue's conditions; sweep: finer levels (default readings c, gains tuned)")
    ap.add_argument("--conditions", nargs="+", metavar="NAME", help="a subset of the set's conditions (default: all)")
    ap.add_argument("--list", action="store_true", help="list the conditions and exit")
    ap.add_argument("--json", nargs="?", const="-", metavar="PATH", help=f"results file: every walk is written to it as it finishes, the "
                    f"tables at the end ({DEFAULT_JSON.relative_to(REPO)}; robustness_sweep.json for --set sweep)")
    add_arguments(ap)
    ap.add_argument("--markdown", help="also write the tables to this file")
    ap.add_argument("--no-linear", action="store_true", help="skip the linearized rho(A) (~10 s)")
    ap.add_argument("--imu-filter-tau", type=float, default=0.0, metavar="S",
                    help="prosthesis thigh-IMU complementary filter time constant, s (biped_core.estimation; sampled "
                         "conditions only); 0 (default): the raw IMU angles")
    ap.add_argument("--feedback-torque-limit", type=float, default=0.0, metavar="N_M",
                    help="clip each joint's feedback torque of both controllers at +-N_M N m (biped_core.controllers."
                         "OutputZeroingController; every condition); 0 (default): the paper's law")
    ap.add_argument("--subject", help="subject/device YAML the controllers (and, by default, the plant) are built for")
    ap.add_argument("--gait", help="gait .npz (default: the shipped one); must be designed for --subject")
    ap.add_argument("--plant-subject", help="a mismatch test: the PLANT is this subject (the controllers keep --subject's model)")
    ap.add_argument("--allow-subject-mismatch", action="store_true", help="run a gait designed for another subject than --subject")
    return ap


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    sweep = args.set == "sweep"
    pool_ = SETS[args.set]
    args.conditions = args.conditions or [c.name for c in pool_]
    args.gains = args.gains or (["tuned"] if sweep else ["tuned", "initial"])
    args.readings = args.readings or (["c"] if sweep else ["a", "b", "c"])
    if args.json == "-":
        print("robustness: --json needs a PATH: every walk is written to that results file as it finishes "
              "(and --resume reads it back); stdout carries the progress", file=sys.stderr)
        return 2
    args.json = args.json or str(DEFAULT_JSON.with_name("robustness_sweep.json") if sweep else DEFAULT_JSON)
    if args.list:
        for name, conds in SETS.items():
            for c in conds:
                print(f"{name:6s} {c.name:26s} {c.label} [{c.simulation}]")
        return 0
    unknown = [n for n in args.conditions if n not in CONDITION_BY_NAME]
    if unknown:
        print(f"robustness: unknown condition(s) {unknown}; --list shows them", file=sys.stderr)
        return 2
    if not (math.isfinite(args.imu_filter_tau) and 0.0 <= args.imu_filter_tau <= 10.0):
        print(f"robustness: --imu-filter-tau must be in [0, 10] s (0: off), got {args.imu_filter_tau}", file=sys.stderr)
        return 2
    from biped_core.controllers import check_feedback_torque_limit
    from biped_core.errors import ParameterError

    try:
        check_feedback_torque_limit(args.feedback_torque_limit)
    except ParameterError as exc:
        print(f"robustness: --feedback-torque-limit: {exc}", file=sys.stderr)
        return 2
    if args.steps < 2 or args.workers < 1:
        print("robustness: need --steps >= 2 and --workers >= 1", file=sys.stderr)
        return 2
    try:
        components = [int(c) for c in args.components.split(",") if c.strip()]
        if not components or any(not 0 <= c < 9 for c in components):
            raise ValueError
    except ValueError:
        print(f"robustness: --components must be indices 0..8, got {args.components!r}", file=sys.stderr)
        return 2
    from biped_core.gait import Gait
    from biped_core.subject import SubjectMismatchError, check_subject_match, subject_or_default

    try:
        subject = subject_or_default(args.subject)
        gait_subject = Gait.load(args.gait).subject
        check_subject_match(gait_subject, subject, allow_mismatch=args.allow_subject_mismatch, what="--subject")
        plant_subject = subject_or_default(args.plant_subject) if args.plant_subject else subject
    except (SubjectMismatchError, ValueError, FileNotFoundError) as exc:
        print(f"robustness: {exc}", file=sys.stderr)
        return 2
    conditions = [CONDITION_BY_NAME[n] for n in args.conditions]
    jobs = make_jobs(conditions, args.gains, args.readings, components, args.steps, args.seeds)
    # the long (tuned, completing) walks first, so the pool does not end on one straggler
    jobs.sort(key=lambda j: (j[1] != "tuned", not CONDITION_BY_NAME[j[0]].sampled))
    settings = {"steps": args.steps, "tuned_gains": os.path.relpath(args.tuned, REPO), "tuned_sha256": _file_sha256(args.tuned),
                "amplitude_deg_s": AMPLITUDE_DEG_S, "ground_step_index": GROUND_STEP_INDEX, "walk_rtol": WALK_RTOL,
                "subject": subject.fingerprint(), "plant_subject": plant_subject.fingerprint(), "gait": args.gait or "shipped",
                "imu_filter_tau": args.imu_filter_tau}
    if args.feedback_torque_limit:  # recorded when on, so the results files made before it existed still resume
        settings["feedback_torque_limit"] = args.feedback_torque_limit
    try:
        results = ResultsFile(args.json, "bench/robustness.py", settings, result_walk_key, resume=args.resume)
    except CampaignError as exc:
        print(f"robustness: {exc}", file=sys.stderr)
        return 2
    todo = pending(jobs, job_walk_key, results)
    t0 = time.perf_counter()
    where = f"dask {args.scheduler}" if args.scheduler else ("a dask LocalCluster of" if args.executor == "dask" else "")
    print(f"robustness: {len(jobs)} walks of {args.steps} steps ({len(jobs) - len(todo)} already in {args.json}), "
          f"{len(todo)} to run on {where} {args.workers} processes".replace("  ", " "), flush=True)
    try:
        for i, w in enumerate(run_jobs(todo, run_walk, executor=args.executor, workers=args.workers, scheduler=args.scheduler,
                                       initializer=_init_worker, initargs=(args.tuned, args.robust, args.subject, args.gait, args.plant_subject, args.imu_filter_tau,
                                                 args.feedback_torque_limit), module="robustness"), 1):
            results.add(w)
            tag = "all 9" if w["component"] is None else f"dq[{w['component']}]"
            print(progress_line(i, len(todo), t0,
                                f"{w['condition']:24s} {w['gains']:7s} ({w['reading']}) {tag} {w['amplitude_deg_s']:+g}: "
                                f"{w['steps']} steps{'' if w['completed'] else ' FELL'}, rho {_f(w['rate'])}, "
                                f"d_K {w['final_deviation']:.1e} ({w['wall_s']:.0f} s)"), flush=True)
    except CampaignError as exc:
        print(f"robustness: {exc}", file=sys.stderr)
        return 2
    wanted = {job_walk_key(j) for j in jobs}
    walks = [w for k, w in results.results.items() if k in wanted]
    extra = [w for k, w in results.results.items() if k not in wanted]
    if extra:
        print(f"robustness: {len(extra)} walks of {args.json} are not part of this campaign: kept under 'extra_walks'")
    walks.sort(key=lambda w: (args.conditions.index(w["condition"]), w["gains"], w["reading"], str(w["component"]), w["amplitude_deg_s"]))
    wall = time.perf_counter() - t0
    rows = summarize(walks, conditions, args.gains)
    linear = None if args.no_linear else linear_prediction(args.tuned, args.subject, args.gait)
    tables = markdown_tables(rows, args.steps, 2 * len(components), args.readings)
    print(tables)
    if linear:
        print("\nlinearized two-step map (nominal model, continuous control): "
              + "; ".join(f"{k}: rho(A) = {v['rho']:.3f}, max_k ||A^k||_2 = {_f(v['max_transient_gain'], '.1f')}" for k, v in linear.items()))
    print(f"\nrobustness: {len(walks)} walks in {wall:.0f} s wall ({sum(w['wall_s'] for w in walks):.0f} s of worker time, summed over the walks, "
          f"on {args.workers} processes)")
    meta = {
        "command": " ".join([sys.executable.split("/")[-1], "bench/robustness.py", *(argv if argv is not None else sys.argv[1:])]),
        "git_commit": git_commit() or "unknown",
        "host": platform.node(),
        "cpus": os.cpu_count(),
        "complete": True,
        "wall_s": wall,
        "steps": args.steps,
        "workers": args.workers,
        "executor": args.executor,
        "scheduler": args.scheduler,
        "resumed_walks": len(jobs) - len(todo),
        "components": components,
        "amplitude_deg_s": AMPLITUDE_DEG_S,
        "transient": TRANSIENT,
        "num_floor": NUM_FLOOR,
        "floor_factor": FLOOR_FACTOR,
        "tail": TAIL,
        "tail_floor_factor": TAIL_FLOOR_FACTOR,
        "ground_step_index": GROUND_STEP_INDEX,
        "walk_rtol": WALK_RTOL,
        "tuned_gains": os.path.relpath(args.tuned, REPO),
        "robust_gains": os.path.relpath(args.robust, REPO) if "robust" in args.gains else None,
        "seeds": args.seeds,
        "set": args.set,
        "readings": args.readings,
        "linear_prediction": linear,
        "subject": subject.as_dict(),
        "plant_subject": plant_subject.as_dict(),
        "gait": args.gait or "shipped",
    }
    body = {"conditions": [asdict(c) | {"exact_orbit": c.exact_orbit, "first_stride": c.first_stride} for c in conditions],
            "summary": rows, "walks": walks, "markdown": tables}
    if extra:
        body["extra_walks"] = extra
    results.write(meta, body)
    print(f"robustness: wrote {args.json}")
    if args.markdown:
        Path(args.markdown).write_text(tables + "\n")
    return 0


def _file_sha256(path) -> str:
    import hashlib

    try:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()
    except OSError:
        return ""


if __name__ == "__main__":
    sys.exit(main())
