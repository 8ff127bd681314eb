"""Command-line tools of the core: ``biped-gait``, ``biped-poincare``, ``biped-sim``.

Errors the user can fix (a missing or malformed file, a bad argument) are printed as one line naming
the problem and exit with status 2; they never print a traceback.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from .cli_text import STDOUT, add_json_argument, emit_json, plain
from .errors import GaitFileError, NonFiniteError, ParameterError, StateShapeError
from .subject import SubjectMismatchError
from .gains import DEFAULT_K0, DEFAULT_K1

USER_ERRORS = (GaitFileError, ParameterError, StateShapeError, NonFiniteError, FileNotFoundError, SubjectMismatchError)


def _fail(msg: str) -> int:
    print(f"error: {msg}", file=sys.stderr)
    return 2


# --- biped-gait -----------------------------------------------------------------------------------------


def gait_main(argv=None) -> int:
    """``biped-gait design|check|plot``."""
    p = argparse.ArgumentParser(prog="biped-gait", description="Design, verify and plot the nominal periodic gait.")
    sub = p.add_subparsers(dest="cmd", required=True)
    d = sub.add_parser("design", help="regenerate the gait (one progress line per optimizer iteration)")
    d.add_argument("--speed", type=float, default=0.6, help="average forward speed, m/s (default 0.6)")
    d.add_argument("--out", type=Path, default=None, help="output .npz (default: the shipped gait file)")
    d.add_argument("--max-iter", type=int, default=60, help="iteration budget of each optimizer stage")
    d.add_argument("--no-cost", action="store_true", help="skip the CMT minimization (feasible point only)")
    d.add_argument("--guess", type=Path, default=None,
                   help="gait .npz whose design starts the search (default for an asymmetric subject: the shipped gait)")
    # robustness margins of the design (biped_core.gait_design.DesignSpec; defaults: the shipped gait's)
    from .gait_design import DesignSpec

    margins = d.add_argument_group("design margins (DesignSpec; the defaults are the shipped gait's)")
    for field, unit in DESIGN_MARGINS:
        margins.add_argument("--" + field.replace("_", "-"), type=float, default=None, dest=field,
                             help=f"DesignSpec.{field}, {unit} (default {getattr(DesignSpec(), field):g})")
    c = sub.add_parser("check", help="re-simulate the shipped (or given) gait through the full model")
    c.add_argument("--gait", type=Path, default=None, help="gait .npz (default: the shipped one)")
    add_json_argument(c)
    c.add_argument("--allow-subject-mismatch", action="store_true",
                   help="deliberate mismatch test: run a gait designed for another subject")
    pl = sub.add_parser("plot", help="PNGs of joints, torques, ground reaction forces and stick figures")
    pl.add_argument("--gait", type=Path, default=None, help="gait .npz (default: the shipped one)")
    pl.add_argument("--out", type=Path, required=True, help="output directory")
    for sp in (d, c, pl):
        sp.add_argument("--subject", type=Path, default=None,
                        help="subject/device YAML (ros2_ws/subjects/); default: today's subject")
    args = p.parse_args(argv)

    from .gait import Gait, default_gait_path
    from .model import build_model
    from .subject import check_subject_match, subject_or_default

    try:
        subject = subject_or_default(args.subject)
        model = build_model(subject)
        if args.cmd == "design":
            return _gait_design(model, args)
        gait = Gait.load(args.gait)
        mismatch = not check_subject_match(gait.subject, subject, allow_mismatch=getattr(args, "allow_subject_mismatch", False),
                                           what="--subject")
        if args.cmd == "check":
            from .gait_check import check_gait

            t0 = time.perf_counter()
            chk = check_gait(model, gait)
            emit_json({**chk.as_dict(), "subject": subject.name, "subject_fingerprint": subject.fingerprint(),
                       "gait_subject": (gait.subject or {}).get("name", "default"), "subject_mismatch": mismatch,
                       "two_step": not gait.symmetric}, args.json)
            if args.json != STDOUT:
                print(f"gait file            {args.gait or default_gait_path()}")
                print(f"subject              {subject.name} ({subject.fingerprint()})"
                      + ("  MISMATCH TEST: the gait was designed for another subject" if mismatch else ""))
                print(f"states               {chk.n_states}")
                for k, (tp, ln, wd) in enumerate(zip(chk.step_periods_s, chk.step_lengths_m, chk.step_widths_m)):
                    side = "right" if k == 0 else "left"
                    print(f"step {k} ({side:5s} stance) period {tp:.4f} s, length {ln:.4f} m, width {wd:.4f} m")
                print(f"average speed        {chk.speed_mps:.4f} m/s")
                print(f"periodicity residual {chk.periodicity_residual:.3e}  (||P(x*) - x*||_inf)")
                print(f"min normal force     {chk.min_normal_force_n:.1f} N")
                print(f"max friction ratio   {chk.max_friction_ratio:.3f}")
                print(f"max |torque|         {chk.max_abs_torque_nm:.1f} N m")
                print(f"min swing clearance  {chk.min_swing_clearance_m * 100:.1f} cm (15-85 % of each step)")
                print(f"CMT                  {chk.cmt:.4f}")
                print(f"theta monotonic      {chk.theta_monotonic}")
                print(f"({time.perf_counter() - t0:.1f} s)")
            return 0
        if args.cmd == "plot":
            from .gait_check import plot_gait

            for path in plot_gait(model, gait, args.out):
                print(path)
            return 0
    except USER_ERRORS as exc:
        return _fail(str(exc))
    return 2


#: The ``biped-gait design`` options that set a margin of :class:`~biped_core.gait_design.DesignSpec`: (field, unit).
DESIGN_MARGINS = (("min_liftoff_speed", "m/s"), ("lift_slope", "m per unit of the step's normalized time"),
                  ("min_normal_force", "N"), ("max_friction", "tangential / normal force"),
                  ("min_touchdown_speed", "m/s"), ("clearance", "m"), ("torque_limit", "N m"))


def _gait_design(model, args) -> int:
    from .gait import Gait, default_gait_path
    from .gait_design import DesignSpec, design_gait, design_two_step_gait

    if not (0.2 <= args.speed <= 1.5):
        return _fail(f"--speed {args.speed} m/s is outside the designable range [0.2, 1.5]")
    if args.subject is not None and args.out is None:
        return _fail("--subject needs --out GAIT.npz (the shipped gait file is today's subject's)")
    overrides = {f: getattr(args, f) for f, _ in DESIGN_MARGINS if getattr(args, f, None) is not None}
    bad = [f"--{f.replace('_', '-')} {v}" for f, v in overrides.items() if not (np.isfinite(v) and v >= 0)]
    if bad:
        return _fail(f"{', '.join(bad)}: a design margin must be a finite number >= 0")
    spec = DesignSpec(speed=args.speed, **overrides)
    guess = None
    if args.guess is not None and args.guess.suffix == ".npy":  # a two-step design vector saved by an earlier run
        from .gait_design import TwoStepDesign

        guess = TwoStepDesign.unpack(np.load(args.guess), spec.degree)
    elif args.guess is not None:
        guess = Gait.load(args.guess).design
    if model.is_symmetric:
        print(f"subject {model.subject.name}: symmetric legs, mirror design (one step, its mirror image the other)")
        res = design_gait(model, spec, guess=guess, max_iter=args.max_iter, optimize_cost=not args.no_cost, progress=print)
        steps = [res.metrics]
    else:
        print(f"subject {model.subject.name}: the legs differ, two-step design (no mirror assumption)")
        if guess is None:
            guess = Gait.load().design  # start from the shipped symmetric gait
        res = design_two_step_gait(model, spec, guess=guess, max_iter=args.max_iter, optimize_cost=not args.no_cost,
                                   progress=lambda line: print(line, flush=True),
                                   checkpoint=str(Path(args.out).with_suffix(".design.npy")))
        steps = res.metrics
        # keep the solved unknowns whatever the outcome (a later run can start from them: --guess FILE.npy)
        keep = Path(args.out).with_suffix(".design.npy")
        keep.parent.mkdir(parents=True, exist_ok=True)
        np.save(keep, res.design.pack())
        print(f"two-step design vector: {keep}")
    print(f"design: {res.status}: {res.message} ({res.wall_s:.0f} s)")
    if res.status != "converged":
        print("not writing a gait file: the design did not converge", file=sys.stderr)
        return 1
    m = steps[0]
    length = sum(s.step_length for s in steps) / len(steps)
    duration = sum(s.period for s in steps) / len(steps)
    info = {
        "speed_mps": length / duration,
        "step_length_m": length,
        "step_width_m": m.step_width,
        "period_s": duration,
        "cmt": sum(s.cmt * s.step_length for s in steps) / sum(s.step_length for s in steps),
        "design_residual": res.residual,
        "design_wall_s": res.wall_s,
        "design_iterations": res.iterations,
        "design_cost_stage": not args.no_cost,
    }
    if len(steps) == 2:
        info["steps"] = [
            {"stance": side, "period_s": s.period, "step_length_m": s.step_length, "step_width_m": s.step_width,
             "cmt": s.cmt, "max_abs_torque_nm": s.max_abs_torque, "min_normal_force_n": s.min_normal_force}
            for side, s in zip(("right", "left"), steps)
        ]
    out_path = Path(args.out or default_gait_path())
    gait = Gait.from_design(model, res.design, spec, info)
    out = gait.save(out_path)
    print(f"wrote {out}")
    return 0


# --- biped-sim ------------------------------------------------------------------------------------------


def sim_main(argv=None) -> int:
    """``biped-sim``: offline closed-loop walk of the decentralized controllers (no ROS)."""
    p = argparse.ArgumentParser(prog="biped-sim", description="Offline walk with the decentralized controllers.")
    p.add_argument("--steps", type=int, default=10, help="steps to walk (10)")
    p.add_argument("--gains", default="initial", help="initial | FILE.yaml (ROS parameter file of both controllers)")
    p.add_argument("--perturb-deg-s", type=float, default=-2.0, help="added to every velocity component, deg/s")
    p.add_argument("--gait", type=Path, default=None, help="gait .npz (default: the shipped one)")
    _subject_args(p)
    args = p.parse_args(argv)
    from .closed_loop import decentralized_controller
    from .gait import Gait
    from .layout import NQ
    from .simulate import simulate

    try:
        gait = Gait.load(args.gait)
        model, _, _ = _subject_model(args, gait)
        if args.gains == "initial":
            ctrl = decentralized_controller(model, gait)
        else:
            from .gains_io import load_gains_yaml

            hum, pro = load_gains_yaml(args.gains)
            ctrl = decentralized_controller(model, gait, hum, pro)
    except USER_ERRORS as exc:
        return _fail(str(exc))
    x0 = gait.x_star.copy()
    x0[NQ:] += np.radians(args.perturb_deg_s)

    def report(step):
        dev = np.abs(step.x_plus - (gait.x_star if step.index % 2 else _mirror(gait))).max()
        print(f"step {step.index + 1:3d} ({step.stance.name.lower():5s} stance) t = {step.t_impact:6.3f} s  "
              f"length {step.step_vector[0]:.3f} m  |x+ - x*|_inf {dev:.3e}")

    res = simulate(model, x0, ctrl, args.steps, raise_on_fall=False, progress=report)
    print(f"{res.status}: {res.n_steps} steps" + (f" ({res.reason})" if res.reason else ""))
    return 0 if res.status == "completed" else 1


def _mirror(gait):
    from .layout import Stance

    return gait.start_state(Stance.LEFT)  # the mirror of x* for a symmetric gait


def _subject_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--subject", type=Path, default=None,
                   help="subject/device YAML (ros2_ws/subjects/); default: today's subject")
    p.add_argument("--allow-subject-mismatch", action="store_true",
                   help="deliberate mismatch test: drive this subject's model with a gait designed for another")


def _subject_model(args, gait):
    """(model, subject, mismatch) for ``--subject``; refuses a gait designed for another subject."""
    from .model import build_model
    from .subject import check_subject_match, subject_or_default

    subject = subject_or_default(args.subject)
    ok = check_subject_match(gait.subject, subject, allow_mismatch=args.allow_subject_mismatch, what="--subject")
    return build_model(subject), subject, not ok


# --- biped-poincare -------------------------------------------------------------------------------------


def _xi_from_arg(spec: str, k0: float, k1: float):
    """``initial`` -> xi0; a ``.yaml`` parameter file -> its xi (and k0, k1); a ``.npy``/``.txt`` -> 78 values."""
    from .gains import initial_gains, xi_from_gains

    if spec == "initial":
        return xi_from_gains(*initial_gains(k0=k0, k1=k1)), k0, k1
    path = Path(spec)
    if not path.is_file():
        raise ParameterError(f"--xi {spec}: no such file (give 'initial', a gains .yaml, or a .npy/.txt of 78 values)")
    if path.suffix in (".yaml", ".yml"):
        from .gains_io import load_gains_yaml

        hum, pro = load_gains_yaml(path)
        if (hum.k0, hum.k1) != (pro.k0, pro.k1):
            raise ParameterError(f"{path}: the two controllers have different k0/k1; the analysis assumes equal gains")
        return xi_from_gains(hum, pro), hum.k0, hum.k1
    try:
        xi = np.load(path) if path.suffix == ".npy" else np.loadtxt(path)
    except (OSError, ValueError) as exc:
        raise ParameterError(f"{path}: cannot read a parameter vector ({exc})") from None
    xi = np.ravel(xi)
    if xi.shape != (78,) or not np.all(np.isfinite(xi)):
        raise ParameterError(f"{path}: expected 78 finite values, got shape {xi.shape}")
    return xi, k0, k1


def poincare_main(argv=None) -> int:
    """``biped-poincare``: A(xi), its spectrum and (with --check) the agreement with finite differences."""
    p = argparse.ArgumentParser(prog="biped-poincare", description="Poincaré-map Jacobian of the decentralized closed loop.")
    p.add_argument("--xi", default="initial", help="initial | gains.yaml | xi.npy/.txt (78 values)")
    p.add_argument("--k0", type=float, default=DEFAULT_K0, help="output PD stiffness, 1/s^2 (ignored for .yaml)")
    p.add_argument("--k1", type=float, default=DEFAULT_K1, help="output PD damping, 1/s (ignored for .yaml)")
    p.add_argument("--gait", type=Path, default=None, help="gait .npz (default: the shipped one)")
    p.add_argument("--check", action="store_true", help="compare with central differences of the nonlinear map")
    add_json_argument(p)
    p.add_argument("--plot", type=Path, default=None, help="eigenvalue plot (PNG) with the unit circle")
    _subject_args(p)
    args = p.parse_args(argv)
    from .gait import Gait
    from .poincare import jacobian, linearize_orbit

    try:
        gait = Gait.load(args.gait)
        model, subject, mismatch = _subject_model(args, gait)
        xi, k0, k1 = _xi_from_arg(args.xi, args.k0, args.k1)
    except USER_ERRORS as exc:
        return _fail(str(exc))
    t0 = time.perf_counter()
    lin = linearize_orbit(model, gait)
    J = jacobian(lin, xi, k0=k0, k1=k1, sensitivity=True)
    ev = J.eigenvalues
    out = {
        "n_states": 18,
        "n_params": 78,
        "n_free_params": 78 - 36,
        "jacobian_shape": list(J.A.shape),
        "section_shape": list(J.A_section.shape),
        "spectral_radius": J.spectral_radius,
        "dominant_eigenvalues": [[float(e.real), float(e.imag)] for e in ev[:6]],
        "orbit_linearization_s": lin.build_s,
        "subject": subject.name,
        "subject_fingerprint": subject.fingerprint(),
        "subject_mismatch": mismatch,
        "two_step": not gait.symmetric,
        "jacobian_and_sensitivities_s": J.wall_s,
    }
    if args.check:
        from .poincare_check import fd_jacobian, fd_sensitivity_error

        A_fd = fd_jacobian(model, gait, xi, k0=k0, k1=k1)
        out["fd_max_rel_error"] = float(np.abs(J.A - A_fd).max() / np.abs(A_fd).max())
        ev_fd = np.linalg.eigvals(J.basis.T @ A_fd @ J.basis)
        ev_fd = ev_fd[np.argsort(-np.abs(ev_fd))]
        out["fd_dominant_eigenvalues"] = [[float(e.real), float(e.imag)] for e in ev_fd[:6]]
        out["sensitivity_fd_max_rel_error"] = fd_sensitivity_error(lin, xi, J.dA, k0=k0, k1=k1)
    if args.plot:
        from .poincare_check import plot_eigenvalues

        plot_eigenvalues(ev, args.plot, title=f"Poincaré map eigenvalues (rho = {J.spectral_radius:.4g})")
        out["plot"] = str(args.plot)
    out["wall_s"] = time.perf_counter() - t0
    emit_json(out, args.json)
    if args.json != STDOUT:
        print(f"Jacobian {J.A.shape[0]}x{J.A.shape[1]} (section {J.A_section.shape[0]}x{J.A_section.shape[1]}), "
              f"78 parameters (42 free of the output-matrix gauge)")
        print(f"spectral radius      {J.spectral_radius:.6g}")
        print("dominant eigenvalues " + ", ".join(f"{e.real:+.4f}{e.imag:+.4f}j" for e in ev[:6]))
        for key in ("fd_max_rel_error", "sensitivity_fd_max_rel_error"):
            if key in out:
                print(f"{key:21s}{out[key]:.2e}")
        print(f"A + 78 sensitivities in {J.wall_s:.2f} s (orbit linearization {lin.build_s:.1f} s, once per gait)")
    return 0


# --- biped-plot-walk ------------------------------------------------------------------------------------


def plot_walk_main(argv=None) -> int:
    """``biped-plot-walk``: the paper's Fig. 2 (torso phase portraits over a 50-step walk) and the
    deviation per stride on a log scale with the slope rho(A) predicts."""
    p = argparse.ArgumentParser(prog="biped-plot-walk", description=plain(plot_walk_main.__doc__.split("\n")[0]))
    p.add_argument("--gains", default="tuned", help="tuned | tuned_bmi | initial | FILE.yaml")
    p.add_argument("--steps", type=int, default=50, help="steps to walk (50)")
    p.add_argument("--perturb-deg-s", type=float, default=-2.0, help="added to every velocity component, deg/s (-2)")
    p.add_argument("--perturb-component", default="all",
                   help="a coordinate name (e.g. torso_roll) or 'all' (the nine velocity components)")
    p.add_argument("--gait", type=Path, default=None, help="gait .npz (default: the shipped one)")
    p.add_argument("--out", type=Path, required=True, help="output directory for the PNGs")
    args = p.parse_args(argv)
    from .gains import initial_gains, xi_from_gains
    from .gains_io import load_gains_yaml
    from .gait import Gait
    from .layout import COORDINATE_NAMES
    from .model import build_model
    from .poincare import jacobian, linearize_orbit
    from .simulate import SimOptions, simulate

    repo = Path(__file__).resolve().parents[2]
    try:
        model = build_model()
        gait = Gait.load(args.gait)
        if args.gains == "initial":
            hum, pro = initial_gains()
        else:
            path = {"tuned": repo / "ros2_ws/config/tuned.yaml", "tuned_bmi": repo / "ros2_ws/config/tuned_bmi.yaml"}.get(
                args.gains, Path(args.gains))
            hum, pro = load_gains_yaml(path)
        if args.perturb_component != "all" and args.perturb_component not in COORDINATE_NAMES:
            raise ParameterError(f"--perturb-component {args.perturb_component!r}: use 'all' or one of {COORDINATE_NAMES}")
    except USER_ERRORS as exc:
        return _fail(str(exc))
    from .closed_loop import decentralized_controller
    from .verification import perturbed_state

    comp = None if args.perturb_component == "all" else COORDINATE_NAMES.index(args.perturb_component)
    x0 = perturbed_state(gait, comp, args.perturb_deg_s)
    ctrl = decentralized_controller(model, gait, hum, pro)
    rho = jacobian(linearize_orbit(model, gait), xi_from_gains(hum, pro), k0=hum.k0, k1=hum.k1).spectral_radius

    def progress(step):
        if step.index % 2 == 1:
            print(f"stride {step.index // 2 + 1:3d}: |x - x*|_inf = {np.abs(step.x_plus - gait.x_star).max():.3e}", flush=True)

    res = simulate(model, x0, ctrl, args.steps, options=SimOptions(rtol=1e-9, atol=1e-9), raise_on_fall=False,
                   progress=progress)
    print(f"{res.status}: {res.n_steps} steps" + (f" ({res.reason})" if res.reason else "") + f"; rho(A) = {rho:.4f}")
    args.out.mkdir(parents=True, exist_ok=True)
    from .analysis_plots import _plt, plot_torso_phase_portraits

    p1 = plot_torso_phase_portraits(res.x, res.stance, args.out / "walk_phase_portraits.png")
    plt = _plt()
    dev = [np.abs(x0 - gait.x_star).max()] + [np.abs(s.x_plus - gait.x_star).max() for s in res.steps if s.index % 2 == 1]
    k = np.arange(len(dev))
    fig, ax = plt.subplots(figsize=(6.5, 4))
    ax.semilogy(k, dev, "o-", ms=4, label="simulated |x_k - x*|_inf (full nonlinear model)")
    # Anchor the predicted slope where the walk has entered the linear regime (deviation below 1 % of
    # its peak), so the measured decay and rho(A) can be compared by eye.
    dev_arr = np.asarray(dev)
    k0 = int(np.argmax(dev_arr < 1e-2 * dev_arr.max())) if np.any(dev_arr < 1e-2 * dev_arr.max()) else 0
    kk = np.arange(k0, len(dev))
    ax.semilogy(kk, dev_arr[k0] * rho ** (kk - k0), "--", color="tab:red", label=f"slope of rho(A) = {rho:.4f} (from stride {k0})")
    ax.set_xlabel("stride k (start of right stance)")
    ax.set_ylabel("deviation from x*")
    ax.set_title(f"{args.gains} gains, {args.perturb_deg_s:+g} deg/s on {args.perturb_component}", fontsize=9)
    ax.set_ylim(max(min(dev) * 0.3, 1e-12), max(dev) * 3)
    ax.grid(True, which="both", lw=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    p2 = args.out / "walk_deviation.png"
    fig.savefig(p2, dpi=110)
    plt.close(fig)
    print(p1)
    print(p2)
    return 0 if res.status == "completed" else 1
