"""Generate the results pages of ``docs/`` (and the results block of the README) from the benches' JSON.

    python bench/make_docs.py            # rewrite every generated page
    python bench/make_docs.py --check    # exit 1 (and name the page) when a page is not what the JSON gives

A page is a template in ``docs/templates/NAME.md``; the output is ``docs/NAME.md``, headed by a line that
names this command and, for every JSON it drew from, the commit and machine the JSON records. The README
block between ``<!-- generated:NAME -->`` and ``<!-- /generated:NAME -->`` is filled from
``docs/templates/README_NAME.md`` the same way. Refreshing a number is: rerun its bench, then this.

Placeholders in a template:

``{{source.key.path}}`` or ``{{source.key.path:FMT}}``
    a value of a JSON source (``SOURCES``), formatted with Python's format spec FMT (``.4f``, ``.1e``);
    list indices are numbers (``{{tuned.history.0.rho:.3f}}``); FMT ``yn`` writes a boolean as yes / no.
``{{table:NAME}}``
    a table built by a function of ``TABLES`` (e.g. the robustness tables from their summary rows).

A source whose file is missing renders as ``(not measured: run CMD)`` with the command that makes it, so
a page never shows a stale or invented figure; ``--check`` treats a missing source as a difference only
when the page was generated with it.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DOCS = REPO / "docs"
TEMPLATES = DOCS / "templates"
README = REPO / "README.md"


@dataclass(frozen=True)
class Source:
    """A JSON file written by a bench or tool, and the command that writes it."""

    path: str  # relative to the repository root
    command: str


SOURCES = {
    "tuned": Source("ros2_ws/config/tuned_report.json", "bmi-tune --json ros2_ws/config/tuned_report.json"),
    "robustness": Source("docs/robustness_results.json",
                         "python bench/robustness.py && python bench/robustness.py --set sweep "
                         "--json ros2_ws/out/robustness_sweep.json && python bench/plot_robustness.py"),
    "handover": Source("docs/handover.json", "python bench/handover.py --json docs/handover.json"),
    "robust": Source("ros2_ws/config/robust_report.json", "bmi-tune --robust --json ros2_ws/config/robust_report.json"),
    "corrected": Source("ros2_ws/config/corrected_report.json",
                        "bmi-tune --impact-correction 0.5 --no-refine --no-proof --no-basin --out ros2_ws/config/corrected.yaml "
                        "--json ros2_ws/config/corrected_report.json"),
    "corrected_robust": Source("ros2_ws/config/corrected_robust_report.json",
                               "bmi-tune --robust --impact-correction 0.5 --robust-start ros2_ws/config/corrected.xi.npy "
                               "--scenarios ros2_ws/config/robust_scenarios.yaml --robust-iter 10 --no-proof "
                               "--out ros2_ws/config/corrected_robust.yaml --json ros2_ws/config/corrected_robust_report.json"),
    "basin_robust": Source("docs/data/basin_robust.json",
                           "python -m bmi_tuner.basin --gains ros2_ws/config/robust.yaml --json docs/data/basin_robust.json"),
    "basin_robust_1khz": Source("docs/data/basin_robust_1khz.json",
                                "python -m bmi_tuner.basin --gains ros2_ws/config/robust.yaml --period 0.001 --json docs/data/basin_robust_1khz.json"),
    "basin_robust_limit100": Source("docs/data/basin_robust_limit100.json",
                                    "python -m bmi_tuner.basin --gains ros2_ws/config/robust.yaml --feedback-torque-limit 100 "
                                    "--json docs/data/basin_robust_limit100.json"),
    "basin_robust_1khz_limit100": Source("docs/data/basin_robust_1khz_limit100.json",
                                         "python -m bmi_tuner.basin --gains ros2_ws/config/robust.yaml --feedback-torque-limit 100 "
                                         "--period 0.001 --readings all --json docs/data/basin_robust_1khz_limit100.json"),
    "basin_robust_1khz_limit100_a": Source("docs/data/basin_robust_1khz_limit100_a.json",
                                           "python -m bmi_tuner.basin --gains ros2_ws/config/robust.yaml --feedback-torque-limit 100 "
                                           "--period 0.001 --readings single --json docs/data/basin_robust_1khz_limit100_a.json"),
    "handover_limit100": Source("docs/data/handover_robust_limit100.json",
                                "python bench/handover.py --starts perturbed --no-scan --feedback-torque-limit 100 --gains "
                                "tuned=ros2_ws/config/tuned.yaml robust=ros2_ws/config/robust.yaml "
                                "corrected=ros2_ws/config/corrected.yaml corrected_robust=ros2_ws/config/corrected_robust.yaml "
                                "--json docs/data/handover_robust_limit100.json --markdown docs/robust_results_handover_limit100.md"),
    "basin_tuned": Source("docs/data/basin_tuned.json",
                          "python -m bmi_tuner.basin --gains ros2_ws/config/tuned.yaml --json docs/data/basin_tuned.json"),
    "basin_tuned_1khz": Source("docs/data/basin_tuned_1khz.json",
                               "python -m bmi_tuner.basin --gains ros2_ws/config/tuned.yaml --period 0.001 --json docs/data/basin_tuned_1khz.json"),
    "tuned_d3": Source("ros2_ws/config/tuned_d3.json",
                       "bmi-tune --output-degree 3 --no-refine --no-proof --no-basin --json ros2_ws/config/tuned_d3.json "
                       "--out ros2_ws/config/tuned_d3.yaml"),
    "gait_check": Source("docs/data/gait_check.json", "python bench/snapshot.py gait_check -- biped-gait check --json"),
    "poincare_check": Source("docs/data/poincare_check.json",
                             "python bench/snapshot.py poincare_check -- biped-poincare --check --json"),
    "speed_ab": Source("docs/data/speed_ab.json",
                       "python bench/speed_ab.py --before CHECKOUT_OF_c57d763 --rounds 3 --runs 2 --json docs/data/speed_ab.json"),
    "sof": Source("bench/results/sof_benchmark.json", "python bench/sof_benchmark.py --json bench/results/sof_benchmark.json"),
    "sof_h3": Source("bench/results/sof_benchmark_h1e-3.json",
                     "python bench/sof_benchmark.py --methods tune,baseline --h 1e-3 --json bench/results/sof_benchmark_h1e-3.json"),
    "starts": Source("bench/results/intuitive_starts.json",
                     "python bench/intuitive_starts.py --only 0..99 && python bench/intuitive_starts.py --report "
                     "--json bench/results/intuitive_starts.json --markdown docs/results/intuitive_starts.md"),
    "speed_floor": Source("docs/data/speed_floor.json",
                          "python bench/bench_floor.py --runs 2 --executor events single waitset --messages --pinned --json docs/data/speed_floor.json"),
}

_PLACEHOLDER = re.compile(r"\{\{\s*([^}]+?)\s*\}\}")


class DocsError(ValueError):
    """A template names a source, key or table that does not exist; fix the template or rerun the bench."""


def _load(name: str, cache: dict):
    if name not in cache:
        if name not in SOURCES:
            raise DocsError(f"unknown source {name!r}; known: {', '.join(SOURCES)}")
        p = REPO / SOURCES[name].path
        cache[name] = json.loads(p.read_text()) if p.is_file() else None
    return cache[name]


def _lookup(doc, path: list[str], where: str):
    v = doc
    for key in path:
        if isinstance(v, list):
            try:
                v = v[int(key)]
            except (ValueError, IndexError):
                raise DocsError(f"{where}: no index {key!r}") from None
        elif isinstance(v, dict):
            if key not in v:
                raise DocsError(f"{where}: no key {key!r} (have: {', '.join(map(str, list(v)[:12]))})")
            v = v[key]
        else:
            raise DocsError(f"{where}: {key!r} below a {type(v).__name__}")
    return v


def stamp(doc) -> str:
    """'commit C on machine M' from a JSON's ``meta`` (or top level) keys, or what is missing."""
    meta = doc.get("meta", doc) if isinstance(doc, dict) else {}
    if isinstance(meta, dict) and "main" in doc and isinstance(doc["main"], dict):
        meta = doc["main"].get("meta", meta)
    commit = meta.get("git_commit") if isinstance(meta, dict) else None
    host = meta.get("host") if isinstance(meta, dict) else None
    cpus = meta.get("cpus") if isinstance(meta, dict) else None
    c = commit[:7] if commit else "commit not recorded"
    if commit and isinstance(meta, dict) and meta.get("git_dirty"):
        c += " with uncommitted changes"
    m = f"{host}, {cpus} cores" if host and cpus else (host or "machine not recorded")
    return f"{c} on {m}"


