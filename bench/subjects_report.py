"""The subject-specific (asymmetric) amputee model next to today's symmetric one: docs/subjects.md.

    python bench/subjects_report.py collect   # measure + read the run files -> docs/subjects_results.json
    python bench/subjects_report.py render    # docs/subjects_results.json -> docs/subjects.md

``collect`` measures, for today's subject (shipped gait, ros2_ws/config/tuned.yaml) and for the example
transpelvic prosthesis (ros2_ws/subjects/transpelvic_example.yaml, its two-step gait and
ros2_ws/config/tuned_transpelvic_example.yaml):

* each step's period, length, width, CMT and peak |torque| per joint, by re-simulating the two steps of
  the gait through the full model (:func:`biped_core.gait_check.check_gait`) and from the gait's u*(t);
* rho(A) of the two-step Poincare map at xi0 and at the tuned gains (:mod:`biped_core.poincare`);

and reads the files the other commands of docs/subjects.md wrote: the bmi-tune reports
(``--json``), the 50-step graph walks (``run_walking.sh --summary``) and the robustness benches
(``bench/robustness.py --json``). Everything is stamped with the commit and the machine. ``render`` only
formats that JSON (no hand-edited numbers).
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import sys
from pathlib import Path

import numpy as np

from biped_core.provenance import git_commit  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
OUT = REPO / "ros2_ws" / "out" / "subjects"
RESULTS = REPO / "docs" / "subjects_results.json"
DOC = REPO / "docs" / "subjects.md"
CASES = {
    "symmetric": {
        "label": "today's subject (symmetric, mirror design)",
        "subject": None,
        "gait": None,
        "tuned": REPO / "ros2_ws" / "config" / "tuned.yaml",
        "report": REPO / "ros2_ws" / "config" / "tuned_report.json",
    },
    "transpelvic": {
        "label": "transpelvic example (prosthetic shank 39.1 % of the intact one, two-step design)",
        "subject": REPO / "ros2_ws" / "subjects" / "transpelvic_example.yaml",
        "gait": REPO / "ros2_ws" / "subjects" / "transpelvic_example.gait.npz",
        "tuned": REPO / "ros2_ws" / "config" / "tuned_transpelvic_example.yaml",
        "report": OUT / "bmi_transpelvic.json",
    },
}


INTRO = """
A subject is a YAML file in `ros2_ws/subjects/` (units in the key names; `biped_core.subject`): sex (the
de Leva 1996 male or female table, `src/biped_core/data/de_leva_1996.json`), body mass, height, and for the
prosthetic (left) side the thigh-socket and shank links' mass, centre of mass and inertia (omitted or
`intact`: the intact segment, i.e. today's model). Bad values are refused naming the field. Shipped:
`default_male.yaml` (builds today's model bit for bit), `female.yaml` (de Leva's female reference subject)
and `transpelvic_example.yaml`: a prosthetic shank + foot of 39.1 % of the intact one's mass (the mean
unloaded prosthetic shank of six above-knee amputees, S. A. Hale, Prosthet. Orthot. Int. 14(3):125-135,
1990), its centre of mass and radii of gyration kept from the intact segment (an assumption, not a
measurement), the thigh-socket left intact (no attributable figure found).

A model whose legs differ has no mirror-symmetric orbit: `biped-gait design --subject FILE` then solves for
two steps with their own Bezier curves, torso state and duration, joined by the two impact maps
(`gait_design.design_two_step_gait`; 74 unknowns, 32 residuals: periodicity of the two-step map, touchdown,
width and clearance per step, average speed and stride length), starting from the symmetric gait. The
feasibility margins that are near-active at the start are held at a small positive margin during the
minimum-norm polish; the CMT minimization is not run for it (`--no-cost`): the transpelvic gait is the
smallest change of today's CMT-optimal gait that is periodic for the new model, not itself CMT-optimal.
Gait pictures of the transpelvic gait (`biped-gait plot --subject ros2_ws/subjects/transpelvic_example.yaml
--gait ros2_ws/subjects/transpelvic_example.gait.npz --out docs/subjects`): [joints](subjects/gait_joints.png),
[torques](subjects/gait_torques.png), [ground reaction](subjects/gait_grf.png),
[stick figures](subjects/gait_stick_figure.png). The mirror shortcut stays for symmetric models (both forms give the same residuals there: tested), and the
gait file records its subject; every tool refuses a gait of another subject unless
`--allow-subject-mismatch` asks for a mismatch test.

