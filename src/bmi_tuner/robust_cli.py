"""``bmi-tune --robust [--scenarios FILE.yaml]``: H-infinity robust tuning of the biped from the tuned gains.

Writes ``ros2_ws/config/robust.yaml`` (both controllers' parameters, the format of tuned.yaml),
``robust.xi.npy`` and ``robust_report.json`` (the keys of tuned_report.json plus ``hinf_gain_initial`` /
``hinf_gain_final``, the certified bound, and per channel ``channels_initial`` / ``channels_final`` with
the H-infinity, H2 and DC gains of each disturbance alone). See docs/robust.md.
"""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from biped_core.cli_text import STDOUT

REPO = Path(__file__).resolve().parents[2]
CONFIG = REPO / "ros2_ws" / "config"


def run(args) -> int:
    """Entry point from :func:`bmi_tuner.cli.main` (``args`` from its parser)."""
    from biped_core.disturbances import linearize_disturbances
    from biped_core.errors import GaitFileError
    from biped_core.gains import gains_from_xi
    from biped_core.gains_io import write_gains_yaml
    from biped_core.gait import Gait, default_gait_path
    from biped_core.model import build_model
    from biped_core.poincare import linearize_orbit

    from .robust import format_robust_record
    from .robust_biped import load_scenarios, robust_tune_biped

    if not (math.isfinite(args.impact_correction) and 0.0 <= args.impact_correction <= 1.0):
        print(f"error: --impact-correction must be in [0, 1], got {args.impact_correction}", file=sys.stderr)
        return 2
    try:
        scen = load_scenarios(args.scenarios) if args.scenarios else {}
    except (FileNotFoundError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    start = Path(args.robust_start) if args.robust_start else CONFIG / "tuned.xi.npy"
    if not start.exists():
        print(f"error: start gains {start} not found; run bmi-tune first (it writes tuned.xi.npy) or pass --robust-start", file=sys.stderr)
        return 2
    try:
        gait = Gait.load(args.gait)
    except GaitFileError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    gait_path = args.gait or default_gait_path()
    out = args.out if args.out != Path(CONFIG / "tuned.yaml") else CONFIG / "robust.yaml"
    json_path = args.json or out.with_name(out.stem + "_report.json")
    t0 = time.perf_counter()
    model = build_model()
    lin = linearize_orbit(model, gait)
    dlin = linearize_disturbances(model, lin)
    print(f"orbit and disturbance linearization: {lin.build_s + dlin.build_s:.1f} s (once per gait)", flush=True)
    xi_start = np.load(start)
    opts = {k: scen[k] for k in ("rho_max", "max_iter", "trust_radius", "ftol", "time_limit", "skip_first_stride",
                                 "max_decoupling_condition") if k in scen}
    opts.setdefault("max_iter", args.robust_iter)
    beta = args.impact_correction
    tuning = robust_tune_biped(dlin, xi_start, k0=args.k0, k1=args.k1, weights=scen.get("weights"), impact_correction=beta,
                               progress=lambda r: print(format_robust_record(r), flush=True), **opts)
    res = tuning.result
    print(f"robust: {res.status}: {res.message}")
    print(f"H-infinity bound {res.gamma_initial:.4f} -> {res.gamma_final:.4f} (certified < {res.certificate.gamma:.4f}, "
          f"min eig {res.certificate.min_eig:.2e}); rho {res.rho_initial:.4f} -> {res.rho_final:.4f} <= {res.rho_max:g}")
    for name in tuning.channels_initial:
        a, b = tuning.channels_initial[name], tuning.channels_final[name]
        print(f"  {name:28s} hinf {a['hinf']:.4f} -> {b['hinf']:.4f}   h2 {a['h2']:.4f} -> {b['h2']:.4f}   dc {a['dc']:.4f} -> {b['dc']:.4f}")
    report = {
        "n_states": 18, "jacobian_shape": [17, 17], "jacobian_full_shape": [18, 18], "n_params": 78, "n_free_params": 42,
        "method": "robust_hinf", "k0": args.k0, "k1": args.k1, "impact_correction": beta, "gait": str(gait_path), "start": str(start),
        "scenarios": str(args.scenarios) if args.scenarios else None,
        "rho_initial": res.rho_initial, "rho_final": res.rho_final, "rho_max": res.rho_max,
        "status": res.status, "message": res.message, "iterations": res.iterations, "residual": res.residual,
        "history": [r.__dict__ for r in res.history],
        "hinf_gain_initial": res.gamma_initial, "hinf_gain_final": res.gamma_final,
        "hinf_certified_bound": res.certificate.gamma, "hinf_certificate_min_eig": res.certificate.min_eig,
        "decay_certificate_min_eig": res.decay_min_eig,
        "weights": tuning.weights, "skip_first_stride": opts.get("skip_first_stride", True),
        "channels_initial": tuning.channels_initial, "channels_final": tuning.channels_final,
        "wall_s": tuning.wall_s, "evaluation_s": tuning.evaluation_s,
        "decoupling_condition_initial": tuning.decoupling_initial, "decoupling_condition_final": tuning.decoupling_final,
    }
    if res.gamma_final >= res.gamma_initial:
        print("the robust tuner did not lower the bound: not writing gains", file=sys.stderr)
        _write(json_path, report)
        return 1
    hum, pro = gains_from_xi(tuning.xi, k0=args.k0, k1=args.k1, impact_correction=beta)
    comment = (f"Robust (H-infinity) gains by bmi-tune --robust from {start.name} on {gait_path.name}:\n"
               f"bound {res.gamma_initial:.4f} -> {res.gamma_final:.4f}, rho(A) {res.rho_initial:.4f} -> {res.rho_final:.4f}")
    write_gains_yaml(out, hum, pro, comment)
    np.save(out.with_suffix(".xi.npy"), tuning.xi)
    report["gains_file"] = str(out)
    print(f"wrote {out}")
    if not args.no_proof:
        from .cli import _proof

        proof = _proof(model, gait_path, xi_start, tuning.xi, args)
        # _proof labels the gains it was given "tuned" and the start "initial": here the start is the tuned set
        report.update({k.replace("_initial", "_start"): v for k, v in proof.items()})
    report["total_wall_s"] = time.perf_counter() - t0
    _write(json_path, report)
    return 0


def _write(path, report):
    if str(path) == STDOUT:  # --json alone or --json -: the report on stdout (biped_core.cli_text)
        sys.stdout.write(json.dumps(report, default=float) + "\n")
        return
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(report, indent=1, default=float))
    print(f"wrote {path}")
