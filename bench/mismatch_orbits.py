"""Why the mass rows fall: the mismatched plant's own periodic walk, followed along the mass error.

For each gain set and each mass row (prosthesis and human, lighter and heavier), the fixed point of the
mismatched plant's two-step stride map is followed from the nominal plant outwards
(:func:`biped_core.plant_orbit.orbit_continuation`: Newton on the full nonlinear model, each level started
from the last), and at each level the walk's stability (rho of the difference Jacobian, the dominant
eigenvalue and the states of its mode) and its margins (smallest normal force, largest friction ratio and
torque) are recorded. The controllers keep the nominal model, as in ``bench/robustness.py``.

    python bench/mismatch_orbits.py [--gains tuned robust] [--tuned FILE] [--robust FILE]
                                    [--rows prosthesis_down prosthesis_up human_down human_up]
                                    [--feedback-torque-limit N_M] [--workers 2]
                                    [--json docs/data/mismatch_orbits.json] [--markdown FILE]
    python bench/mismatch_orbits.py --from-json docs/data/mismatch_orbits.json --markdown docs/robust_results_mismatch.md

What a row says (``summarize``): up to which level the mismatched walk exists and is stable; where its
rho first reaches 1 and how (the dominant eigenvalue: real and negative is a period doubling -- the walk
becomes a two-stride limp --, real and positive a fold, complex an oscillatory instability); where its
smallest normal force first drops to zero (the periodic walk itself would lift a foot: no walk of these
gains exists there, whatever the start); and where the continuation lost it (the message of the last
failed level). One line per level goes to stderr as it is solved.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))

#: Mass rows: (plant parameter, levels in the order they are followed).
ROWS = {
    "prosthesis_down": ("prosthesis_mass_scale", (0.9, 0.8, 0.7, 0.6)),
    "prosthesis_up": ("prosthesis_mass_scale", (1.1, 1.2, 1.3, 1.4)),
    "human_down": ("human_mass_scale", (0.95, 0.9, 0.85, 0.8, 0.75, 0.7)),
    "human_up": ("human_mass_scale", (1.05, 1.1, 1.15, 1.2, 1.25, 1.3)),
}
GAIN_FILES = {"tuned": REPO / "ros2_ws" / "config" / "tuned.yaml", "robust": REPO / "ros2_ws" / "config" / "robust.yaml"}


def run_row(job: tuple) -> dict:
    """One continuation: ``(gains label, gains file, row name, feedback torque limit)``."""
    from biped_core.closed_loop import decentralized_controller
    from biped_core.controllers import orbit_decoupling
    from biped_core.gait import Gait
    from biped_core.gains_io import load_gains_yaml
    from biped_core.model import build_model
    from biped_core.plant_orbit import orbit_continuation
    from biped_core.subject import subject_or_default

    label, path, row, limit = job
    param, levels = ROWS[row]
    subject = subject_or_default(None)
    model = build_model(subject)
    gait = Gait.load(None)
    human, prosthesis = load_gains_yaml(path)
    ctrl = decentralized_controller(model, gait, human, prosthesis, decoupling=orbit_decoupling(model, gait),
                                    feedback_torque_limit=limit)

    def make_plant(level):
        return build_model(subject.body_parameters(**{param: level}), subject=subject)

    def progress(pt):
        o = pt.orbit
        rho = "-" if o.rho is None else f"{o.rho:.3f}"
        fn = "-" if o.margins is None else f"{o.margins.min_normal_force_n:.0f} N"
        print(f"mismatch_orbits: {label} {row} {param} {pt.level:.4f}: {o.status} in {o.iterations} steps, rho {rho}, "
              f"min normal force {fn}, {o.wall_s:.0f} s", file=sys.stderr, flush=True)

    t0 = time.perf_counter()
    points = orbit_continuation(make_plant, ctrl, levels, gait.x_star, progress=progress)
    return {"gains": label, "gains_file": str(path), "row": row, "parameter": param, "levels": list(levels),
            "feedback_torque_limit": limit, "wall_s": time.perf_counter() - t0,
            "points": [{"level": p.level, **p.orbit.as_dict()} for p in points]}  # fmt: skip


def _kind(eig) -> str:
    re_, im = eig
    if abs(im) > 1e-6:
        return "complex pair (oscillatory)"
    return "real, negative (period doubling: a two-stride limp)" if re_ < 0 else "real, positive (fold)"


def summarize(result: dict) -> dict:
    """Edges of one row (see the module docstring)."""
    pts = result["points"]
    ok = [p for p in pts if p["status"] == "converged"]
    stable = [p for p in ok if p["rho"] < 1 and p["margins"] and p["margins"]["min_normal_force_n"] > 0]
    unstable = next((p for p in ok if p["rho"] >= 1), None)
    lifting = next((p for p in ok if p["margins"] and p["margins"]["min_normal_force_n"] <= 0), None)
    failed = pts[-1] if pts and pts[-1]["status"] != "converged" else None
    out = {
        "gains": result["gains"], "row": result["row"], "parameter": result["parameter"],
        "target": result["levels"][-1],
        "last_stable_level": stable[-1]["level"] if stable else None,
        "last_stable_rho": stable[-1]["rho"] if stable else None,
        "last_stable_min_normal_force_n": stable[-1]["margins"]["min_normal_force_n"] if stable else None,
        "last_stable_max_friction_ratio": stable[-1]["margins"]["max_friction_ratio"] if stable else None,
        "last_stable_max_torque_nm": stable[-1]["margins"]["max_abs_torque_nm"] if stable else None,
        "unstable_level": unstable["level"] if unstable else None,
        "unstable_rho": unstable["rho"] if unstable else None,
        "unstable_kind": _kind(unstable["eigenvalues"][0]) if unstable else None,
        "unstable_mode": unstable["dominant_mode"] if unstable else None,
        "lift_off_level": lifting["level"] if lifting else None,
        "lost_level": failed["level"] if failed else None,
        "lost_message": failed["message"] if failed else None,
        "reached_target": bool(ok) and ok[-1]["level"] == result["levels"][-1],
    }  # fmt: skip
    return out


def _pct(level) -> str:
    return "-" if level is None else f"{(level - 1) * 100:+.1f} %"


def markdown(results: list[dict]) -> str:
    """One table per gain set: the edges of every row."""
    lines = []
    for gains in dict.fromkeys(r["gains"] for r in results):
        lines += [f"**{gains}**", "",
                  "| row | stable periodic walk up to (rho, min normal force, max friction ratio, max torque) | rho >= 1 from (eigenvalue) | min normal force <= 0 from | orbit lost at |",
                  "|---|---|---|---|---|"]  # fmt: skip
        for r in results:
            if r["gains"] != gains:
                continue
            s = summarize(r)
            who = "prosthesis" if s["parameter"].startswith("prosthesis") else "human"
            stable = ("none" if s["last_stable_level"] is None else
                      f"{_pct(s['last_stable_level'])} ({s['last_stable_rho']:.3f}, {s['last_stable_min_normal_force_n']:.0f} N, "
                      f"{s['last_stable_max_friction_ratio']:.2f}, {s['last_stable_max_torque_nm']:.0f} N m)")  # fmt: skip
            unstable = "-" if s["unstable_level"] is None else f"{_pct(s['unstable_level'])} (rho {s['unstable_rho']:.3f}, {s['unstable_kind']})"
            lost = "-" if s["lost_level"] is None else f"{_pct(s['lost_level'])}: {s['lost_message']}"
            lines.append(f"| {who} mass to {_pct(s['target'])} | {stable} | {unstable} | {_pct(s['lift_off_level'])} | {lost} |")
        lines.append("")
    return "\n".join(lines)


def _page(doc: dict) -> str:
    """The tables of a results file, headed by the command and the commit and machine it was run on."""
    meta = doc.get("meta", {})
    commit = (meta.get("git_commit") or "commit not recorded")[:7] + (" with uncommitted changes" if meta.get("git_dirty") else "")
    limit = {r.get("feedback_torque_limit", 0.0) for r in doc["rows"]}
    head = (f"Generated by `python bench/mismatch_orbits.py --from-json FILE` from `{meta.get('command', '?')}` "
            f"(commit {commit} on {meta.get('host', '?')}, {meta.get('cpus', '?')} cores, {doc.get('wall_s', 0):.0f} s; "
            f"feedback torque limit {', '.join(f'{v:g}' for v in sorted(limit))} N m, 0 = off).")
    if not doc.get("complete", True):
        head += (f" **Incomplete**: the campaign was stopped after {len(doc['rows'])} rows; the rows of the command "
                 "that are not below did not finish.")
    return head + "\n\n" + markdown(doc["rows"])


def build_parser():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--gains", nargs="+", default=["tuned", "robust"], choices=tuple(GAIN_FILES))
    p.add_argument("--tuned", type=Path, default=GAIN_FILES["tuned"], help="the tuned gain file")
    p.add_argument("--robust", type=Path, default=GAIN_FILES["robust"], help="the robust gain file")
    p.add_argument("--rows", nargs="+", default=list(ROWS), choices=tuple(ROWS))
    p.add_argument("--feedback-torque-limit", type=float, default=0.0, metavar="N_M",
                   help="both controllers clip each joint's feedback torque at +-N_M N m (0: off)")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--json", type=Path, help="write every level of every row here")
    p.add_argument("--markdown", type=Path, help="write the edge tables here")
    p.add_argument("--from-json", type=Path, metavar="FILE", help="no run: the tables of a results file written by --json")
    return p


def main(argv=None) -> int:
    from multiprocessing import Pool

    from biped_core.controllers import check_feedback_torque_limit
    from biped_core.errors import ParameterError
    from biped_core.provenance import run_meta

    args = build_parser().parse_args(argv)
    if args.from_json is not None:
        try:
            doc = json.loads(args.from_json.read_text())
            text = _page(doc)
        except (OSError, ValueError, KeyError) as exc:
            print(f"mismatch_orbits: --from-json {args.from_json}: {type(exc).__name__}: {exc}", file=sys.stderr)
            return 2
        print(text)
        if args.markdown:
            args.markdown.write_text(text + "\n")
        return 0
    try:
        limit = check_feedback_torque_limit(args.feedback_torque_limit)
    except ParameterError as exc:
        print(f"mismatch_orbits: --feedback-torque-limit: {exc}", file=sys.stderr)
        return 2
    files = {"tuned": args.tuned, "robust": args.robust}
    for g in args.gains:
        if not files[g].is_file():
            print(f"mismatch_orbits: the {g} gain file {files[g]} does not exist (pass --{g} FILE)", file=sys.stderr)
            return 2
    jobs = [(g, str(files[g]), row, limit) for g in args.gains for row in args.rows]
    t0 = time.perf_counter()
    command = " ".join(["python bench/mismatch_orbits.py", *(argv if argv is not None else sys.argv[1:])])
    results: list[dict] = []

    def write(complete: bool) -> dict:
        # rewritten after every row, so a campaign that is stopped keeps what it finished
        done = sorted(results, key=lambda r: jobs.index((r["gains"], r["gains_file"], r["row"], r["feedback_torque_limit"])))
        doc = {"meta": run_meta(command=command), "complete": complete, "wall_s": time.perf_counter() - t0,
               "rows": done, "summary": [summarize(r) for r in done]}  # fmt: skip
        if args.json:
            args.json.parent.mkdir(parents=True, exist_ok=True)
            args.json.write_text(json.dumps(doc, indent=1) + "\n")
        return doc

    if args.workers > 1:
        with Pool(min(args.workers, len(jobs))) as pool:
            for r in pool.imap_unordered(run_row, jobs, chunksize=1):
                results.append(r)
                write(False)
    else:
        for j in jobs:
            results.append(run_row(j))
            write(False)
    doc = write(True)
    text = _page(doc)
    print(text)
    if args.markdown:
        args.markdown.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
