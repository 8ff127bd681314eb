"""``biped-analyze BAG``: what a recorded walking run did, stride by stride.

Command line (console script ``biped-analyze``, or ``python -m biped_ros.analyze``)::

    biped-analyze BAG [--json [PATH]] [--plots DIR] [--x-star V,V,...(18) | --gait FILE]
                      [--section {impact,sample}] [--transient N] [--floor-factor F]
                      [--predicted-rho RHO] [--normal-force]

It reads the bag (:func:`biped_bag.run_reader.read_run`) and reports a text summary, or with ``--json``
one JSON object on stdout (``--json PATH``: into PATH, the summary still printed), keys below:

``steps``
    impacts walked (stance changes of ``/gait/phase``);
``poincare_states``, ``stride_times``, ``section_methods``, ``deviation_floor``
    the state at the start of each right stance (:mod:`biped_core.stride_analysis`: by default the
    exact post-impact state, re-integrating the impact's control period with the recorded command);
``deviation_per_stride``, ``x_star``, ``x_star_source``
    |x_k - x*| with x* the orbit's fixed point (default: the shipped gait file,
    ``biped_core.gait.Gait.load().x_star``; ``--x-star``/``--gait`` to choose; null if unavailable);
``contraction_rate``, ``contraction_fit``, ``contraction_of``, ``settled``
    rho per stride from a log-linear fit of the deviations (R^2, strides used, transient, floor). A
    sampled walk settles at a periodic walk next to x* (d_k levels off above the measurement floor):
    then ``settled`` gives the level and the stride after which the walk sits on it, and the rate is
    that of the stride differences |x_k+1 - x_k| (``contraction_of``: ``stride_difference``; the fit of
    d_k into the plateau is kept as ``contraction_fit_d``), as ``bench/robustness.py`` computes it
    offline (:func:`settled_analysis`);
``predicted_rho``, ``rate_over_predicted``
    the tuner's prediction for the recorded gains when given with ``--predicted-rho`` (else null);
``gain_changes``, ``gains_at_start``
    accepted gain-parameter changes of the controllers (:func:`biped_bag.bag.parameter_history`), with
    the sim time at which the recorder received them and the first stride run entirely under them
    (gains are applied at the next impact); the gain values at the start of the recording;
``peak_torques``
    max |torque| per joint over the commanded efforts, N m;
``min_normal_force``
    only with ``--normal-force``: the smallest stance normal force, recomputed from the recorded state
    and torques with the model (exact for a lockstep run; ~30 us per tick).

``--plots DIR`` writes ``torso_phase_portraits.png``, ``deviation_per_stride.png`` and
``joint_torques.png``. Exit status 0, or 2 with a message naming the bag and the problem.
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from biped_core.cli_text import JSON_HELP, STDOUT, add_json_argument, emit_json, plain
from biped_core.gains import LocalGains
from biped_core.layout import HUMAN, NX, PROSTHESIS, Stance
from biped_core.stride_analysis import DEFAULT_TRANSIENT, FLOOR_FACTOR, MIN_STRIDES, analyze_strides, normal_forces, stance_changes

from biped_bag.run_reader import RecordedRun, read_run
from .stamps import NS_PER_S
from .topics import NODE_OF_SUBSYSTEM

PLOT_FILES = ("torso_phase_portraits.png", "deviation_per_stride.png", "joint_torques.png")
#: Strides at the end of a walk whose median is its settled level (of d_k) and jitter floor (of s_k); the
#: same as ``bench/robustness.py``'s ``TAIL``, so a recorded walk and its offline twin give the same numbers.
SETTLE_TAIL = 10
#: s_k enters the stride-difference fit only above this many jitter floors (``bench/robustness.py``'s
#: ``TAIL_FLOOR_FACTOR``): below it the change from stride to stride is the hold's jitter, not dynamics.
SETTLE_FLOOR_FACTOR = 3.0


def settled_analysis(deviation: np.ndarray, states: np.ndarray, section_floor: np.ndarray, *, transient: int,
                     floor_factor: float, min_strides: int) -> dict | None:
    """Whether a walk settled at a level above its measurement floor, and how fast it got there.

    A sampled walk (the zero-order hold of the node graph) does not converge to x*, the fixed point of the
    continuous closed loop, but to a periodic walk next to it: d_k = |x_k - x*| levels off at that
    distance, and a log-linear fit of d_k runs into the plateau (a rate near 1 with a poor R^2). When the
    level, the median of the last :data:`SETTLE_TAIL` d_k, exceeds ``floor_factor`` times the section's
    floor, the rate is instead that of the stride differences s_k = |x_{k+1} - x_k| (which go to zero
    as the walk converges to its own orbit), fitted above :data:`SETTLE_FLOOR_FACTOR` times their own
    tail median (the jitter of the hold), as ``bench/robustness.py`` does for its sampled walks.

    Returns
    -------
    dict or None
        None when the walk is too short to tell (fewer than :data:`SETTLE_TAIL` + ``min_strides``
        strides) or when d_k does reach the floor; else ``level`` (the settled d), ``after_strides``
        (the first stride from which s_k stays within :data:`SETTLE_FLOOR_FACTOR` x its floor),
        ``s_floor``, ``stride_difference`` and ``fit`` (of s_k; its rate is the contraction).
    """
    from biped_core.perturbations import stride_differences
    from biped_core.stride_analysis import fit_contraction

    d = np.asarray(deviation, float)
    if d.size < SETTLE_TAIL + min_strides:
        return None
    level = float(np.median(d[-SETTLE_TAIL:]))
    measured = float(np.nanmedian(np.nan_to_num(np.asarray(section_floor, float)[-SETTLE_TAIL:], nan=0.0)))
    if not level > floor_factor * measured:
        return None
    sdiff = stride_differences(states)
    s_floor = float(np.median(sdiff[-SETTLE_TAIL:]))
    fit = fit_contraction(sdiff, np.full(sdiff.shape, s_floor), transient=transient, floor_factor=SETTLE_FLOOR_FACTOR,
                          min_strides=min_strides)
    above = np.flatnonzero(sdiff > SETTLE_FLOOR_FACTOR * s_floor)
    after = int(above[-1] + 1) if above.size else 0
    return {"level": level, "after_strides": after, "s_floor": s_floor,
            "stride_difference": [float(v) for v in sdiff], "fit": fit.as_dict()}


def parse_x_star(text: str) -> np.ndarray:
    """18 floats separated by commas and/or spaces.

    Raises
    ------
    ValueError
        Naming how many values were given.
    """
    parts = [p for p in re.split(r"[,\s]+", text.strip()) if p]
    try:
        values = np.array([float(p) for p in parts])
    except ValueError:
        raise ValueError(f"--x-star must be {NX} numbers separated by commas, got {text!r}") from None
    if values.shape != (NX,) or not np.all(np.isfinite(values)):
        raise ValueError(f"--x-star must be {NX} finite numbers (q rad, then dq rad/s), got {values.size}")
    return values


def default_x_star(gait_path: str | None = None) -> tuple[np.ndarray, str]:
    """x* of a gait file (default: the shipped one) and a description of where it came from.

    Raises
    ------
    biped_core.errors.GaitFileError
        If the gait file is missing or invalid.
    """
    from biped_core.gait import Gait, default_gait_path

    gait = Gait.load(gait_path)
    return gait.x_star, f"gait file {gait_path or default_gait_path()}"


def _subsystem_of_node(node: str):
    short = node.rsplit("/", 1)[-1]
    for sub in (HUMAN, PROSTHESIS):
        if NODE_OF_SUBSYSTEM[sub.name] == short:
            return sub
    return None


def _json_value(v: Any) -> Any:
    if isinstance(v, (list, tuple)):
        return [_json_value(e) for e in v]
    if isinstance(v, float) and not np.isfinite(v):
        return None
    return v


def gain_changes(run: RecordedRun, stride_tick_times: np.ndarray, impact_tick_times: np.ndarray) -> tuple[list, dict]:
    """(changes, values at start) of the controllers' gain parameters; see the module docstring."""
    changes, at_start = [], {}
    t0 = int(run.state.log_ns.min()) if len(run.state) else 0
    for c in run.parameter_changes:
        sub = _subsystem_of_node(c.node)
        if sub is None or c.name not in LocalGains.parameter_names(sub.name):
            continue
        if c.source == "snapshot":
            at_start.setdefault(c.node, {})[c.name] = _json_value(c.value)
            continue
        if c.source != "changed":
            continue
        sim_t = run.sim_time_of_log(c.log_time_ns)
        applied = None
        first_stride = None
        if sim_t is not None:
            later = impact_tick_times[impact_tick_times > sim_t + 1e-12]
            applied = float(later[0]) if later.size else None
            if applied is not None:
                k = np.flatnonzero(stride_tick_times >= applied - 1e-12)
                first_stride = int(k[0]) if k.size else None
        changes.append(
            {
                "node": c.node,
                "name": c.name,
                "value": _json_value(c.value),
                "log_time_s": (c.log_time_ns - t0) / NS_PER_S,
                "sim_time_s": sim_t,
                "applied_at_impact_s": applied,
                "first_full_stride": first_stride,
            }
        )
    return changes, at_start


