"""Pictures of ``bench/robustness.py``'s results: steps walked per walk, for every condition, reading and
gain set (a heat map: 50 = the whole walk), and the stride-by-stride deviation of the unperturbed
walks (reading (c)).

    python bench/plot_robustness.py [--json ros2_ws/out/robustness.json] [--sweep ros2_ws/out/robustness_sweep.json]
                                    [--out docs/robustness.png]

Also writes ``--trimmed FILE`` (default: next to ``--out``, ``robustness_results.json``): the tables'
data without the per-stride arrays of the 50-step walks (meta, conditions, summary rows, and per walk:
condition, gains, reading, component, amplitude, steps, status, rate, final deviation).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
COMPONENT_ORDER = list(range(9))
WALK_KEYS = ("condition", "gains", "reading", "component", "amplitude_deg_s", "steps", "status", "reason", "rate",
             "rate_of", "final_deviation")


class ResultsFileError(ValueError):
    """A results file is missing or is not what ``bench/robustness.py`` writes; rerun the bench."""


def load(path: str) -> dict:
    p = Path(path)
    if not p.is_file():
        raise ResultsFileError(f"{path}: no such file; run `python bench/robustness.py` first (it writes this JSON)")
    try:
        doc = json.loads(p.read_text())
    except json.JSONDecodeError as err:
        raise ResultsFileError(f"{path}: not JSON ({err})") from None
    for key in ("meta", "conditions", "walks"):
        if key not in doc:
            raise ResultsFileError(f"{path}: no {key!r} entry; is this the output of bench/robustness.py?")
    return doc


def walk_columns(walks: list[dict]) -> list[tuple]:
    """Column keys in display order: (a) component x sign, then (b), then (c)."""
    cols = []
    for amp in (-2.0, 2.0):
        cols += [("a", c, amp) for c in COMPONENT_ORDER]
    cols += [("b", None, -2.0), ("c", None, 0.0)]
    present = {(w["reading"], w["component"], float(w["amplitude_deg_s"])) for w in walks}
    return [c for c in cols if c in present]


def steps_matrix(doc: dict, gains: str) -> tuple[np.ndarray, list[str], list[tuple]]:
    walks = [w for w in doc["walks"] if w["gains"] == gains]
    cols = walk_columns(walks)
    names = [c["name"] for c in doc["conditions"] if any(w["condition"] == c["name"] for w in walks)]
    labels = {c["name"]: c["label"] for c in doc["conditions"]}
    m = np.full((len(names), len(cols)), np.nan)
    for w in walks:
        key = (w["reading"], w["component"], float(w["amplitude_deg_s"]))
        if key in cols:
            m[names.index(w["condition"]), cols.index(key)] = w["steps"]
    return m, [labels[n] for n in names], cols


def plot(doc: dict, sweep: dict | None, out: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from biped_core.layout import COORDINATE_NAMES

    steps = int(doc["meta"]["steps"])
    gain_sets = [g for g in ("tuned", "initial") if any(w["gains"] == g for w in doc["walks"])]
    nrows = len(gain_sets) + (1 if sweep else 0)
    fig, axes = plt.subplots(nrows, 1, figsize=(12, 4.2 * nrows), squeeze=False)
    for ax, g in zip(axes[:, 0], gain_sets):
        m, rows, cols = steps_matrix(doc, g)
        im = ax.imshow(m, vmin=0, vmax=steps, cmap="RdYlGn", aspect="auto")
        for i in range(m.shape[0]):
            for j in range(m.shape[1]):
                if np.isfinite(m[i, j]) and m[i, j] < steps:
                    ax.text(j, i, f"{int(m[i, j])}", ha="center", va="center", fontsize=6)
        ax.set_yticks(range(len(rows)), rows, fontsize=7)
        xl = [f"{'-' if a < 0 else '+'}d {COORDINATE_NAMES[c].replace('_', ' ')}" if r == "a" else f"({r})" for r, c, a in cols]
        ax.set_xticks(range(len(cols)), xl, rotation=70, fontsize=6)
        ax.set_title(f"{g} gains: steps walked of {steps} (number shown where the walk fell); "
                     "(a) one rate at -/+2 deg/s, (b) all nine at -2, (c) unperturbed", fontsize=9)
        fig.colorbar(im, ax=ax, fraction=0.02, pad=0.01)
    if sweep:
        ax = axes[-1, 0]
        ax.set_prop_cycle(color=plt.cm.tab20(np.linspace(0, 1, 20)))
        for w in sweep["walks"]:
            d = np.asarray(w["deviation"], float)
            label = next(c["label"] for c in sweep["conditions"] if c["name"] == w["condition"])
            ax.semilogy(np.arange(d.size), np.maximum(d, 1e-12), marker="o" if w["steps"] < steps else "", ms=3,
                        lw=1, label=label + ("" if w["steps"] >= steps else f" (fell, step {w['steps']})"))
        ax.set_xlabel("stride (start of each right stance)")
        ax.set_ylabel("||x_k - x*||")
        ax.set_title("tuned gains, unperturbed start, each disturbance alone (--set sweep)", fontsize=9)
        ax.legend(fontsize=6, ncol=3)
        ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)


def trimmed(doc: dict) -> dict:
    return {"meta": doc["meta"], "conditions": doc["conditions"], "summary": doc.get("summary", []),
            "walks": [{k: w.get(k) for k in WALK_KEYS} for w in doc["walks"]]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="bench/plot_robustness.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", default=str(REPO / "ros2_ws" / "out" / "robustness.json"))
    ap.add_argument("--sweep", default=str(REPO / "ros2_ws" / "out" / "robustness_sweep.json"),
                    help="the --set sweep results (skipped when the file does not exist)")
    ap.add_argument("--out", default=str(REPO / "docs" / "robustness.png"))
    ap.add_argument("--trimmed", help="default: robustness_results.json next to --out")
    args = ap.parse_args(argv)
    try:
        doc = load(args.json)
        sweep = load(args.sweep) if Path(args.sweep).is_file() else None
    except ResultsFileError as err:
        print(f"plot_robustness: {err}", file=sys.stderr)
        return 2
    plot(doc, sweep, args.out)
    print(f"plot_robustness: wrote {args.out}")
    tpath = Path(args.trimmed or Path(args.out).with_name("robustness_results.json"))
    tpath.write_text(json.dumps({"main": trimmed(doc), "sweep": trimmed(sweep) if sweep else None}, indent=0))
    print(f"plot_robustness: wrote {tpath}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
