"""Tune the biped from each of the 100 intuitive starts of bench/handover.py with the default options.

    nice -n 10 python bench/intuitive_starts.py --only 0..49 > /tmp/starts_a.log &     # resumable chunks
    nice -n 10 python bench/intuitive_starts.py --only 50..99 > /tmp/starts_b.log &
    python bench/intuitive_starts.py --report --json bench/results/intuitive_starts.json --markdown docs/results/intuitive_starts.md

The starts come from :func:`bmi_tuner.intuitive.intuitive_starts` (the generator ``bench/handover.py``
scans). Each start is tuned by :func:`bmi_tuner.biped.tune_biped` with its defaults (the paper's
single Lyapunov matrix, target rho < 0.5, at most ``DEFAULT_MAX_ITER`` = 40 outer iterations, no
hand-chosen trust radius; a start whose decoupling matrices are near-singular along the orbit is first
moved to the nearest well-conditioned one, :mod:`bmi_tuner.conditioning`) and its outcome written to ``--dir`` as one JSON file per start, so an interrupted run resumes where it
stopped (finished starts are skipped). ``--report`` aggregates the directory: a table (start, rho(A(xi0)),
final rho, iterations, status, wall time) and how many reached rho < 0.5, with the time statistics,
as a JSON document stamped with the commit and the machine. Starts that raise while tuning (a
decoupling matrix that is exactly singular and cannot be repaired) are counted separately.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
DEFAULT_DIR = REPO / "bench" / "results" / "intuitive_starts"
#: The success criterion of the issue (the paper reached 0.4908).
RHO_OK = 0.5


def parse_range(text: str, total: int) -> list[int]:
    """``"i..j"`` (inclusive), ``"i"`` or ``"i,j,k"``; empty: all."""
    if not text:
        return list(range(total))
    out = []
    for part in text.split(","):
        if ".." in part:
            a, b = part.split("..")
            out.extend(range(int(a), int(b) + 1))
        else:
            out.append(int(part))
    bad = [i for i in out if not 0 <= i < total]
    if bad:
        raise SystemExit(f"--only: indices {bad} outside 0..{total - 1}")
    return out



def tune_all(indices, out_dir: Path) -> None:
    from biped_core.gait import Gait
    from biped_core.model import build_model
    from biped_core.poincare import linearize_orbit
    from bmi_tuner.algorithm import format_record
    from bmi_tuner.biped import DEFAULT_MAX_ITER, tune_biped
    from bmi_tuner.intuitive import intuitive_starts

    starts = intuitive_starts()
    from biped_core.provenance import git_commit

    commit = git_commit() or "unknown"  # the code this process imported (later commits do not change a running process)
    todo = [i for i in indices if not (out_dir / f"{i:03d}.json").exists()]
    print(f"{len(indices) - len(todo)} of {len(indices)} starts already done in {out_dir}; tuning {len(todo)}", flush=True)
    if not todo:
        return
    t0 = time.perf_counter()
    lin = linearize_orbit(build_model(), Gait.load())
    print(f"orbit linearization: {time.perf_counter() - t0:.1f} s", flush=True)
    out_dir.mkdir(parents=True, exist_ok=True)
    for i in todo:
        label, xi0 = starts[i]
        t1 = time.perf_counter()
        rec = {"index": i, "start": label, "commit": commit}
        try:
            res = tune_biped(lin, xi0, progress=lambda r: print("   ", format_record(r), flush=True))
            if res.start_repair is not None and res.start_repair.repaired:
                print("   ", res.start_repair.describe(), flush=True)
        except (ValueError, np.linalg.LinAlgError) as exc:  # singular decoupling matrix at xi0
            rec.update(status="not_tunable", reason=str(exc), wall_s=time.perf_counter() - t1)
        else:
            rec.update(status=res.result.status, rho_initial=res.rho_initial, rho_final=res.rho_final,
                       iterations=res.result.iterations, wall_s=res.wall_s, jacobian_s=res.jacobian_s,
                       message=res.result.message, bmi_statuses=[r.bmi_status for r in res.result.history],
                       rho_start=res.rho_start,
                       start_repaired=[] if res.start_repair is None else [f"{a}/{b}" for a, b in res.start_repair.repaired],
                       decoupling_condition_start=None if res.start_repair is None else
                       max(res.start_repair.before.values()),
                       rho_history=[res.rho_start] + [r.rho for r in res.result.history],
                       max_iter=DEFAULT_MAX_ITER, reached=bool(res.rho_final < RHO_OK))
        (out_dir / f"{i:03d}.json").write_text(json.dumps(rec, indent=1) + "\n")
        rho = f"{rec.get('rho_initial', float('nan')):.4g} -> {rec.get('rho_final', float('nan')):.4g}"
        print(f"[{i:3d}] {rec['status']:>12s}  rho {rho}  {rec.get('iterations', 0)} it  {rec['wall_s']:.0f} s  {label}", flush=True)


def report(out_dir: Path, total: int, json_path: str | None, markdown_path: str | None = None) -> None:
    recs = [json.loads(p.read_text()) for p in sorted(out_dir.glob("*.json"))]
    tunable = [r for r in recs if r["status"] != "not_tunable"]
    ok = [r for r in tunable if r.get("reached")]
    walls = np.array([r["wall_s"] for r in tunable]) if tunable else np.zeros(0)
    print(f"{'#':>3s} {'rho0':>8s} {'rho':>8s} {'it':>3s} {'status':>12s} {'wall s':>7s}  start")
    for r in recs:
        print(f"{r['index']:3d} {r.get('rho_initial', float('nan')):8.4g} {r.get('rho_final', float('nan')):8.4g} "
              f"{r.get('iterations', 0):3d} {r['status']:>12s} {r['wall_s']:7.0f}  {r['start']}")
    within10 = [r for r in ok if r.get("iterations", 0) <= 10]
    print(f"\nfinished {len(recs)} of {total} starts ({len(recs) - len(tunable)} not tunable: singular decoupling matrix); "
          f"rho < {RHO_OK:g} reached from {len(ok)} of {len(tunable)} tunable finished starts ({len(within10)} in <= 10 iterations)")
    if len(walls):
        print(f"wall time per start: median {np.median(walls):.0f} s, max {walls.max():.0f} s, total {walls.sum():.0f} s "
              f"(shared 2-core machine, under load)")
    if json_path:
        from biped_core.provenance import git_commit, run_meta

        doc = {"benchmark": "intuitive_starts", "meta": run_meta(command="python bench/intuitive_starts.py --report"), "commit": git_commit() or "unknown", "host": platform.node(), "cpus": os.cpu_count(),
               "load_avg_at_report": os.getloadavg(), "rho_ok": RHO_OK, "total_starts": total, "finished": len(recs),
               "not_tunable": len(recs) - len(tunable), "reached": len(ok), "reached_within_10": len(within10), "tunable_finished": len(tunable),
               "wall_s_median": float(np.median(walls)) if len(walls) else None,
               "wall_s_max": float(walls.max()) if len(walls) else None,
               "iterations_median": float(np.median([r.get("iterations", 0) for r in tunable])) if tunable else None,
               "iterations_max": int(max((r.get("iterations", 0) for r in tunable), default=0)),
               "repaired": sum(1 for r in tunable if r.get("start_repaired")), "rows": recs,
               "commits_of_rows": sorted({r.get("commit", "unknown") for r in recs})}
        path = Path(json_path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(doc, indent=1) + "\n")
        print(f"bench/intuitive_starts.py: wrote {path}")
    if markdown_path:
        lines = ["# The biped tuned from the intuitive starts of bench/handover.py", "",
                 f"Generated by `python bench/intuitive_starts.py --report --markdown <this file>` from the per-start JSON in "
                 f"`{out_dir.relative_to(REPO) if out_dir.is_relative_to(REPO) else out_dir}` (code commit(s) "
                 f"{', '.join(c[:10] for c in sorted({r.get('commit', 'unknown') for r in recs}))}, host `{platform.node()}`, "
                 f"shared 2-core machine: wall times are under load). Defaults of `tune_biped` (target rho < {RHO_OK:g}, "
                 f"at most {max((r.get('max_iter', 10) for r in recs), default=10)} outer iterations, no trust radius given).", "",
                 f"Finished {len(recs)} of {total} starts; rho < {RHO_OK:g} reached from **{len(ok)} of {len(tunable)}** tunable "
                 f"finished starts ({len(recs) - len(tunable)} not tunable), {len(within10)} of them in <= 10 iterations.", ""]
        if len(walls):
            lines += [f"Wall time per start: median {np.median(walls):.0f} s, max {walls.max():.0f} s.", ""]
        lines += ["Max cond(D): the largest condition number of a decoupling matrix along the orbit at xi0; a start above "
                  "100 is first moved to the nearest output matrices with cond <= 100 (`bmi_tuner.conditioning`), and "
                  "'rho start' is rho(A) there.", "",
                  "| # | rho(A(xi0)) | max cond(D) | rho start | final rho | iterations | status | wall s | start |",
                  "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
        for r in recs:
            cond = r.get("decoupling_condition_start")
            lines.append(f"| {r['index']} | {r.get('rho_initial', float('nan')):.4g} | {'' if cond is None else f'{cond:.3g}'} | "
                         f"{r.get('rho_start', r.get('rho_initial', float('nan'))):.4g} | {r.get('rho_final', float('nan')):.4g} | "
                         f"{r.get('iterations', 0)} | {r['status']} | {r['wall_s']:.0f} | {r['start']} |")
        Path(markdown_path).parent.mkdir(parents=True, exist_ok=True)
        Path(markdown_path).write_text("\n".join(lines) + "\n")
        print(f"bench/intuitive_starts.py: wrote {markdown_path}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="bench/intuitive_starts.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--only", default="", help="indices to tune, e.g. 0..49 or 3,7 (default: all 100)")
    ap.add_argument("--dir", type=Path, default=DEFAULT_DIR, help="one JSON per start (resumable)")
    ap.add_argument("--report", action="store_true", help="aggregate --dir into a table (and --json) instead of tuning")
    ap.add_argument("--json", default=None, help="with --report: write the aggregate here")
    ap.add_argument("--markdown", default=None, help="with --report: write the table as a markdown page here")
    args = ap.parse_args(argv)
    from bmi_tuner.intuitive import HUMAN_KINDS, PROSTHESIS_KINDS

    total = len(HUMAN_KINDS) ** 2 * len(PROSTHESIS_KINDS) ** 2
    if args.report:
        report(args.dir, total, args.json, args.markdown)
    else:
        tune_all(parse_range(args.only, total), args.dir)
    return 0


if __name__ == "__main__":
    sys.exit(main())