def analyze_run(
    run: RecordedRun,
    *,
    x_star: np.ndarray | None = None,
    x_star_source: str | None = None,
    model=None,
    method: str = "impact",
    transient: int = DEFAULT_TRANSIENT,
    floor_factor: float = FLOOR_FACTOR,
    min_strides: int = MIN_STRIDES,
    predicted_rho: float | None = None,
    normal_force: bool = False,
) -> dict:
    """The JSON report of a recorded run (keys: see the module docstring).

    ``model`` defaults to :func:`biped_core.model.build_model` (needed by the ``impact`` section method
    and ``normal_force``).
    """
    from biped_core.model import build_model

    model = model or build_model()
    tk = run.ticks()
    rep = analyze_strides(
        tk.t, tk.x, tk.stance, tk.u, x_star=x_star, model=model, method=method,
        transient=transient, floor_factor=floor_factor, min_strides=min_strides, predicted_rho=predicted_rho,
    )  # fmt: skip
    out = rep.as_dict()
    settled = None
    if rep.deviation is not None and len(rep.section):
        settled = settled_analysis(rep.deviation, rep.section.x, rep.section.floor, transient=transient,
                                   floor_factor=floor_factor, min_strides=min_strides)
    if settled is not None:
        # the d_k fit would run into the plateau: report the plateau, and the rate of s_k instead
        out["contraction_fit_d"] = out["contraction_fit"]
        out["contraction_rate"] = settled["fit"]["rate"]
        out["contraction_fit"] = settled["fit"]
        out["contraction_of"] = "stride_difference"
        out["rate_over_predicted"] = (out["contraction_rate"] / predicted_rho) if (out["contraction_rate"] is not None and predicted_rho) else None
    else:
        out["contraction_of"] = "deviation"
    out["settled"] = settled
    stride_ticks = tk.t[rep.section.sample_index] if len(rep.section) else np.zeros(0)
    impact_ticks = tk.t[stance_changes(tk.stance)]
    changes, at_start = gain_changes(run, stride_ticks, impact_ticks)
    peaks = {}
    for sub in (HUMAN, PROSTHESIS):
        cmd = run.commands.get(sub.name)
        if cmd is not None and len(cmd):
            for j, name in enumerate(cmd.names):
                peaks[name] = float(np.max(np.abs(cmd.effort[:, j])))
    out = {
        "bag": str(run.path),
        "ticks": int(tk.t.size),
        "sim_time_s": [float(tk.t[0]), float(tk.t[-1])] if tk.t.size else None,
        **out,
        "section_stance": Stance.RIGHT.name.lower(),
        "section_method": method,
        "x_star": None if x_star is None else [float(v) for v in x_star],
        "x_star_source": x_star_source,
        "gain_changes": changes,
        "gains_at_start": at_start,
        "peak_torques": peaks,
    }
    if normal_force:
        fn = normal_forces(model, tk.x, tk.u, tk.stance)
        if np.any(np.isfinite(fn)):
            i = int(np.nanargmin(fn))
            out["min_normal_force"] = {"value_n": float(fn[i]), "sim_time_s": float(tk.t[i]), "ticks_evaluated": int(np.isfinite(fn).sum())}
    out["_report"] = rep  # for the plots; dropped before printing
    out["_ticks"] = tk
    return out


