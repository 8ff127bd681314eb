"""When can the tuner still save a walk that starts on the initial gains? The ``--tune-after N`` demo, offline.

The lockstep graph is reproduced by the sampled loop (zero-order hold, 1 kHz, the same core calls; the
graph tests check 1e-9 on the impact states): the walk starts on the initial gains xi0 and the tuned
gains take over at the impact that ends step N, as the controller nodes apply staged gains. For each
start (the exact x*, and x* with the paper's -2 deg/s on the torso roll rate) and each N it prints the
deviation ||x+ - x*|| (2-norm, mirrored) at the hand-over, the steps walked, the final deviation, and
whether the walk converged: completed and ending below ``FLOOR_FACTOR`` times the tuned gains' own
floor (the same walk from x* with the tuned gains from the start, same period).

It also prints the spectral radius of the Poincare map for a family of "physically intuitive" initial
output matrices (what each controller regulates), to show how unstable an intuitive start is on this
model (the paper's xi0: rho 1.7253 on its model; the shipped xi0: 3.89).

    python bench/handover.py [--steps 30] [--max-n 6] [--periods-ms 1] [--gains [LABEL=]FILE ...]
                             [--starts xstar perturbed] [--no-scan] [--json FILE] [--markdown FILE]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
#: A walk "converged" when its last right-stance section deviation is below this multiple of the tuned
#: gains' own floor from x* (the sampled loop's O(dt) offset, 1.3e-2 at 1 ms): the sampled proof walks'
#: factor, 2x, here on the mirrored 2-norm of biped-run.
from biped_core.verification import SAMPLED_FLOOR_FACTOR as FLOOR_FACTOR  # noqa: E402


class SwitchingController:
    """``u = f(t, x, stance)`` that uses ``first`` until the N-th stance change, then ``second``.

    The stance change is seen at the first sample after the impact, exactly when a controller node
    applies gains staged during the step (``apply at the next impact``).
    """

    def __init__(self, first, second, n_switch: int | None):
        self.first, self.second, self.n_switch = first, second, n_switch
        self.changes, self.last = 0, None
        self.active = first

    def __call__(self, t, x, stance):
        if self.last is not None and stance != self.last:
            self.changes += 1
            if self.n_switch is not None and self.changes == self.n_switch:
                self.active = self.second
        self.last = stance
        return self.active(t, x, stance)


def run(model, gait, ctl0, ctl1, x0, n_switch, steps, dt) -> dict:
    from biped_core.layout import Stance
    from biped_core.simulate import simulate_sampled
    from biped_ros.summary import deviation_from

    res = simulate_sampled(model, x0, SwitchingController(ctl0, ctl1, n_switch), steps, dt=dt, raise_on_fall=False)
    # ||x+ - x*|| (mirrored for a left stance start) after every step, as biped-run's summary reports it
    per_step = [deviation_from(gait.x_star, Stance.RIGHT, s.x_plus, Stance(s.stance).other) for s in res.steps]
    # the last return to the right-stance Poincare section
    section = [d for d, s in zip(per_step, res.steps) if Stance(s.stance) is Stance.LEFT]
    at_switch = per_step[n_switch - 1] if n_switch is not None and len(per_step) >= n_switch else float("nan")
    return {
        "n_switch": n_switch,
        "steps": res.n_steps,
        "status": res.status,
        "reason": res.reason,
        "deviation_at_switch": at_switch,
        "final_deviation": section[-1] if section else float("nan"),
        "per_step": per_step,
    }


def intuitive_scan(lin) -> list[tuple[float, str]]:
    """rho(A(xi0)) for combinations of intuitive output choices; sorted, smallest first
    (the generator lives in :mod:`bmi_tuner.intuitive`, shared with ``bench/intuitive_starts.py``)."""
    from bmi_tuner.intuitive import intuitive_scan as scan

    return scan(lin)


def parse_gain_sets(items: list[str]) -> dict[str, Path]:
    """``LABEL=FILE`` or ``FILE`` (labelled by its stem) -> ``{label: path}``; raises SystemExit naming a bad one."""
    out = {}
    for item in items:
        label, sep, path = item.partition("=")
        if not sep:
            label, path = Path(item).stem, item
        if not Path(path).is_file():
            raise SystemExit(f"bench/handover.py: --gains {item!r}: no such parameter file")
        if label in out:
            raise SystemExit(f"bench/handover.py: --gains: label {label!r} given twice")
        out[label] = Path(path)
    return out


def markdown(out: dict) -> str:
    """The hand-over from each start, one column per pushed gain set: steps walked, final deviation, converged."""
    sys.path.insert(0, str(REPO / "bench"))
    from robust_side_by_side import short_reason

    labels = list(out["gains"])
    lines = ["Steps walked from the start on the initial gains xi0, handed over to each set at the impact that ends "
             "the step named (the sampled 1 kHz loop of the lockstep graph); **bold**: fell, and why.", "",
             "| start | hand-over after step | deviation at hand-over | " + " | ".join(labels) + " |",
             "|---|---|---|" + "---|" * len(labels)]
    rows = out["rows"]
    keys = []
    for r in rows:
        k = (r["start"], r["n_switch"], r["period_ms"])
        if k not in keys:
            keys.append(k)
    for k in keys:
        cells = {r["gains"]: r for r in rows if (r["start"], r["n_switch"], r["period_ms"]) == k}
        any_r = next(iter(cells.values()))
        n = "never (initial gains only)" if k[1] is None else str(k[1])
        dev = "—" if k[1] is None else f"{any_r['deviation_at_switch']:.3g}"
        row = []
        for label in labels:
            r = cells.get(label)
            if r is None:
                row.append("")
            elif r["status"] == "completed":
                row.append(f"{r['steps']}, final {r['final_deviation']:.3g}" + (", **converged**" if r["converged"] else ", not converged"))
            else:
                row.append(f"**{r['steps']}** ({short_reason(r['reason'])})")
        lines.append(f"| {k[0]} | {n} | {dev} | " + " | ".join(row) + " |")
    m = out["meta"]
    lines.append(f"\nFrom: {m['command']} @ {m['git_commit'][:10]} on {m['host']} ({m['cpus']} cores), {m['wall_s']:.0f} s")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="bench/handover.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--max-n", type=int, default=6, help="hand over after steps 1..N (6)")
    ap.add_argument("--periods-ms", type=float, nargs="+", default=[1.0])
    ap.add_argument("--gains", nargs="+", default=[str(REPO / "ros2_ws" / "config" / "tuned.yaml")], metavar="[LABEL=]FILE",
                    help="the gain sets handed over to, each a parameter YAML (e.g. robust=ros2_ws/config/robust.yaml; "
                         "a post-impact correction in the file is used); default: tuned.yaml")
    ap.add_argument("--starts", nargs="+", choices=("xstar", "perturbed"), default=["xstar", "perturbed"],
                    help="the starts: xstar (the exact fixed point) and perturbed (x* with -2 deg/s on the torso roll rate)")
    ap.add_argument("--no-scan", action="store_true", help="skip the scan of intuitive initial outputs")
    ap.add_argument("--feedback-torque-limit", type=float, default=0.0, metavar="N_M",
                    help="both controllers, before and after the hand-over, clip each joint's feedback torque at "
                         "+-N_M N m (biped_core.controllers.OutputZeroingController; 0, default: the paper's law)")
    ap.add_argument("--json", type=Path, help="write every row here")
    ap.add_argument("--markdown", type=Path, help="write the side-by-side table of the gain sets here")
    args = ap.parse_args(argv)
    gain_sets = parse_gain_sets(args.gains)
    from biped_core.controllers import check_feedback_torque_limit

    try:
        lim = check_feedback_torque_limit(args.feedback_torque_limit)
    except ValueError as exc:
        ap.error(f"--feedback-torque-limit: {exc}")

    import os
    import platform

    from biped_core.closed_loop import decentralized_controller
    from biped_core.gains import initial_gains
    from biped_core.gains_io import load_gains_yaml
    from biped_core.gait import Gait
    from biped_core.layout import COORDINATE_NAMES, NQ
    from biped_core.model import build_model
    from biped_core.provenance import git_commit

    wall0 = time.perf_counter()
    model, gait = build_model(), Gait.load()
    ctl0 = decentralized_controller(model, gait, *initial_gains(), feedback_torque_limit=lim)
    targets = {label: decentralized_controller(model, gait, *load_gains_yaml(path), feedback_torque_limit=lim)
               for label, path in gain_sets.items()}
    starts = {}
    if "xstar" in args.starts:
        starts["x*"] = gait.x_star.copy()
    if "perturbed" in args.starts:
        xp = gait.x_star.copy()
        xp[NQ + COORDINATE_NAMES.index("torso_roll")] += np.radians(-2.0)
        starts["x* -2 deg/s d torso_roll"] = xp
    out = {"rows": [], "floor": {}, "floor_factor": FLOOR_FACTOR,
           "gains": {label: os.path.relpath(path, REPO) for label, path in gain_sets.items()}, "feedback_torque_limit": lim}
    for p in args.periods_ms:
        dt = p / 1e3
        for label, ctl1 in targets.items():
            t0 = time.perf_counter()
            ref = run(model, gait, ctl1, ctl1, gait.x_star, None, args.steps, dt)
            floor = ref["final_deviation"]
            out["floor"][p if len(targets) == 1 else f"{label} {p:g}"] = floor
            print(f"handover to {label}, ZOH {p:g} ms, {args.steps} steps: {label} gains from x* end at {floor:.3g} (the floor; "
                  f"converged = below {FLOOR_FACTOR:g}x that; {time.perf_counter() - t0:.0f} s)", flush=True)
            for start, x0 in starts.items():
                alone = None
                for n in [None, *range(1, args.max_n + 1)]:
                    if alone is not None and alone["status"] != "completed" and n > alone["steps"]:
                        print(f"  {start:<26s} (no hand-over after step {n} or later: the initial gains fall in step {alone['steps'] + 1})")
                        break
                    t0 = time.perf_counter()
                    r = run(model, gait, ctl0, ctl1, x0, n, args.steps, dt)
                    alone = r if n is None else alone
                    r["converged"] = bool(r["status"] == "completed" and r["final_deviation"] < FLOOR_FACTOR * floor)
                    r.update(start=start, period_ms=p, gains=label)
                    out["rows"].append(r)
                    what = "initial gains only" if n is None else f"{label} after step {n}"
                    at = "" if n is None else f"deviation at the hand-over {r['deviation_at_switch']:.3g}; "
                    end = (f"walked {r['steps']} of {args.steps}, final {r['final_deviation']:.3g}" if r["status"] == "completed"
                           else f"fell in step {r['steps'] + 1} ({r['reason']})")
                    print(f"  {start:<26s} {what:<20s} {at}{end} -> {'CONVERGED' if r['converged'] else 'no'} "
                          f"({time.perf_counter() - t0:.0f} s)", flush=True)
    out["meta"] = {"command": " ".join(["python", "bench/handover.py", *(argv if argv is not None else sys.argv[1:])]),
                   "git_commit": git_commit() or "unknown", "host": platform.node(), "cpus": os.cpu_count(),
                   "wall_s": time.perf_counter() - wall0}
    if not args.no_scan:
        from biped_core.poincare import linearize_orbit

        t0 = time.perf_counter()
        scan = intuitive_scan(linearize_orbit(model, gait))
        out["scan"] = [{"rho": r, "outputs": s} for r, s in scan]
        print(f"\nrho(A(xi0)) of {len(scan)} intuitive initial output choices ({time.perf_counter() - t0:.0f} s), smallest first:")
        for r, s in scan[:5]:
            print(f"  {r:8.4g}  {s}")
        pick = {r_s[1]: r_s[0] for r_s in scan}
        shipped = pick["human torso (own stance) / thigh (own swing); prosthesis joints / joints"]
        joints = pick["human joints (own stance) / joints (own swing); prosthesis joints / joints"]
        print(f"  ... largest {scan[-1][0]:.4g}; the shipped xi0 (human torso / thigh, prosthesis joints): {shipped:.4g}; "
              f"both tracking their own joints: {joints:.4g}")
    out["meta"]["wall_s"] = time.perf_counter() - wall0
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(out, indent=1))
        print(f"wrote {args.json}")
    if args.markdown:
        args.markdown.write_text(markdown(out) + "\n")
        print(f"wrote {args.markdown}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