Reproduce (each command writes the file `collect` reads):

```
biped-gait design --subject ros2_ws/subjects/transpelvic_example.yaml --out ros2_ws/subjects/transpelvic_example.gait.npz --no-cost
biped-gait check --subject ros2_ws/subjects/transpelvic_example.yaml --gait ros2_ws/subjects/transpelvic_example.gait.npz --json
bmi-tune --subject ros2_ws/subjects/transpelvic_example.yaml --gait ros2_ws/subjects/transpelvic_example.gait.npz \\
    --method per_step --no-refine --no-proof --json ros2_ws/out/subjects/bmi_transpelvic.json
bmi-tune --method per_step --no-refine --no-proof --out /tmp/tuned_sym.yaml --json ros2_ws/out/subjects/bmi_symmetric.json
ROS_DOMAIN_ID=36 ./ros2_ws/run_walking.sh --subject ros2_ws/subjects/transpelvic_example.yaml \\
    --summary ros2_ws/out/subjects/walk_transpelvic.json --bag /tmp/bag_transpelvic
ROS_DOMAIN_ID=36 ./ros2_ws/run_walking.sh --subject ros2_ws/subjects/transpelvic_example.yaml --perturb-component all \\
    --summary ros2_ws/out/subjects/walk_transpelvic_all9.json --bag /tmp/bag_transpelvic_all9
ROS_DOMAIN_ID=36 ./ros2_ws/run_walking.sh --summary ros2_ws/out/subjects/walk_symmetric.json --bag /tmp/bag_sym
ROS_DOMAIN_ID=36 ./ros2_ws/run_walking.sh --perturb-component all --summary ros2_ws/out/subjects/walk_symmetric_all9.json --bag /tmp/bag_sym_all9
python bench/robustness.py --readings c --gains tuned --no-linear --workers 1 --conditions nominal prosthesis_mass_-20 \\
    --json ros2_ws/out/subjects/robustness_symmetric.json
python bench/robustness.py --readings c --gains tuned --no-linear --workers 2 --conditions nominal prosthesis_mass_-20 \\
    --subject ros2_ws/subjects/transpelvic_example.yaml --gait ros2_ws/subjects/transpelvic_example.gait.npz \\
    --tuned ros2_ws/config/tuned_transpelvic_example.yaml --json ros2_ws/out/subjects/robustness_transpelvic.json
python bench/robustness.py --readings c --gains tuned --no-linear --workers 1 --conditions nominal \\
    --plant-subject ros2_ws/subjects/transpelvic_example.yaml --json ros2_ws/out/subjects/robustness_unmodelled.json
python bench/subjects_report.py collect && python bench/subjects_report.py render
```
"""



def _read_json(path: Path):
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def _walk_figures(summary: dict | None, x_star: np.ndarray) -> dict | None:
    """Steps walked and the deviation of each right-stance start state from x* (2-norm)."""
    from biped_core.layout import NQ

    if summary is None:
        return None
    pert = np.asarray(summary["perturbation_deg_s"])
    x_start = np.asarray(summary["initial_state"], dtype=float)
    x_start[NQ:] += np.deg2rad(pert)  # the simulator adds the perturbation to the initial rates
    dev = [float(np.linalg.norm(x_start - x_star))]
    for imp in summary["impacts"]:
        if imp["stance"] == "left":  # a left-stance impact starts a right stance: the Poincare section
            dev.append(float(np.linalg.norm(np.asarray(imp["x_plus"]) - x_star)))
    return {"status": summary["status"], "steps_walked": summary["steps_walked"], "steps_requested": summary["steps_requested"],
            "perturbation_deg_s": pert.tolist(), "deviation_initial": dev[0], "deviation_peak": max(dev),
            "deviation_final": dev[-1], "deviation_per_stride": dev, "wall_time_s": summary.get("wall_time")}


def _robustness_rows(doc: dict | None) -> dict | None:
    """The reading-(c) walks of a bench/robustness.py results file (finished walks only; the file is
    written walk by walk), one row per condition."""
    if not doc or not doc.get("walks"):
        return None
    rows = [{"condition": w["condition"], "gains": w["gains"], "steps": w["steps"], "completed": w["completed"],
             "rate": w["rate"], "final_deviation": w["final_deviation"], "wall_s": w["wall_s"]}
            for w in doc["walks"] if w["reading"] == "c"]
    meta = doc.get("meta", {})
    return {"meta": {k: meta.get(k) for k in ("command", "git_commit", "host", "steps")}, "rows": rows}


def collect(args) -> int:
    from biped_core.gains import initial_gains, xi_from_gains
    from biped_core.gains_io import load_gains_yaml
    from biped_core.gait import Gait
    from biped_core.gait_check import check_gait
    from biped_core.layout import ACTUATED_NAMES
    from biped_core.model import build_model
    from biped_core.poincare import jacobian, linearize_orbit
    from biped_core.subject import subject_or_default

    doc = {"meta": {"command": "python bench/subjects_report.py collect", "git_commit": git_commit() or "unknown", "host": platform.node(),
                    "cpus": os.cpu_count(), "date_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")},
           "cases": {}}
    for key, case in CASES.items():
        print(f"[{key}] {case['label']}", flush=True)
        subject = subject_or_default(case["subject"])
        model = build_model(subject)
        gait = Gait.load(case["gait"])
        chk = check_gait(model, gait)
        steps = []
        for k, side in enumerate(("right", "left")):
            peak = np.abs(gait.u_samples[k]).max(axis=0)
            steps.append({"stance": side, "period_s": chk.step_periods_s[k], "step_length_m": chk.step_lengths_m[k],
                          "step_width_m": chk.step_widths_m[k],
                          "peak_torque_nm": {n: float(v) for n, v in zip(ACTUATED_NAMES, peak)}})
        # rho(A) of the gains in use: from the bmi-tune report that wrote them (the linearization takes
        # minutes under load); with --linearize, recomputed here.
        report = _read_json(Path(case["report"]))
        rho0 = report.get("rho_initial") if report else None
        tuned = report.get("rho_shipped", report.get("rho_final")) if report else None
        if args.linearize:
            lin = linearize_orbit(model, gait)
            h0, p0 = initial_gains()
            rho0 = jacobian(lin, xi_from_gains(h0, p0), k0=h0.k0, k1=h0.k1).spectral_radius
            if Path(case["tuned"]).is_file():
                ht, pt = load_gains_yaml(case["tuned"])
                tuned = jacobian(lin, xi_from_gains(ht, pt), k0=ht.k0, k1=ht.k1).spectral_radius
        out = {
            "label": case["label"], "subject": subject.as_dict(), "model_total_mass_kg": model.total_mass,
            "left_shank_mass_kg": model.segments["left_shank"].mass, "right_shank_mass_kg": model.segments["shank"].mass,
            "gait_file": str(case["gait"] or "shipped"), "two_step": not gait.symmetric,
            "check": chk.as_dict(), "steps": steps, "rho_initial": rho0, "rho_tuned": tuned,
            "tuned_gains": str(Path(case["tuned"]).relative_to(REPO)),
            "bmi": _read_json(OUT / f"bmi_{key}.json"),
            "walks": {name: _walk_figures(_read_json(OUT / f"walk_{key}{suffix}.json"), gait.x_star)
                      for name, suffix in (("torso_roll", ""), ("all9", "_all9"))},
            "robustness": _read_json(OUT / f"robustness_{key}.json"),
        }
        if out["bmi"]:  # keep the figures, not every BMI record
            out["bmi"] = {k: out["bmi"].get(k) for k in ("method", "rho_initial", "rho_final", "status", "iterations", "wall_s", "message")}
        out["robustness"] = _robustness_rows(out["robustness"])
        doc["cases"][key] = out
        print(f"[{key}] residual {chk.periodicity_residual:.2e}, rho {rho0} -> {tuned}", flush=True)
    mm = _robustness_rows(_read_json(OUT / "robustness_unmodelled.json"))
    if mm:
        doc["unmodelled_prosthesis"] = mm
    RESULTS.write_text(json.dumps(doc, indent=1))
    print(f"wrote {RESULTS}")
    return 0


def _fmt(v, f=".4f"):
    return "—" if v is None else format(v, f)


def render(args) -> int:
    doc = json.loads(RESULTS.read_text())
    cases = doc["cases"]
    sym, asy = cases["symmetric"], cases["transpelvic"]
    L = []
    L.append("# Subject-specific, asymmetric amputee model")
    L.append("")
    L.append(f"Generated by `python bench/subjects_report.py render` from `docs/subjects_results.json` "
             f"(commit `{doc['meta']['git_commit'][:10]}`, host `{doc['meta']['host']}`, {doc['meta']['cpus']} CPUs, "
             f"{doc['meta']['date_utc']}). Do not edit by hand.")
    L.append("")
    L.append(INTRO.strip())
    L.append("")
    L.append("## The two gaits, step by step")
    L.append("")
    L.append("Re-simulated through the full model from x* with the controllers at xi0 (`biped-gait check`).")
    L.append("")
    head = "| | " + " | ".join(f"{c['label'].split(' (')[0]}: {s['stance']} stance" for c in (sym, asy) for s in c["steps"]) + " |"
    L.append(head)
    L.append("|---" * 5 + "|")
    rows = [("period (s)", lambda s: _fmt(s["period_s"])), ("step length (m)", lambda s: _fmt(s["step_length_m"])),
            ("step width (m)", lambda s: _fmt(s["step_width_m"]))]
    for name, f in rows:
        L.append(f"| {name} | " + " | ".join(f(s) for c in (sym, asy) for s in c["steps"]) + " |")
    for joint in sym["steps"][0]["peak_torque_nm"]:
        L.append(f"| peak \\|u\\| {joint} (N m) | " + " | ".join(_fmt(s["peak_torque_nm"][joint], ".1f") for c in (sym, asy) for s in c["steps"]) + " |")
    L.append("")
    L.append("| | " + " | ".join(c["label"] for c in (sym, asy)) + " |")
    L.append("|---|---|---|")
    for name, f in (
        ("model mass (kg)", lambda c: _fmt(c["model_total_mass_kg"], ".3f")),
        ("left (prosthetic) / right shank + foot (kg)", lambda c: f"{c['left_shank_mass_kg']:.3f} / {c['right_shank_mass_kg']:.3f}"),
        ("average speed (m/s)", lambda c: _fmt(c["check"]["speed_mps"])),
        ("CMT (two steps)", lambda c: _fmt(c["check"]["cmt"])),
        ("max \\|u\\| (N m)", lambda c: _fmt(c["check"]["max_abs_torque_nm"], ".1f")),
        ("min normal force (N)", lambda c: _fmt(c["check"]["min_normal_force_n"], ".1f")),
        ("max friction ratio", lambda c: _fmt(c["check"]["max_friction_ratio"], ".3f")),
        ("periodicity residual \\|\\|P(x*) - x*\\|\\|", lambda c: _fmt(c["check"]["periodicity_residual"], ".2e")),
        ("rho(A) at xi0", lambda c: _fmt(c["rho_initial"])),
        ("rho(A) tuned", lambda c: _fmt(c["rho_tuned"])),
        ("tuned gains", lambda c: f"`{c['tuned_gains']}`"),
    ):
        L.append(f"| {name} | " + " | ".join(f(c) for c in (sym, asy)) + " |")
    L.append("")
    L.append("## BMI tuning (rho before / after)")
    L.append("")
    L.append("Both subjects tuned with the same command (`bmi-tune --method per_step --no-refine --no-proof`, the product "
             "form A = A_L A_R over the two different steps). The walks below use today's shipped gains "
             "(`tuned.yaml`: the paper's BMI plus the transient refinement) and, for the transpelvic example, its per-step "
             "BMI gains without the refinement (not run for this page), so the two rows of the walks do not compare equal "
             "tunings; the refinement's smaller transient growth is a plausible, untested, reason for the reading-(b) fall.")
    L.append("")
    L.append("| | method | rho(A) at xi0 | rho(A) after the BMI | BMI iterations | status | wall s (under load) |")
    L.append("|---|---|---|---|---|---|---|")
    for c in (sym, asy):
        b = c["bmi"]
        if b:
            L.append(f"| {c['label'].split(' (')[0]} | {b['method']} | {_fmt(b['rho_initial'])} | {_fmt(b['rho_final'])} | "
                     f"{b['iterations']} | {b['status']} | {_fmt(b['wall_s'], '.0f')} |")
        else:
            L.append(f"| {c['label'].split(' (')[0]} | — | — | — | — | not run | — |")
    L.append("")
    L.append("## 50 steps in the ROS graph from the paper's -2 deg/s")
    L.append("")
    L.append("Deviation ||x_k - x*|| (2-norm) of the right-stance start states of the walk (the simulator's recorded "
             "post-impact states); the graph runs the controllers at 1 kHz with zero-order hold, so the walk settles on a "
             "nearby periodic walk rather than on x* itself.")
    L.append("")
    L.append("| | perturbation | status | steps | \\|\\|x_0 - x*\\|\\| | peak | \\|\\|x_K - x*\\|\\| (last right-stance start) | wall s |")
    L.append("|---|---|---|---|---|---|---|---|")
    for c in (sym, asy):
        for name, what in (("torso_roll", "torso roll rate only (reading (a))"), ("all9", "all 9 rates (reading (b))")):
            w = c["walks"].get(name)
            if w:
                L.append(f"| {c['label'].split(' (')[0]} | {min(w['perturbation_deg_s']):+g} deg/s, {what} | {w['status']} | "
                         f"{w['steps_walked']}/{w['steps_requested']} | {w['deviation_initial']:.2e} | {w['deviation_peak']:.2e} | "
                         f"{w['deviation_final']:.2e} | {_fmt(w['wall_time_s'], '.0f')} |")
            else:
                L.append(f"| {c['label'].split(' (')[0]} | {what} | not run | — | — | — | — | — |")
    L.append("")
    L.append("## Robustness to the remaining mismatch (reading (c): the condition alone, tuned gains, 50 steps)")
    L.append("")
    rs = {k: c["robustness"] or {"rows": [], "meta": {"command": "not run"}} for k, c in (("symmetric", sym), ("transpelvic", asy))}
    if any(v["rows"] for v in rs.values()):
        L.append("| condition | " + " | ".join(f"{c['label'].split(' (')[0]}: steps, rate, d_K" for c in (sym, asy)) + " |")
        L.append("|---|---|---|")
        by = {k: {r["condition"]: r for r in v["rows"] if r["gains"] == "tuned"} for k, v in rs.items()}
        for cond in by["symmetric"]:
            cells = []
            for k in ("symmetric", "transpelvic"):
                r = by[k].get(cond)
                cells.append("—" if r is None else f"{r['steps']}{'' if r['completed'] else ' (fell)'}, {_fmt(r['rate'], '.3f')}, {r['final_deviation']:.1e}")
            L.append(f"| {cond} | " + " | ".join(cells) + " |")
        L.append("")
        L.append("Commands: " + "; ".join(f"`{v['meta']['command']}`" for v in rs.values()))
    else:
        L.append("Not run.")
    L.append("")
    mm = doc.get("unmodelled_prosthesis")
    if mm:
        L.append("### Mismatch test: today's gait and gains on the transpelvic plant (the prosthesis unmodelled)")
        L.append("")
        L.append("| condition | steps | rate | d_K |")
        L.append("|---|---|---|---|")
        for c in mm["rows"]:
            if c:
                L.append(f"| {c['condition']} | {c['steps']}{'' if c['completed'] else ' (fell)'} | {_fmt(c['rate'], '.3f')} | {c['final_deviation']:.1e} |")
        L.append("")
        L.append(f"Command: `{mm['meta']['command']}`")
        L.append("")
    DOC.write_text("\n".join(L) + "\n")
    print(f"wrote {DOC}")
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="bench/subjects_report.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("what", choices=("collect", "render"))
    ap.add_argument("--linearize", action="store_true", help="collect: recompute rho(A) instead of reading the bmi-tune reports")
    args = ap.parse_args(argv)
    return collect(args) if args.what == "collect" else render(args)


if __name__ == "__main__":
    sys.exit(main())