def write_plots(report: dict, run: RecordedRun, out_dir: str | Path) -> list[Path]:
    """The three PNGs of the module docstring in ``out_dir`` (created)."""
    from biped_core.analysis_plots import plot_deviation, plot_torques, plot_torso_phase_portraits

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    tk = report["_ticks"]
    paths = [
        plot_torso_phase_portraits(tk.x, tk.stance, out_dir / PLOT_FILES[0]),
        plot_deviation(report["_report"], out_dir / PLOT_FILES[1]),
    ]
    series = []
    for sub, title in ((PROSTHESIS, "prosthesis (left leg)"), (HUMAN, "human (right leg)")):
        cmd = run.commands.get(sub.name)
        if cmd is not None and len(cmd):
            series.append((title, cmd.stamp_ns / NS_PER_S, cmd.effort, cmd.names))
        else:
            series.append((f"{title}: no commands recorded", np.zeros(0), np.zeros((0, sub.nu)), ()))
    paths.append(plot_torques(series, out_dir / PLOT_FILES[2]))
    return paths


def format_report(r: dict) -> str:
    """The text summary printed without ``--json``."""
    lines = [f"bag: {r['bag']} ({r['ticks']} ticks, sim time {r['sim_time_s'][0]:.3f} to {r['sim_time_s'][1]:.3f} s)"]
    lines.append(f"steps walked: {r['steps']}; strides on the section (start of right stance): {r['strides']}")
    lines.append(f"x*: {r['x_star_source'] or 'unavailable'}")
    dev = r["deviation_per_stride"]
    if dev is not None:
        lines.append("deviation per stride |x_k - x*|: " + (", ".join(f"{d:.3e}" for d in dev) or "none"))
        fit = r["contraction_fit"]
        st = r.get("settled")
        if st is not None:
            lines.append(
                f"settled at the floor |x_k - x*| = {st['level']:.3e} after {st['after_strides']} strides (the sampled "
                f"walk's own periodic orbit, next to x*; no rate is fitted into the plateau)"
            )
        of = "|x_k+1 - x_k|" if st is not None else "|x_k - x*|"
        if r["contraction_rate"] is not None:
            lines.append(
                f"contraction rate of {of}: {fit['rate']:.6f} per stride (R^2 = {fit['r_squared']:.6f}, "
                f"{fit['n_strides']} strides {fit['first_stride']}..{fit['last_stride']})"
            )
        else:
            lines.append(f"contraction rate of {of}: not fitted ({fit['reason']})")
        if r["predicted_rho"] is not None:
            lines.append(f"predicted rho: {r['predicted_rho']:.6f}; fitted / predicted = {r['rate_over_predicted']}")
    if r["gain_changes"]:
        for c in r["gain_changes"]:
            lines.append(
                f"gain change: {c['node']} {c['name']} received at sim t = {c['sim_time_s']}, applied at the impact "
                f"at {c['applied_at_impact_s']}, first full stride {c['first_full_stride']}"
            )
    else:
        lines.append("gain changes: none")
    if r["peak_torques"]:
        lines.append("peak |torque| (N m): " + ", ".join(f"{k} {v:.2f}" for k, v in r["peak_torques"].items()))
    if "min_normal_force" in r:
        m = r["min_normal_force"]
        lines.append(f"min normal force: {m['value_n']:.2f} N at sim t = {m['sim_time_s']:.3f} s")
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="biped-analyze", description=plain(__doc__.split("\n\n")[0]))
    p.add_argument("bag", help="bag directory (holding metadata.yaml and the .mcap file)")
    add_json_argument(p, JSON_HELP + "; with a PATH the text summary still goes to stdout")
    p.add_argument("--plots", metavar="DIR", help="write phase portraits, deviation and torque PNGs into DIR")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--x-star", metavar="V,...", help=f"the fixed point x*: {NX} numbers (default: the shipped gait's)")
    g.add_argument("--gait", metavar="FILE", help="take x* from this gait .npz")
    p.add_argument("--section", choices=("impact", "sample"), default="impact",
                   help="section state: exact post-impact state (default) or the first right-stance sample")  # fmt: skip
    p.add_argument("--transient", type=int, default=DEFAULT_TRANSIENT, help=f"strides skipped by the fit ({DEFAULT_TRANSIENT})")
    p.add_argument("--floor-factor", type=float, default=FLOOR_FACTOR, help=f"fit only strides above this many floors ({FLOOR_FACTOR:g})")
    p.add_argument("--predicted-rho", type=float, help="the contraction the tuner predicted for the recorded gains")
    p.add_argument("--normal-force", action="store_true", help="recompute the stance normal force at every tick (slow)")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``biped-analyze``; see the module docstring."""
    from biped_core.errors import GaitFileError

    args = build_parser().parse_args(list(argv) if argv is not None else None)
    try:
        x_star, source = None, None
        if args.x_star is not None:
            x_star, source = parse_x_star(args.x_star), "--x-star"
        elif args.gait is not None:
            x_star, source = default_x_star(args.gait)
        else:
            try:
                x_star, source = default_x_star()
            except GaitFileError as exc:
                print(f"biped-analyze: warning: no x* ({exc}); deviations are not computed (pass --x-star or --gait)", file=sys.stderr)
        if args.transient < 0:
            raise ValueError(f"--transient must be >= 0, got {args.transient}")
        run = read_run(args.bag)
        report = analyze_run(
            run, x_star=x_star, x_star_source=source, method=args.section, transient=args.transient,
            floor_factor=args.floor_factor, predicted_rho=args.predicted_rho, normal_force=args.normal_force,
        )  # fmt: skip
        if args.plots:
            report["plots"] = [str(p) for p in write_plots(report, run, args.plots)]
    except (OSError, ValueError, LookupError) as exc:
        print(f"biped-analyze: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 2
    public = {k: v for k, v in report.items() if not k.startswith("_")}
    try:
        emit_json(public, args.json)
    except OSError as exc:
        print(f"biped-analyze: {type(exc).__name__}: cannot write --json {args.json!r}: {exc}", file=sys.stderr)
        return 2
    if args.json != STDOUT:
        print(format_report(public))
        if args.plots:
            print("plots: " + ", ".join(public["plots"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
