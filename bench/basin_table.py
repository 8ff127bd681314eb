"""The basins of several gain sets side by side, from the results files of ``python -m bmi_tuner.basin``.

::

    python bench/basin_table.py docs/data/basin_robust.json docs/data/basin_robust_1khz.json ... [--markdown FILE]

One row per gain set and control (continuous, or the sampled loop at the file's period), the reading (a)
and (b) basins in deg/s, the probe where each bisection first failed (the edge: the walk that fell or did
not converge, and why), and the walks it took. The issue's goals are (a) >= 8 and (b) >= 4 deg/s.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

READING_NAMES = {"single": "(a)", "all": "(b)"}


def _edge(doc: dict, basin: dict) -> str:
    """The smallest failed probe of a bisection, with the first failing walk there and why it failed."""
    failed = sorted(p["amplitude_deg_s"] for p in basin["probes"] if not p["converges"])
    if not failed:
        return f"none failed up to {basin['hi']:g}"
    amp = failed[0]
    walks = [w for w in doc["walks"] if w["gains"] == basin["gains"] and abs(abs(w["amplitude_deg_s"]) - amp) < 1e-9
             and (w["component"] is None) == (basin["reading"] == "all") and not w["converged"]]
    if not walks:
        return f"{amp:g}"
    w = walks[0]
    why = w["reason"] if w["status"] != "completed" else "completed, not converged"
    return f"{amp:g} ({w['label']}: {why.split(' at t =')[0]})"


def table(docs: list[tuple[str, dict]]) -> str:
    out = ["| gains | control | (a) basin, deg/s | (a) first failure | (b) basin, deg/s | (b) first failure | walks |",
           "|---|---|---|---|---|---|---|"]
    stamps = []
    for path, doc in docs:
        meta, settings = doc["meta"], doc["meta"]["settings"]
        period = settings.get("period_s")
        control = f"ZOH {period * 1e3:g} ms" if period else "continuous"
        beta = settings.get("impact_correction")
        limit = settings.get("feedback_torque_limit")
        by_gains: dict = {}
        for b in doc["basins"]:
            by_gains.setdefault(b["gains"], {})[b["reading"]] = b
        for gains, readings in by_gains.items():
            cells = []
            for r in ("single", "all"):
                b = readings.get(r)
                cells += ["—", "not run"] if b is None else [f"{b['basin_deg_s']:g}", _edge(doc, b)]
            label = gains + (f" (correction {beta:g})" if beta else "") + (f" (feedback torque limit {limit:g} N m)" if limit else "")
            out.append(f"| {label} | {control} | " + " | ".join(cells) + f" | {len(doc['walks'])} |")
        where = f" @ {meta['git_commit'][:10]} on {meta.get('host', '?')}" if meta.get("git_commit") else " (commit not recorded)"
        stamps.append(f"{meta.get('command', path)}{where}")
    return "\n".join(out) + "\n\nFrom: " + "; ".join(stamps) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="bench/basin_table.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("files", nargs="+", type=Path, help="results files of python -m bmi_tuner.basin")
    ap.add_argument("--markdown", type=Path, help="write the table here (default: print it)")
    args = ap.parse_args(argv)
    docs = []
    for f in args.files:
        try:
            doc = json.loads(f.read_text())
        except (OSError, ValueError) as err:
            print(f"bench/basin_table.py: {f}: {err}", file=sys.stderr)
            return 2
        if doc.get("meta", {}).get("tool") != "bmi_tuner.basin" or "basins" not in doc:
            print(f"bench/basin_table.py: {f} is not a finished bmi_tuner.basin results file", file=sys.stderr)
            return 2
        docs.append((str(f), doc))
    text = table(docs)
    if args.markdown:
        args.markdown.write_text(text)
        print(f"wrote {args.markdown}")
    else:
        print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
