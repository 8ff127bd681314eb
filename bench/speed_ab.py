"""Lockstep speed before and after a change, alternating, in one session: the numbers of ``docs/speed.md``.

Runs ``bench/bench_lockstep.py --lockstep-only`` (lockstep runs, each paired with a run of its own
empty-transport floor) and ``bench/bench_tick.py --clock cpu`` of two checkouts in turn (and this checkout's ``bench/bench_pinned.py
--runs 1 --one-reader`` on the code of each: the CPU per message of a plain, a pinned and a one-reader input), ``--rounds``
times (before, after, before, after, ...), so that the machine's load, which changes by the minute on
the shared 2-core machine, hits both alike; each checkout runs its own nodes (``PYTHONPATH`` = its
``src``) and its own floor. Writes one JSON with every run and the medians per side.

Usage: ``python bench/speed_ab.py --before CHECKOUT [--after CHECKOUT] [--rounds 3] [--runs 2] --json FILE``
(``CHECKOUT``: a clone at the commit to compare, e.g. ``git clone --shared . /tmp/before && git -C
/tmp/before checkout COMMIT``; its ``bench/bench_lockstep.py`` and ``bench/bench_tick.py`` must write
``--json`` and ``--pinned-floor``: copy this checkout's into it when the commit predates them). ``--collect DIR`` builds the
JSON from the files an earlier run left in DIR instead of running; ``--tick-only`` reruns only the
``bench_tick`` rounds.
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import subprocess
import sys

import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _run(tree: str, script: str, args: list[str], out: str, scripts: str | None = None) -> None:
    """Run ``bench/script`` of ``scripts`` (default: of ``tree``) on the code of ``tree``."""
    env = dict(os.environ, PYTHONPATH=os.path.join(tree, "src"), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    cmd = ["nice", "-n", "10", sys.executable, os.path.join(scripts or tree, "bench", script), *args, "--json", out]
    print(f"$ PYTHONPATH={env['PYTHONPATH']} {' '.join(cmd[3:])}", flush=True)
    subprocess.run(cmd, env=env, check=True)


def _median(rows: list, key: str):
    vals = [r[key] for r in rows if r.get(key) is not None]
    return float(np.median(vals)) if vals else None


def critical_path(p50_us: dict, floor_wall_per_sim: float) -> dict:
    """The work a lockstep tick waits for, from the in-process pieces of ``bench_tick`` (p50, us), and
    the ratio to the floor it alone would give: the simulator's advance, sense and sensor messages, the
    slower controller's measurement + command and its command message, the decoding of the last
    command (half of the two). The /biped/state message goes out after the sensor messages and the
    first command is decoded while the second is still on its way, so they are not on the path. In the
    graph each piece costs more than in one hot process, so the ratio is a lower bound."""
    t = p50_us
    us = t["advance"] + t["sense"] + t["to_msgs"] + max(t["human"], t["prosthesis"]) + t["cmd_msgs"] / 2 + t["from_cmd"] / 2
    floor_us = floor_wall_per_sim * 1e3  # wall us per 1 ms tick
    return {"us": float(us), "floor_us_per_tick": float(floor_us), "ratio_lower_bound": float((floor_us + us) / floor_us),
            "plant_us": float(t["advance"] + t["sense"])}


def collect(workdir: str) -> dict:
    """The JSON of ``docs/data/speed_ab.json`` from the per-run files in ``workdir``."""
    out: dict = {"sides": {}}
    for side in ("before", "after"):
        lock = [json.load(open(p)) for p in sorted(glob.glob(os.path.join(workdir, f"lockstep_{side}_*.json")))]
        tick = [json.load(open(p)) for p in sorted(glob.glob(os.path.join(workdir, f"tick_{side}_*.json")))]
        per_msg = [json.load(open(p)) for p in sorted(glob.glob(os.path.join(workdir, f"pinned_{side}_*.json")))]
        runs = []
        for d in lock:
            n = len(d["ratio"])
            for i in range(n):
                pinned = d.get("pinned_floor_wall_per_sim") or [None] * n
                runs.append(dict(d["runs"][i], ratio=d["ratio"][i], lockstep=d["lockstep_wall_per_sim"][i], floor=d["floor_wall_per_sim"][i],
                                 floor_sim_cpu_ms=d["floor_sim_cpu_per_tick_ms"][i], pinned_floor=pinned[i],
                                 ratio_to_pinned_floor=None if pinned[i] is None else d["lockstep_wall_per_sim"][i] / pinned[i]))  # fmt: skip
        med = {k: _median(runs, k) for k in runs[0]} if runs else {}
        ticks = {k: float(np.median([t["p50_us"][k] for t in tick])) for k in tick[0]["p50_us"]} if tick else {}
        out["sides"][side] = {"code": {k: lock[0].get(k) for k in ("git_commit", "git_dirty")} if lock else {},
                              "runs": runs, "median": med, "tick_p50_us": ticks, "n_runs": len(runs)}  # fmt: skip
        if per_msg:  # bench_pinned: the process CPU per message of each kind of input, on this side's code
            rows = {v: [x for d in per_msg for x in d["us_per_message"][v]] for v in per_msg[0]["us_per_message"]}
            out["sides"][side]["reader_us_per_message"] = {v: float(np.median(x)) for v, x in rows.items()}
            out["sides"][side]["reader_us_per_message"]["n_runs"] = len(rows["plain"])
        if ticks and med.get("floor"):
            out["sides"][side]["critical_path"] = critical_path(ticks, med["floor"])
    if lock:
        out.update({k: lock[-1].get(k) for k in ("git_commit", "git_dirty", "host", "cpus", "date")})
    loads = [r["load_average"] for s in out["sides"].values() for r in s["runs"]]
    out["load_average_range"] = [float(min(loads)), float(max(loads))] if loads else []
    b, a = out["sides"]["before"]["median"], out["sides"]["after"]["median"]
    if b and a:
        out["after_over_before"] = {k: a[k] / b[k] for k in ("lockstep", "floor", "sim_cpu_per_tick_ms", "human_controller_cpu_per_tick_ms",
                                                          "prosthesis_controller_cpu_per_tick_ms") if a.get(k) and b.get(k)}  # fmt: skip
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--before", help="checkout of the code before")
    ap.add_argument("--after", default=REPO, help="checkout of the code after (this one)")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--runs", type=int, default=2, help="lockstep runs per side and round")
    ap.add_argument("--workdir", default="/tmp/speed_ab", help="where the per-run JSON files go")
    ap.add_argument("--collect", metavar="DIR", help="only build the JSON from the files in DIR")
    ap.add_argument("--tick-only", action="store_true", help="rerun only the bench_tick rounds (the lockstep files in --workdir stay)")
    ap.add_argument("--json", required=True, metavar="FILE")
    args = ap.parse_args()
    if args.collect:
        workdir = args.collect
    else:
        if not args.before:
            ap.error("--before CHECKOUT is needed (or --collect DIR)")
        workdir = args.workdir
        os.makedirs(workdir, exist_ok=True)
        for old in [] if args.tick_only else glob.glob(os.path.join(workdir, "*_before_*.json")) + glob.glob(os.path.join(workdir, "*_after_*.json")):
            os.remove(old)  # the files of an earlier run would be collected with this one's
        for r in range(1, 0 if args.tick_only else args.rounds + 1):
            for side, tree in (("before", args.before), ("after", args.after)):
                print(f"== round {r}, {side}: load average {os.getloadavg()}", flush=True)
                _run(tree, "bench_lockstep.py", ["--runs", str(args.runs), "--lockstep-only", "--pinned-floor"],
                     os.path.join(workdir, f"lockstep_{side}_{r}.json"))
                # this checkout's bench_pinned on each side's code: what a pinned input costs per message
                _run(tree, "bench_pinned.py", ["--runs", "1", "--one-reader"], os.path.join(workdir, f"pinned_{side}_{r}.json"), scripts=REPO)
        for old in glob.glob(os.path.join(workdir, "tick_*.json")) if args.tick_only else []:
            os.remove(old)
        for r in range(1, args.rounds + 1):
            for side, tree in (("before", args.before), ("after", args.after)):
                _run(tree, "bench_tick.py", ["--clock", "cpu"], os.path.join(workdir, f"tick_{side}_{r}.json"))
    out = collect(workdir)
    with open(args.json, "w") as fh:
        json.dump(out, fh, indent=1)
    for side, s in out["sides"].items():
        m = s["median"]
        if m:
            print(f"{side}: lockstep {m['lockstep']:.2f} / floor {m['floor']:.2f} wall s per sim s, ratio {m['ratio']:.2f} "
                  f"(median of {s['n_runs']} runs); simulator CPU per tick {m.get('sim_cpu_per_tick_ms')} ms")


if __name__ == "__main__":
    main()
