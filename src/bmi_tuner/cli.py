"""``bmi-tune``: tune the biped's decentralized controllers with the iterative BMI, and prove it by simulation.

Stages (each prints one line per iteration):

1. the paper's algorithm from xi0 (single Lyapunov matrix, target rho <= 0.5, <= 10 BMIs);
2. (extension, default on, ``--no-refine`` to skip) transient-growth refinement
   (:mod:`bmi_tuner.refine`), reported separately;
3. closed-loop proof with the full nonlinear model: the paper's -2 deg/s test in both readings for the
   tuned and the initial gains, basins by bisection, max_k ||A^k||.

Writes the tuned gains as a ROS 2 parameter YAML for both controller nodes and a JSON report.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from biped_core.cli_text import STDOUT, add_json_argument, plain
from biped_core.gains import DEFAULT_K0, DEFAULT_K1

from .biped import DEFAULT_MAX_ITER, DEFAULT_TRUST_RADIUS
from .conditioning import DEFAULT_MAX_CONDITION

REPO = Path(__file__).resolve().parents[2]
DEFAULT_OUT = REPO / "ros2_ws" / "config" / "tuned.yaml"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="bmi-tune", description=plain(__doc__.split("\n")[0]))
    p.add_argument("--w", type=float, default=1.0, help="weight of mu in the BMI objective (paper: 1)")
    p.add_argument("--max-iter", type=int, default=DEFAULT_MAX_ITER, help="outer iterations of the BMI algorithm (at most)")
    p.add_argument("--no-start-repair", action="store_true",
                   help="start from the given output matrices even where a decoupling matrix is near-singular "
                        f"(default: move those to the nearest with cond <= {DEFAULT_MAX_CONDITION:g} along the orbit, "
                        "see bmi_tuner.conditioning)")
    p.add_argument("--target", type=float, default=0.5, help="stop when rho(A) < target (default 0.5)")
    p.add_argument("--trust-radius", type=float, default=DEFAULT_TRUST_RADIUS,
                   help="initial trust radius of each BMI, xi units (default: scale-free, from the first phase-0 step)")
    p.add_argument("--method", choices=("paper", "per_step"), default="paper",
                   help="paper: the paper's BMI, one Lyapunov matrix for the two-step map (default); per_step: one per step (extension)")
    p.add_argument("--output-degree", type=int, default=0, metavar="D",
                   help="Bezier degree of the output matrices in the phase (0: the paper's 78 parameters; "
                        "D: (D + 1) * 78, e.g. 312 for 3); see docs/output_degree.md")
    p.add_argument("--k0", type=float, default=DEFAULT_K0, help=f"proportional output gain of both controllers, 1/s^2 ({DEFAULT_K0:g})")
    p.add_argument("--k1", type=float, default=DEFAULT_K1, help=f"derivative output gain of both controllers, 1/s ({DEFAULT_K1:g})")
    p.add_argument("--impact-correction", type=float, default=0.0, metavar="BETA",
                   help="tune for the law with the post-impact output correction over BETA of each step (0..1; 0: the "
                   "paper's law); written into the gains (impact_correction), and the proof walks and basins use it")
    p.add_argument("--gait", type=Path, default=None, help="gait .npz (default: the shipped one)")
    p.add_argument("--no-refine", action="store_true", help="skip the transient refinement (extension)")
    p.add_argument("--refine-time", type=float, default=400.0, help="time budget of the refinement, s")
    p.add_argument("--no-proof", action="store_true", help="skip the closed-loop simulations")
    p.add_argument("--no-basin", action="store_true", help="skip the basin bisections")
    p.add_argument("--workers", type=int, default=2, help="processes for the proof simulations (and the basin walks' local pool or LocalCluster)")
    p.add_argument("--basin-json", type=Path, default=None, metavar="PATH",
                   help="results file of the basin walks, each written as it finishes (ros2_ws/out/basin_walks.json); "
                        "see python -m bmi_tuner.basin")
    from biped_core.campaign import add_arguments as add_campaign_arguments

    add_campaign_arguments(p, default_workers=None, what="basin walks")
    p.add_argument("--subject", type=Path, default=None,
                   help="subject/device YAML (ros2_ws/subjects/); the gait must be designed for it")
    p.add_argument("--allow-subject-mismatch", action="store_true",
                   help="deliberate mismatch test: tune a gait designed for another subject")
    p.add_argument("--out", type=Path, default=None,
                   help="tuned gains YAML (default ros2_ws/config/tuned.yaml; tuned_<subject>.yaml with --subject)")
    add_json_argument(p, "write the JSON report to PATH ('-', or --json alone: stdout)")
    p.add_argument("--robust", action="store_true", help="H-infinity robust tuning from the tuned gains (docs/robust.md); writes robust.yaml")
    p.add_argument("--scenarios", type=Path, default=None, help="with --robust: YAML of channel weights and options")
    p.add_argument("--robust-start", type=Path, default=None, help="with --robust: start xi .npy (default tuned.xi.npy)")
    p.add_argument("--robust-iter", type=int, default=20, help="with --robust: iterations (default 20)")
    args = p.parse_args(argv)
    if args.scheduler and args.executor != "dask":
        p.error("--scheduler needs --executor dask")
    if args.out is None and args.subject is None:
        args.out = DEFAULT_OUT
    if args.robust:
        from .robust_cli import run

        return run(args)

    from biped_core.errors import GaitFileError, ParameterError
    from biped_core.gains import N_XI, check_degree, gains_from_xi, initial_gains, xi_from_gains
    from biped_core.gains_io import write_gains_yaml
    from biped_core.gait import Gait, default_gait_path
    from biped_core.model import build_model
    from biped_core.poincare import jacobian, linearize_orbit

    from .algorithm import format_record
    from .biped import refine_biped, tune_biped

    from biped_core.subject import SubjectMismatchError, check_subject_match, subject_or_default

    try:
        check_degree(args.output_degree, "--output-degree")
    except ParameterError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    beta = args.impact_correction
    if not (math.isfinite(beta) and 0.0 <= beta <= 1.0):
        print(f"error: --impact-correction must be in [0, 1], got {beta}", file=sys.stderr)
        return 2
    if beta > 0 and args.output_degree > 0:
        print("error: --impact-correction > 0 needs --output-degree 0 (its linearization is for constant output matrices)",
              file=sys.stderr)
        return 2
    try:
        gait = Gait.load(args.gait)
        subject = subject_or_default(args.subject)
        check_subject_match(gait.subject, subject, allow_mismatch=args.allow_subject_mismatch, what="--subject")
    except (GaitFileError, SubjectMismatchError, ValueError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.out is None:
        args.out = DEFAULT_OUT if args.subject is None else DEFAULT_OUT.with_name(f"tuned_{subject.name}.yaml")
    gait_path = args.gait or default_gait_path()
    model = build_model(subject)
    t0 = time.perf_counter()
    cpu0 = time.process_time()
    lin = linearize_orbit(model, gait)
    print(f"orbit linearization: {lin.build_s:.1f} s (once per gait)")
    xi0 = xi_from_gains(*initial_gains(k0=args.k0, k1=args.k1))
    tuning = tune_biped(lin, xi0, k0=args.k0, k1=args.k1, method=args.method, w=args.w, max_iter=args.max_iter,
                        trust_radius=args.trust_radius, output_degree=args.output_degree,
                        target=args.target, max_condition=None if args.no_start_repair else DEFAULT_MAX_CONDITION,
                        impact_correction=beta, progress=lambda r: print(format_record(r), flush=True))
    xi0 = tuning.xi0  # elevated to the output degree
    res = tuning.result
    if tuning.start_repair is not None and tuning.start_repair.repaired:
        print(tuning.start_repair.describe())
    print(f"BMI ({args.method}): {res.status}: {res.message}")
    print(f"rho {tuning.rho_initial:.4f} -> {tuning.rho_final:.4f} in {res.iterations} iterations, "
          f"{tuning.wall_s:.1f} s (A and dA: {tuning.jacobian_s:.1f} s)")
    from biped_core.provenance import run_meta

    report = {
        "meta": run_meta(command=" ".join(["bmi-tune", *(sys.argv[1:] if argv is None else argv)])),
        "n_states": 18,
        "jacobian_shape": [17, 17],
        "jacobian_full_shape": [18, 18],
        "output_degree": args.output_degree,
        "n_params": int(tuning.xi.size),
        # the gauge S [H Hhat] (S a constant invertible 3x3 per subsystem and stance) leaves the law unchanged
        "n_free_params": int(tuning.xi.size) - 4 * 9,
        "n_params_per_coefficient": N_XI,
        "method": args.method,
        "w": args.w,
        "trust_radius": args.trust_radius,
        "k0": args.k0,
        "k1": args.k1,
        "impact_correction": beta,
        "gait": str(gait_path),
        "subject": subject.as_dict(),
        "rho_initial": tuning.rho_initial,
        "rho_start": tuning.rho_start,
        "decoupling_condition_start": None if tuning.start_repair is None else
        {f"{sub}/{stance}": c for (sub, stance), c in tuning.start_repair.before.items()},
        "start_repaired": [] if tuning.start_repair is None else [f"{sub}/{stance}" for sub, stance in tuning.start_repair.repaired],
        "rho_final": tuning.rho_final,
        "status": res.status,
        "message": res.message,
        "iterations": res.iterations,
        "history": [
            {"iteration": r.iteration, "rho_start": r.rho_start, "rho": r.rho, "rho_hat": r.rho_hat, "mu": r.mu,
             "eta": r.eta, "dxi_norm": r.step_norm, "inner_iterations": r.inner_iterations, "seconds": r.seconds,
             "sdp_seconds": r.sdp_seconds,
             "solver_status": r.solver_status, "bmi_status": r.bmi_status}
            for r in res.history
        ],
        "wall_s": tuning.wall_s,
        # CPU time of this process (all threads) from the orbit linearization to the end of the BMI: on a
        # shared machine it says what the wall time would be with a core to itself
        "cpu_s": time.process_time() - cpu0,
        "linearization_s": lin.build_s,
        "jacobian_s": tuning.jacobian_s,
        "max_bmi_s": max((r.seconds for r in res.history), default=0.0),
    }
    if res.status != "converged":
        print("the BMI did not reach the target: not writing gains", file=sys.stderr)
        _write_json(args.json, report)
        return 1
    xi_bmi = tuning.xi
    xi_final = xi_bmi
    if not args.no_refine:
        ref = refine_biped(lin, xi_bmi, k0=args.k0, k1=args.k1, time_limit=args.refine_time, impact_correction=beta,
                           progress=lambda line: print(line, flush=True))
        report["refinement"] = {
            "note": "extension beyond the paper: BFGS on ||A^10||_F^(1/10) (balanced section coordinates) from the BMI result",
            "status": ref.status,
            "message": ref.message,
            "iterations": ref.iterations,
            "rho": ref.spectral_radius,
            "wall_s": ref.elapsed,
        }
        print(f"refinement: {ref.status}: {ref.message} ({ref.elapsed:.0f} s)")
        if ref.spectral_radius < tuning.rho_final:
            xi_final = ref.xi
    hum, pro = gains_from_xi(xi_final, k0=args.k0, k1=args.k1, impact_correction=beta)
    comment = (f"Tuned by bmi-tune ({args.method} BMI{'' if args.no_refine else ' + transient refinement'}) on {gait_path.name}"
               f" for subject {subject.name} ({subject.fingerprint()}):\n"
               f"rho(A) {tuning.rho_initial:.4f} -> {jacobian(lin, xi_final, k0=args.k0, k1=args.k1, impact_correction=beta).spectral_radius:.4f}")
    out = write_gains_yaml(args.out, hum, pro, comment)
    bmi_out = write_gains_yaml(args.out.with_name(args.out.stem + "_bmi" + args.out.suffix), *gains_from_xi(xi_bmi, k0=args.k0, k1=args.k1, impact_correction=beta),
                               f"Paper's BMI only (no refinement), rho {tuning.rho_final:.4f}")
    np.save(args.out.with_suffix(".xi.npy"), xi_final)
    print(f"wrote {out} and {bmi_out}")
    report["rho_shipped"] = float(jacobian(lin, xi_final, k0=args.k0, k1=args.k1, impact_correction=beta).spectral_radius)
    report["gains_file"] = str(out)

    from biped_core.verification import max_transient_gain

    A0 = jacobian(lin, xi0, k0=args.k0, k1=args.k1, impact_correction=beta).A
    A1 = jacobian(lin, xi_final, k0=args.k0, k1=args.k1, impact_correction=beta).A
    report["max_transient_gain"] = max_transient_gain(A1)
    report["max_transient_gain_initial"] = max_transient_gain(A0)
    report["max_transient_gain_bmi"] = max_transient_gain(jacobian(lin, xi_bmi, k0=args.k0, k1=args.k1, impact_correction=beta).A)
    print(f"max_k ||A^k||_2: initial {report['max_transient_gain_initial']:.3g}, BMI {report['max_transient_gain_bmi']:.3g}, "
          f"shipped {report['max_transient_gain']:.3g}")
    if not args.no_proof:
        report.update(_proof(model, gait_path, xi0, xi_final, args))
    report["total_wall_s"] = time.perf_counter() - t0
    _write_json(args.json, report)
    return 0


def _proof(model, gait_path, xi0, xi, args) -> dict:
    from biped_core.verification import WalkPool, paper_test

    out = {}
    for label, x in (("tuned", xi), ("initial", xi0)):
        with WalkPool(model, gait_path, x, k0=args.k0, k1=args.k1, workers=args.workers,
                      impact_correction=getattr(args, "impact_correction", 0.0)) as pool:
            t = time.perf_counter()
            singles, all9 = paper_test(pool)
            for w in singles + [all9]:
                end = w.deviation[-1] / w.deviation[0]
                print(f"[{label}] {w.label:28s} {w.status:9s} {w.steps:3d} steps, final/initial deviation {end:.2e}"
                      + (f" ({w.reason})" if w.reason and w.status != 'completed' else ""), flush=True)
            key = "" if label == "tuned" else "_initial"
            out[f"converges_single_components{key}"] = all(w.converged for w in singles)
            out[f"converges_all_components{key}"] = bool(all9.converged)
            out[f"walks{key}"] = [w.as_dict() for w in singles + [all9]]
            print(f"[{label}] paper test: single components {'all converge' if out['converges_single_components' + key] else 'NOT all converge'}, "
                  f"all 9 {'converge' if all9.converged else 'do not converge'} ({time.perf_counter() - t:.0f} s)", flush=True)
    if not args.no_basin:
        out.update(_basins(gait_path, xi0, xi, args))
    return out


def _basins(gait_path, xi0, xi, args) -> dict:
    """The four basin bisections (tuned and initial gains, readings (a) and (b)) at once, every walk a campaign
    job (:mod:`bmi_tuner.basin`: results file, ``--resume``, ``--executor dask``)."""
    from biped_core.campaign import CampaignError, ResultsFile

    from .basin import DEFAULT_HI, DEFAULT_HI_INITIAL, DEFAULT_JSON, TOOL, BasinSpec, result_key, run_basins, settings_of

    xis = {"tuned": xi, "initial": xi0}
    specs = [BasinSpec(label, reading, hi=DEFAULT_HI if label == "tuned" else DEFAULT_HI_INITIAL)
             for label in xis for reading in ("single", "all")]
    path = args.basin_json or DEFAULT_JSON
    beta = getattr(args, "impact_correction", 0.0)
    settings = settings_of(xis, n_steps=50, gait_path=gait_path, subject_path=args.subject, k0=args.k0, k1=args.k1,
                           impact_correction=beta)
    try:
        results = ResultsFile(path, TOOL, settings, result_key, resume=args.resume)
        print(f"basins: 4 bisections, every walk to {path} ({len(results.results)} already there)", flush=True)
        b = run_basins(specs, xis, results, n_steps=50, gait_path=gait_path, subject_path=args.subject, k0=args.k0, k1=args.k1,
                       impact_correction=beta, executor=args.executor, workers=args.workers, scheduler=args.scheduler,
                       progress=lambda line: print(line, flush=True))
    except CampaignError as exc:
        print(f"basins: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    out = {}
    for label, key in (("tuned", ""), ("initial", "_initial")):
        out[f"basin_single_deg_s{key}"] = b[f"{label} single"]
        out[f"basin_all_deg_s{key}"] = b[f"{label} all"]
        print(f"[{label}] basin: single components {b[label + ' single']:.3f} deg/s, all 9 {b[label + ' all']:.3f} deg/s", flush=True)
    out["basin_walks_file"] = str(path)
    return out


def _write_json(path, report):
    if path is None:
        return
    if str(path) == STDOUT:
        print(json.dumps(report, default=float), flush=True)
        return
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(report, indent=1, default=float))
    print(f"wrote {path}")


if __name__ == "__main__":
    sys.exit(main())