# -- tables -----------------------------------------------------------------------------------------


def _robustness_table(set_name: str, gains: str):
    def build(cache) -> str:
        doc = _load("robustness", cache)
        if doc is None:
            return None
        part = doc[set_name]
        rows = [r for r in part["summary"] if r["gains"] == gains]
        sys.path.insert(0, str(REPO / "bench"))
        from robustness import markdown_tables

        meta = part["meta"]
        n_a = 2 * len(meta.get("components", range(9)))
        return markdown_tables(rows, meta["steps"], n_a, tuple(meta.get("readings", ("a", "b", "c")))).strip()

    return build


def _tuning_history(cache) -> str:
    doc = _load("tuned", cache)
    if doc is None:
        return None
    rhos = [doc["rho_initial"]] + [h["rho"] for h in doc["history"]]
    return " -> ".join(f"{r:.3f}" for r in rhos)


def _handover_table(cache) -> str:
    doc = _load("handover", cache)
    if doc is None:
        return None
    out = ["| start | hand-over after step | steps walked | deviation at hand-over | final deviation | converged |",
           "|---|---|---|---|---|---|"]
    for r in doc["rows"]:
        n = "never (initial gains only)" if r["n_switch"] is None else str(r["n_switch"])
        walked = str(r["steps"]) if r["status"] == "completed" else f"**{r['steps']}** (fell)"
        dev = "—" if r["n_switch"] is None else f"{r['deviation_at_switch']:.3g}"
        out.append(f"| {r['start']} | {n} | {walked} | {dev} | {r['final_deviation']:.3g} | "
                   f"{'yes' if r['converged'] else 'no'} |")
    return "\n".join(out)


