"""Side-by-side table of two or more gain sets from bench/robustness.py results files (reading (c) and
terrain seeds), e.g. the tuned and the robust gains run separately on the same conditions:

    python bench/robust_side_by_side.py ros2_ws/out/tuned_c.json ros2_ws/out/robust_c.json [--markdown FILE]

A file argument ``PATH::tuned=NAME,robust=NAME`` renames that file's gain sets in the table (the
bench labels its two gain files ``tuned`` and ``robust`` whatever they hold, e.g. ``--tuned
corrected.yaml``); the columns keep the order in which their names first appear.

Each cell: steps walked of the run (``fell: reason`` when it fell); terrain conditions: seeds that walked
all steps / seeds, and the steps of each seed. Stamped with the results files' commits and hosts.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import defaultdict


def short_reason(reason: str) -> str:
    r = reason or ""
    for key, short in (("normal force", "lift-off"), ("scuffing", "scuffing"), ("impulse", "foot would not stick"),
                       ("pelvis", "pelvis low"), ("no impact", "no impact")):
        if key in r:
            return short
    return r[:30]


def table(docs: list[dict]) -> str:
    cells = defaultdict(dict)
    order = []
    steps = None
    for d in docs:
        steps = d["meta"].get("steps", d["meta"].get("settings", {}).get("steps", steps))
        for w in d["walks"]:
            key = (w["condition"], w["reading"])
            if key not in order:
                order.append(key)
            cells[key].setdefault(w["gains"], []).append(w)
    gains = list(dict.fromkeys(w["gains"] for d in docs for w in d["walks"]))
    out = [f"| condition | reading | " + " | ".join(gains) + " |", "|---|---|" + "---|" * len(gains)]
    for key in order:
        row = [key[0], key[1]]
        for g in gains:
            ws = sorted(cells[key].get(g, []), key=lambda w: w.get("seed") or 0)
            if not ws:
                row.append("—")
            elif len(ws) > 1:
                ok = sum(w["completed"] for w in ws)
                row.append(f"{ok}/{len(ws)} walk {steps}; steps " + ", ".join(str(w["steps"]) for w in ws)
                           + (f" ({', '.join(sorted({short_reason(w['reason']) for w in ws if not w['completed']}))})" if ok < len(ws) else ""))
            else:
                w = ws[0]
                row.append(f"{w['steps']}" if w["completed"] else f"**{w['steps']}** ({short_reason(w['reason'])})")
        out.append("| " + " | ".join(row) + " |")
    def stamp(m):
        where = f" @ {m['git_commit'][:10]} on {m.get('host', '?')}" if m.get("git_commit") else ""
        return f"{m.get('command', m.get('tool', '?'))}{where}{'' if m.get('complete', True) else ' (incomplete)'}"

    stamps = "; ".join(stamp(d["meta"]) for d in docs)
    return "\n".join(out) + f"\n\nFrom: {stamps}\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="bench/robust_side_by_side.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("files", nargs="+", help="results JSON files of bench/robustness.py")
    ap.add_argument("--markdown", help="also write the table here")
    args = ap.parse_args(argv)
    docs = []
    for arg in args.files:
        f, _, names = arg.partition("::")
        try:
            rename = dict(item.split("=", 1) for item in names.split(",")) if names else {}
        except ValueError:
            print(f"robust_side_by_side: {arg!r}: write the renames as PATH::tuned=NAME,robust=NAME", file=sys.stderr)
            return 2
        try:
            with open(f) as fh:
                docs.append(json.load(fh))
        except (OSError, ValueError) as exc:
            print(f"robust_side_by_side: cannot read {f}: {exc}", file=sys.stderr)
            return 2
        if "walks" not in docs[-1] or "meta" not in docs[-1]:
            print(f"robust_side_by_side: {f} is not a bench/robustness.py results file (no meta/walks)", file=sys.stderr)
            return 2
        for w in docs[-1]["walks"]:
            w["gains"] = rename.get(w["gains"], w["gains"])
    text = table(docs)
    print(text)
    if args.markdown:
        with open(args.markdown, "w") as fh:
            fh.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
