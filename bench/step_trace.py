"""A walk step by step: what happens between a disturbance and a fall.

    python bench/step_trace.py [--gains FILE] [--ground-step-m H] [--ground-step-index 20]
                               [--prosthesis-mass-scale S] [--human-mass-scale S]
                               [--feedback-torque-limit N_M] [--steps 30] [--first 16]
                               [--json FILE]

One continuous-control walk (DOP853, rtol 1e-9, as ``bench/robustness.py``'s continuous conditions) from
x* of the gait, the controllers on the nominal model; for every step from ``--first`` on it prints the
stance, the step's duration, the phase theta at its start and at its impact (the gait's range is
[theta_start, theta_end]: an impact before theta_end is an early landing), the step vector, the smallest
kinetic energy of the whole robot (Pinocchio, ``biped_core.dynamics.energies``), the smallest stance-foot
normal force, the largest torque, and for the partial step a fall ends in, the same up to the fall.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))

#: Kinetic energy is evaluated on every EVERY-th sample of the integrator (it costs a Pinocchio call each).
EVERY = 3


def trace(res, model, first: int) -> list[dict]:
    """Per-step rows of a :class:`~biped_core.simulate.SimulationResult` from step ``first`` on."""
    from biped_core.dynamics import energies
    from biped_core.kinematics import theta as theta_of
    from biped_core.layout import NQ, Stance

    ws = model.create_workspace()
    rows = []
    bounds = [(s.index, s.stance, s.t_start, s.t_impact, s) for s in res.steps]
    if res.status != "completed":  # the step the walk fell in
        t0 = res.steps[-1].t_impact if res.steps else res.t[0]
        st = Stance(int(res.stance[-1]))
        bounds.append((len(res.steps), st, t0, float(res.t[-1]), None))
    for k, stance, t0, t1, rec in bounds:
        if k < first:
            continue
        m = np.where((res.t >= t0) & (res.t <= t1) & (res.stance == int(stance.value)))[0]
        if m.size == 0:
            continue
        ke = [energies(model, ws, res.x[i], stance)[0] for i in m[::EVERY]]
        row = {
            "step": k, "stance": stance.name.lower(), "duration_s": float(t1 - t0),
            "theta_start": float(theta_of(model, ws, res.x[m[0], :NQ], stance)),
            "theta_end": float(theta_of(model, ws, res.x[m[-1], :NQ], stance)),
            "min_kinetic_energy_j": float(min(ke)), "min_normal_force_n": float(res.normal_force[m].min()),
            "max_abs_torque_nm": float(np.abs(res.u[m]).max()),
            "step_vector_m": None if rec is None else [float(v) for v in rec.step_vector],
            "fell": rec is None,
        }  # fmt: skip
        rows.append(row)
    return rows


def build_parser():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--gains", type=Path, default=REPO / "ros2_ws" / "config" / "robust.yaml", help="gain YAML (default: the robust set)")
    p.add_argument("--ground-step-m", type=float, default=0.0, help="height of one ground step, m (+ up)")
    p.add_argument("--ground-step-index", type=int, default=20, help="the step that lands on it (20, as bench/robustness.py)")
    p.add_argument("--prosthesis-mass-scale", type=float, default=1.0)
    p.add_argument("--human-mass-scale", type=float, default=1.0)
    p.add_argument("--feedback-torque-limit", type=float, default=0.0, metavar="N_M")
    p.add_argument("--steps", type=int, default=30)
    p.add_argument("--first", type=int, default=16, help="the first step printed")
    p.add_argument("--json", type=Path)
    return p


def main(argv=None) -> int:
    from biped_core.closed_loop import decentralized_controller
    from biped_core.controllers import orbit_decoupling
    from biped_core.errors import ParameterError
    from biped_core.gait import Gait
    from biped_core.gains_io import load_gains_yaml
    from biped_core.model import build_model
    from biped_core.perturbations import ground_step
    from biped_core.provenance import run_meta
    from biped_core.simulate import SimOptions, simulate
    from biped_core.subject import subject_or_default

    args = build_parser().parse_args(argv)
    if not args.gains.is_file():
        print(f"step_trace: the gain file {args.gains} does not exist", file=sys.stderr)
        return 2
    try:
        subject = subject_or_default(None)
        model = build_model(subject)
        plant = build_model(subject.body_parameters(prosthesis_mass_scale=args.prosthesis_mass_scale,
                                                    human_mass_scale=args.human_mass_scale), subject=subject)
        gait = Gait.load(None)
        human, prosthesis = load_gains_yaml(args.gains)
        ctrl = decentralized_controller(model, gait, human, prosthesis, decoupling=orbit_decoupling(model, gait),
                                        feedback_torque_limit=args.feedback_torque_limit)
        ground = ground_step(args.ground_step_index, args.ground_step_m) if args.ground_step_m else ()
    except ParameterError as exc:
        print(f"step_trace: {exc}", file=sys.stderr)
        return 2
    res = simulate(plant, gait.x_star.copy(), ctrl, args.steps, options=SimOptions(rtol=1e-9, atol=1e-9, ground_heights=ground),
                   raise_on_fall=False)
    rows = trace(res, model, args.first)
    pf = gait.phases[next(iter(gait.phases))]
    print(f"{res.status} after {res.n_steps} steps {('(' + res.reason + ')') if res.reason else ''}; the gait's phase range "
          f"[{pf.theta_start:.4f}, {pf.theta_end:.4f}] rad, step 0.5 s")
    print(" step stance  T (s)  theta start -> impact  step vector (m)        min KE (J)  min N (N)  max |u| (N m)")
    for r in rows:
        sv = "fell in this step" if r["fell"] else "[" + ", ".join(f"{v:+.3f}" for v in r["step_vector_m"]) + "]"
        print(f" {r['step']:4d} {r['stance']:6s} {r['duration_s']:6.3f}  {r['theta_start']:+.4f} -> {r['theta_end']:+.4f}    "
              f"{sv:22s} {r['min_kinetic_energy_j']:9.2f} {r['min_normal_force_n']:10.1f} {r['max_abs_torque_nm']:10.1f}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        doc = {"meta": run_meta(command="python bench/step_trace.py " + " ".join(argv if argv is not None else sys.argv[1:])),
               "status": res.status, "reason": res.reason, "steps_walked": res.n_steps,
               "theta_range": [pf.theta_start, pf.theta_end], "rows": rows}  # fmt: skip
        args.json.write_text(json.dumps(doc, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
