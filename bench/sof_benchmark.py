"""Static-output-feedback (SOF) benchmark from the literature: bmi_tuner.tune against a naive baseline.

    nice -n 10 python bench/sof_benchmark.py --json bench/results/sof_benchmark.json > /tmp/sof.log
    python bench/sof_benchmark.py --only AC1,HE1 --methods tune,paper     # a few problems, other columns
    python bench/sof_benchmark.py --render bench/results/sof_benchmark.json --markdown docs/results/sof_benchmark.md
    python bench/sof_benchmark.py --scalar-scan        # single-gain plants: smallest abscissa over a gain grid

The problems are the open-loop unstable (spectral abscissa >= 0) plants with n <= 20 of COMPleib
(F. Leibfritz, 2004) stored in ``bench/data/sof/*.json``, each file naming the library, the original
publication and the transcription. A plant ``x' = A x + B u, y = C x`` with ``u = K y`` (K a full
m x p matrix, xi = vec(K) row by row) is posed to the tuner as the held-out set does: through the
Euler map ``A(K) = I + h (A + B K C)``, ``dA/dK_ij = h B e_i e_j^T C``, from K = 0, with the public call
``tune(jacobian, sensitivity, xi0, max_iter=30, time_limit=20)``. Columns (``--methods``):

* ``tune``: that call (phase 0 + BMI, defaults);
* ``baseline``: scipy BFGS on the spectral abscissa of ``A + B K C`` with its exact gradient, 10 s,
  then Nelder-Mead from BFGS's best point, 10 s (:func:`bmi_tuner.baseline.minimize_spectral_abscissa`):
  the same 20 s budget per problem;
* ``continuous``: :func:`bmi_tuner.continuous.tune_continuous` (no Euler map: Cayley transform of
  ``A + B K C``), same budget;
* ``paper``: ``tune(..., phase0=False)``, the BMI alone as before phase 0 existed (the diagnosis).

Success for every column: spectral abscissa of ``A + B K C`` < -1e-6 at the returned K. The table and a
JSON document (stamped with the commit and the machine; load average recorded, since the 2-core machine
is shared) are written; timings are wall times under that load.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "bench" / "data" / "sof"
#: Success threshold on the closed-loop spectral abscissa (the held-out criterion).
ALPHA_OK = -1e-6
#: Euler step of the posed problems (s); small, as in the held-out set.
DEFAULT_H = 1e-2
METHODS = ("tune", "baseline", "continuous", "paper")


def load_problems(names=None) -> list[dict]:
    """The stored problems (sorted by name), optionally only those in ``names``."""
    out = []
    for path in sorted(DATA.glob("*.json")):
        rec = json.loads(path.read_text())
        if names and rec["name"] not in names:
            continue
        rec["A"], rec["B"], rec["C"] = (np.array(rec[k], dtype=float) for k in ("A", "B", "C"))
        out.append(rec)
    if names:
        missing = set(names) - {r["name"] for r in out}
        if missing:
            raise SystemExit(f"unknown problem(s) {sorted(missing)}; stored: {[p.stem for p in sorted(DATA.glob('*.json'))]}")
    return out


def feedback_basis(B: np.ndarray, C: np.ndarray) -> np.ndarray:
    """``dM/dK_ij = B[:, i] C[j, :]`` for every entry of K (m x p, row by row), shape (m p, n, n)."""
    return np.einsum("ai,jb->ijab", B, C).reshape(B.shape[1] * C.shape[0], B.shape[0], C.shape[1])


def closed_loop(prob, xi) -> np.ndarray:
    return prob["A"] + np.tensordot(xi, prob["basis"], axes=1)


def abscissa(M) -> float:
    return float(np.max(np.linalg.eigvals(M).real))


def run_tune(prob, h, time_limit, **opts):
    from bmi_tuner import tune

    n = prob["A"].shape[0]
    S = h * prob["basis"]
    res = tune(lambda xi: np.eye(n) + h * closed_loop(prob, xi), lambda xi: S.copy(), np.zeros(S.shape[0]),
               max_iter=30, time_limit=time_limit, **opts)
    return res.xi, {"status": res.status, "iterations": res.iterations, "rho": res.spectral_radius,
                    "bmi_statuses": [r.bmi_status for r in res.history], "message": res.message}


def run_continuous(prob, time_limit):
    from bmi_tuner.continuous import tune_continuous

    basis = prob["basis"]
    res, s = tune_continuous(lambda xi: closed_loop(prob, xi), lambda xi: basis.copy(), np.zeros(basis.shape[0]),
                             max_iter=30, time_limit=time_limit)
    return res.xi, {"status": res.status, "iterations": res.iterations, "rho_cayley": res.spectral_radius, "scale": s,
                    "message": res.message}


def run_baseline(prob, time_limit):
    from bmi_tuner.baseline import minimize_spectral_abscissa

    basis = prob["basis"]
    half = time_limit / 2.0
    r1 = minimize_spectral_abscissa(lambda xi: closed_loop(prob, xi), np.zeros(basis.shape[0]), sensitivity=lambda xi: basis,
                                    method="bfgs", time_limit=half, target=ALPHA_OK)
    info = {"bfgs": r1.status, "bfgs_alpha": r1.spectral_radius, "bfgs_s": r1.elapsed}
    xi = r1.xi
    if not r1.converged:
        r2 = minimize_spectral_abscissa(lambda x: closed_loop(prob, x), r1.xi, method="nelder-mead", time_limit=half, target=ALPHA_OK)
        info.update({"nelder_mead": r2.status, "nelder_mead_alpha": r2.spectral_radius, "nelder_mead_s": r2.elapsed})
        if r2.spectral_radius < r1.spectral_radius:
            xi = r2.xi
    return xi, info



def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="bench/sof_benchmark.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--only", default="", help="comma-separated problem names (default: all stored)")
    ap.add_argument("--methods", default="tune,baseline,continuous", help=f"comma-separated subset of {','.join(METHODS)}")
    ap.add_argument("--h", type=float, default=DEFAULT_H, help=f"Euler step of the posed problems (default {DEFAULT_H:g})")
    ap.add_argument("--time-limit", type=float, default=20.0, help="wall-time budget per problem and method, s (20)")
    ap.add_argument("--json", default=None, help="write the results here")
    ap.add_argument("--markdown", default=None, help="write the table as a markdown page here")
    ap.add_argument("--render", default=None, help="do not run: render --markdown from this results JSON")
    ap.add_argument("--scalar-scan", action="store_true",
                    help="do not run: for plants with one gain (m = p = 1), the smallest abscissa over k in +-[1e-4, 1e6]")
    args = ap.parse_args(argv)
    if args.scalar_scan:
        grid = np.logspace(-4, 6, 20001)
        for prob in load_problems([x for x in args.only.split(",") if x] or None):
            if prob["m"] * prob["p"] != 1:
                continue
            b = feedback_basis(prob["B"], prob["C"])[0]
            ks = np.concatenate([-grid[::-1], [0.0], grid])
            al = np.array([abscissa(prob["A"] + k * b) for k in ks])
            i = int(np.argmin(al))
            print(f"{prob['name']}: smallest spectral abscissa over {ks.size} gains k in +-[1e-4, 1e6]: {al[i]:+.4g} at k = {ks[i]:.4g}")
        return 0
    if args.render:
        doc = json.loads(Path(args.render).read_text())
        page = markdown(doc, args.render)
        if args.markdown:
            Path(args.markdown).parent.mkdir(parents=True, exist_ok=True)
            Path(args.markdown).write_text(page)
            print(f"bench/sof_benchmark.py: wrote {args.markdown}")
        else:
            print(page)
        return 0
    methods = [m for m in args.methods.split(",") if m]
    bad = [m for m in methods if m not in METHODS]
    if bad:
        ap.error(f"unknown method(s) {bad}; choose from {METHODS}")
    probs = load_problems([x for x in args.only.split(",") if x] or None)
    from biped_core.provenance import git_commit, run_meta

    meta = run_meta(command="python bench/sof_benchmark.py " + " ".join(argv if argv is not None else sys.argv[1:]))
    commit = git_commit() or "unknown"  # the code this process imports (a later commit does not change a running process)
    dirty = subprocess.run(["git", "status", "--porcelain", "src"], cwd=REPO, capture_output=True, text=True).stdout.strip() != ""
    import bmi_tuner.baseline  # noqa: F401  (import cvxpy and scipy before the clocks start)
    import bmi_tuner.continuous  # noqa: F401
    rows = []
    head = f"{'problem':7s} {'n':>3s} {'m':>2s} {'p':>2s} {'alpha0':>8s} " + " ".join(f"{m + ' alpha':>17s} {'s':>5s}" for m in methods)
    print(head, flush=True)
    for prob in probs:
        prob["basis"] = feedback_basis(prob["B"], prob["C"])
        row = {"name": prob["name"], "n": prob["n"], "m": prob["m"], "p": prob["p"],
               "alpha_open_loop": prob["open_loop_spectral_abscissa"], "source": prob["original_source"]}
        cells = []
        for meth in methods:
            t0 = time.perf_counter()
            if meth == "tune":
                xi, info = run_tune(prob, args.h, args.time_limit)
            elif meth == "paper":
                xi, info = run_tune(prob, args.h, args.time_limit, phase0=False)
            elif meth == "continuous":
                xi, info = run_continuous(prob, args.time_limit)
            else:
                xi, info = run_baseline(prob, args.time_limit)
            sec = time.perf_counter() - t0
            al = abscissa(closed_loop(prob, xi))
            info.update({"alpha": al, "success": bool(al < ALPHA_OK), "seconds": sec, "K": np.asarray(xi).reshape(prob["m"], prob["p"]).tolist()})
            row[meth] = info
            cells.append(f"{al:>+12.4g} {'ok ' if al < ALPHA_OK else 'NO '} {sec:5.1f}")
        rows.append(row)
        print(f"{prob['name']:7s} {prob['n']:3d} {prob['m']:2d} {prob['p']:2d} {prob['open_loop_spectral_abscissa']:+8.3g} " + " ".join(cells), flush=True)
    counts = {m: sum(r[m]["success"] for r in rows) for m in methods}
    total = len(rows)
    print("\nsuccess (spectral abscissa of A + B K C < -1e-6):")
    for m in methods:
        secs = [r[m]["seconds"] for r in rows]
        print(f"  {m:10s} {counts[m]:3d} / {total}  ({100.0 * counts[m] / max(total, 1):.0f} %), wall {sum(secs):.0f} s in all, median {np.median(secs):.2f} s")
    if args.json:
        doc = {"benchmark": "sof_benchmark", "commit": commit + ("+uncommitted src changes" if dirty else ""), "host": platform.node(), "cpus": os.cpu_count(),
               "python": sys.version.split()[0], "load_avg_at_end": os.getloadavg(), "h": args.h, "time_limit": args.time_limit,
               "alpha_ok": ALPHA_OK, "methods": methods, "success": counts, "problems": total, "rows": rows,
               "command": meta["command"], "meta": meta}
        path = Path(args.json)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(doc, indent=1) + "\n")
        print(f"bench/sof_benchmark.py: wrote {path}")
        if args.markdown:
            Path(args.markdown).parent.mkdir(parents=True, exist_ok=True)
            Path(args.markdown).write_text(markdown(doc, args.json))
            print(f"bench/sof_benchmark.py: wrote {args.markdown}")
    return 0


def markdown(doc: dict, source: str) -> str:
    """The results page: one row per problem, the counts, the stamp (generated, never hand-edited)."""
    methods = doc["methods"]
    names = {"tune": "tune (Euler map, defaults)", "baseline": "baseline (BFGS 10 s + Nelder-Mead 10 s)",
             "continuous": "tune_continuous (Cayley)", "paper": "tune, phase0=False (BMI alone)"}
    out = ["# SOF benchmark: COMPleib plants, tune against the baseline", "",
           f"Generated by `python bench/sof_benchmark.py --render {source} --markdown <this file>` from the results of "
           f"`{doc['command']}` at commit `{doc['commit'][:10]}` on `{doc['host']}` ({doc['cpus']} CPUs, load average at the end "
           f"{', '.join(f'{x:.1f}' for x in doc['load_avg_at_end'])}: wall times are under that load). Euler step h = {doc['h']:g}, "
           f"budget {doc['time_limit']:g} s per problem and method, success = spectral abscissa of A + B K C < {doc['alpha_ok']:g}.", "",
           "| method | stabilized |", "| --- | --- |"]
    for m in methods:
        out.append(f"| {names.get(m, m)} | {doc['success'][m]} / {doc['problems']} |")
    out += ["", "| problem | n | m | p | open-loop alpha | " + " | ".join(f"{m}: alpha, s" for m in methods) + " | source |",
            "| --- | --- | --- | --- | --- | " + " | ".join("---" for _ in methods) + " | --- |"]
    for r in doc["rows"]:
        cells = [f"{r[m]['alpha']:+.3g} {'ok' if r[m]['success'] else '**no**'}, {r[m]['seconds']:.1f}" for m in methods]
        out.append(f"| {r['name']} | {r['n']} | {r['m']} | {r['p']} | {r['alpha_open_loop']:+.3g} | " + " | ".join(cells)
                   + f" | {r['source']} |")
    out += ["", "Data: `bench/data/sof/<problem>.json` (A, B, C with the library, the original publication and the "
            "transcription named in each file).", ""]
    return "\n".join(out)


if __name__ == "__main__":
    sys.exit(main())