def _handover_converged(label: str, source: str = "handover_limit100"):
    """``N = 1, 2`` (the hand-over steps after which the ``label`` set converged) of a bench/handover.py file."""
    def build(cache) -> str:
        doc = _load(source, cache)
        if doc is None:
            return None
        ns = [r["n_switch"] for r in doc["rows"] if r["gains"] == label and r["n_switch"] is not None and r["converged"]]
        tried = [r["n_switch"] for r in doc["rows"] if r["gains"] == label and r["n_switch"] is not None]
        if not ns:
            return f"no N of 1-{max(tried)}"
        return f"N = {', '.join(str(n) for n in ns)} of 1-{max(tried)}"

    return build


def _scan_summary(cache) -> str:
    doc = _load("handover", cache)
    if doc is None or "scan" not in doc:
        return None
    rhos = sorted(s["rho"] for s in doc["scan"])
    return f"{len(rhos)} choices, rho(A(xi0)) from {rhos[0]:.3g} to {rhos[-1]:.3g}"


def _speed_floor_table(cache) -> str:
    doc = _load("speed_floor", cache)
    if doc is None:
        return None
    out = ["| executor | published as | inputs | wall s per sim s (median) | runs |", "|---|---|---|---:|---|"]
    for v in doc["variants"]:
        runs = ", ".join(f"{x:.2f}" for x in v["wall_per_sim"])
        out.append(f"| {v['executor']} | {'CDR bytes' if v['cdr_bytes'] else 'rclpy messages'} | {'pinned' if v['pinned'] else 'plain'} "
                   f"| {v['median']:.2f} | {runs} |")
    return "\n".join(out)


TABLES = {
    "robustness_main_tuned": (_robustness_table("main", "tuned"), "robustness"),
    "robustness_main_initial": (_robustness_table("main", "initial"), "robustness"),
    "robustness_sweep_tuned": (_robustness_table("sweep", "tuned"), "robustness"),
    "tuning_history": (_tuning_history, "tuned"),
    "handover": (_handover_table, "handover"),
    "scan_summary": (_scan_summary, "handover"),
    "handover_limit100_robust": (_handover_converged("robust"), "handover_limit100"),
    "speed_floor": (_speed_floor_table, "speed_floor"),
}


# -- rendering --------------------------------------------------------------------------------------


def render(text: str, where: str) -> tuple[str, list[str]]:
    """Fill the placeholders of ``text``; returns the text and the names of the sources used."""
    cache: dict = {}
    used: list[str] = []

    def fill(m: re.Match) -> str:
        expr = m.group(1)
        if expr.startswith("table:"):
            name = expr[len("table:"):]
            if name not in TABLES:
                raise DocsError(f"{where}: unknown table {name!r}; known: {', '.join(TABLES)}")
            build, src = TABLES[name]
            used.append(src)
            out = build(cache)
            return out if out is not None else f"(not measured: run `{SOURCES[src].command}`)"
        ref, _, fmt = expr.partition(":")
        src, *path = ref.split(".")
        doc = _load(src, cache)
        used.append(src)
        if doc is None:
            return f"(not measured: run `{SOURCES[src].command}`)"
        v = _lookup(doc, path, f"{where}: {{{{{expr}}}}}")
        if fmt == "yn":  # booleans as words
            return "yes" if v else "no"
        try:
            return format(v, fmt) if fmt else str(v)
        except (TypeError, ValueError) as err:
            raise DocsError(f"{where}: {{{{{expr}}}}}: cannot format {v!r} with {fmt!r} ({err})") from None

    out = _PLACEHOLDER.sub(fill, text)
    return out, list(dict.fromkeys(used))


def _header(used: list[str], template: str) -> str:
    cache: dict = {}
    parts = []
    for s in used:
        doc = _load(s, cache)
        parts.append(f"`{SOURCES[s].path}` ({stamp(doc) if doc is not None else 'missing'})")
    src = "; from " + ", ".join(parts) if parts else ""
    return (f"<!-- Generated by `python bench/make_docs.py` from `{template}`{src}. "
            "Do not edit: edit the template or rerun the bench. -->\n")


def pages() -> dict[Path, str]:
    """Every generated file and the text it should hold."""
    out: dict[Path, str] = {}
    readme = README.read_text()
    for tpl in sorted(TEMPLATES.glob("*.md")):
        rel = tpl.relative_to(REPO).as_posix()
        body, used = render(tpl.read_text(), rel)
        if tpl.stem.startswith("README_"):
            name = tpl.stem[len("README_"):]
            begin, end = f"<!-- generated:{name} -->", f"<!-- /generated:{name} -->"
            if begin not in readme or end not in readme:
                raise DocsError(f"{rel}: README.md has no {begin} ... {end} block to fill")
            head, rest = readme.split(begin, 1)
            _, tail = rest.split(end, 1)
            readme = f"{head}{begin}\n{body.strip()}\n{end}{tail}"
        else:
            out[DOCS / f"{tpl.stem}.md"] = _header(used, rel) + body
    out[README] = readme
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="bench/make_docs.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--check", action="store_true",
                    help="write nothing; exit 1 when a generated page differs from what the JSON gives")
    args = ap.parse_args(argv)
    try:
        want = pages()
    except DocsError as err:
        print(f"bench/make_docs.py: {err}", file=sys.stderr)
        return 2
    stale = [p for p, text in want.items() if not p.is_file() or p.read_text() != text]
    if args.check:
        for p in stale:
            print(f"bench/make_docs.py: {p.relative_to(REPO)} is not what its template and JSON give; "
                  "run `python bench/make_docs.py`")
        return 1 if stale else 0
    for p in stale:
        p.write_text(want[p])
        print(f"bench/make_docs.py: wrote {p.relative_to(REPO)}")
    if not stale:
        print("bench/make_docs.py: every page is up to date")
    return 0


if __name__ == "__main__":
    sys.exit(main())
