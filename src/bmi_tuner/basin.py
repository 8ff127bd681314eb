"""Basins of attraction by bisection, run as a campaign of walks (``bmi-tune``'s basin stage).

Command line (the same stage alone, from saved gains)::

    python -m bmi_tuner.basin [--xi ros2_ws/config/tuned.xi.npy | --gains FILE.yaml] [--initial] [--readings single all]
                              [--components 0,1,...] [--hi 8] [--hi-initial 2] [--resolution 0.125]
                              [--steps 50] [--period S] [--json ros2_ws/out/basin_walks.json] [--resume]
                              [--executor {process,dask}] [--scheduler ADDRESS] [--workers N]

The basin of one gain set and one reading is the largest amplitude (deg/s) of the velocity error at x* for
which the reading converges: reading (a), ``single``: each listed velocity component alone at -amp and at
+amp (all 18 walks converge); reading (b), ``all``: the nine together at -amp. It is found by bisection on
[lo, hi] to ``resolution``, exactly as :func:`biped_core.verification.basin` does (hi first; then the
midpoints), every probe being a set of walks of the full nonlinear model that stop as soon as they converge.
With ``--period S`` the walks run the sampled loop of the ROS graph (zero-order hold at S) instead, each to
its last step, and converge by the sampled criterion of :func:`biped_core.verification.walk`.

What scales: a bisection is sequential (each probe depends on the last), but

* the walks of one probe are independent (18 for reading (a)), and
* the bisections are independent of each other: the tuned and the initial gains, readings (a) and (b),
  four bisections in ``bmi-tune``, all advance at the same time.

So every walk is one job of a :class:`biped_core.campaign.JobRunner` (a local process pool, or a dask
cluster with ``--executor dask [--scheduler ADDRESS]``): each bisection submits the walks of its current
probe, and moves on as soon as the probe is decided (its walks all converged, or one failed: the
not-yet-started walks of a failed probe are cancelled, the running ones finish and are kept). Up to
18 x 2 + 2 walks run at once.

Every finished walk goes to the results file (``--json``; :class:`biped_core.campaign.ResultsFile`:
atomically rewritten, ``meta.complete`` false until the end) as it finishes, keyed by its identity (gain
set, component, amplitude). ``--resume`` replays the bisections from the walks already in the file and runs
only the missing ones: the walks are deterministic, so the result equals one uninterrupted run. The file's
settings (steps, gait, subject, gains' hashes, k0, k1) must match to resume; the bisection bounds need not
(a walk is the same walk for any bounds). One progress line per walk, with an ETA from an upper bound of
the walks left.
"""

from __future__ import annotations

import argparse
import hashlib
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from biped_core.campaign import CampaignError, JobRunner, ResultsFile, add_arguments, format_eta, job_key
from biped_core.gains import DEFAULT_K0, DEFAULT_K1
from biped_core.layout import NQ

REPO = Path(__file__).resolve().parents[2]
DEFAULT_XI = REPO / "ros2_ws" / "config" / "tuned.xi.npy"
DEFAULT_JSON = REPO / "ros2_ws" / "out" / "basin_walks.json"
TOOL = "bmi_tuner.basin"
#: Reading (a), every component alone at +-amp; reading (b), all nine at -amp.
READINGS = ("single", "all")
#: deg/s; the bounds bmi-tune searches (the initial gains' basin is far smaller) and its resolution.
DEFAULT_HI = 8.0
DEFAULT_HI_INITIAL = 2.0
DEFAULT_RESOLUTION = 0.125


class BasinError(ValueError):
    """A bisection that cannot run (bounds, reading, components); the message says which option to fix."""


@dataclass(frozen=True)
class BasinSpec:
    """One bisection: gain set ``gains``, ``reading`` in :data:`READINGS`, on [lo, hi] deg/s to ``resolution`` deg/s."""

    gains: str
    reading: str
    hi: float = DEFAULT_HI
    lo: float = 0.0
    resolution: float = DEFAULT_RESOLUTION

    def __post_init__(self) -> None:
        if self.reading not in READINGS:
            raise BasinError(f"reading must be one of {READINGS}, got {self.reading!r}")
        if not (math.isfinite(self.lo) and math.isfinite(self.hi) and 0.0 <= self.lo < self.hi):
            raise BasinError(f"basin bounds need 0 <= lo < hi (deg/s), got lo {self.lo}, hi {self.hi}")
        if not (math.isfinite(self.resolution) and self.resolution > 0):
            raise BasinError(f"--resolution must be > 0 deg/s, got {self.resolution}")

    @property
    def name(self) -> str:
        return f"{self.gains} {self.reading}"

    def max_probes(self) -> int:
        """Probes at most: hi, then one per halving of [lo, hi] until it is no wider than ``resolution``."""
        return 1 + max(0, math.ceil(math.log2((self.hi - self.lo) / self.resolution)))


@dataclass
class Bisection:
    """:func:`biped_core.verification.basin`'s bisection as a state machine: :attr:`amplitude` is the probe to
    decide next (None when done), :meth:`tell` its outcome; :attr:`result` the basin once done."""

    spec: BasinSpec
    a: float = field(init=False)
    b: float = field(init=False)
    amplitude: float | None = field(init=False)
    result: float | None = field(init=False, default=None)
    probes: list = field(init=False, default_factory=list)  # [(amplitude, converged), ...] in order

    def __post_init__(self) -> None:
        self.a, self.b = self.spec.lo, self.spec.hi
        self.amplitude = self.spec.hi

    @property
    def done(self) -> bool:
        return self.amplitude is None

    def tell(self, good: bool) -> None:
        """The current probe converged (``good``) or not; choose the next one."""
        amp = self.amplitude
        if amp is None:
            raise BasinError(f"bisection {self.spec.name} is already done")
        self.probes.append((amp, bool(good)))
        if len(self.probes) == 1 and good:  # the whole interval converges
            self.result, self.amplitude = self.spec.hi, None
            return
        if len(self.probes) > 1:
            if good:
                self.a = amp
            else:
                self.b = amp
        if self.b - self.a > self.spec.resolution:
            self.amplitude = 0.5 * (self.a + self.b)
        else:
            self.result, self.amplitude = self.a, None

    def probes_left(self) -> int:
        """Probes still to decide, at most (the current one included)."""
        if self.done:
            return 0
        if not self.probes:
            return self.spec.max_probes()
        return max(1, math.ceil(math.log2((self.b - self.a) / self.spec.resolution)))  # each probe halves [a, b]


def probe_walks(reading: str, amplitude: float, components: Sequence[int]) -> list[tuple[int | None, float]]:
    """The walks ``(component or None, amplitude_deg_s)`` of one probe, in the order of ``verification.SINGLE_JOBS``."""
    if reading == "single":
        return [(c, a) for c in components for a in (-amplitude, amplitude)]
    return [(None, -amplitude)]


def walk_key(gains: str, component: int | None, amplitude: float) -> str:
    """A walk's identity: gain set, component (None: all nine), signed amplitude."""
    return job_key((gains, component, float(amplitude)))


def result_key(r: dict) -> str:
    return walk_key(r["gains"], r["component"], r["amplitude_deg_s"])


# --- the job (runs in a worker process) -------------------------------------------------------------------

_W: dict = {}


def init_worker(subject_path: str | None, gait_path: str | None, xis: dict, k0: float, k1: float,
                impact_correction: float = 0.0, period: float = 0.0, n_steps: int = 50,
                feedback_torque_limit: float = 0.0) -> None:
    """Once per worker process: the model, the gait and a controller per gain set (``xis``: label -> list of xi);
    for the sampled loop (``period`` > 0) also each set's floor (:func:`biped_core.verification.sampled_floor`)."""
    from biped_core.closed_loop import decentralized_controller
    from biped_core.gait import Gait
    from biped_core.model import build_model
    from biped_core.subject import subject_or_default

    _W["model"] = model = build_model(subject_or_default(subject_path))
    _W["gait"] = gait = Gait.load(gait_path)
    _W["xi"] = {label: np.asarray(x, dtype=float) for label, x in xis.items()}
    _W["controllers"] = {label: decentralized_controller(model, gait, xi=x, k0=k0, k1=k1, impact_correction=impact_correction,
                                                         feedback_torque_limit=feedback_torque_limit)
                         for label, x in _W["xi"].items()}
    _W["k"] = (k0, k1)
    _W["period"] = float(period)
    if period:
        from biped_core.verification import sampled_floor

        _W["floor"] = {label: sampled_floor(model, gait, c, n_steps, period) for label, c in _W["controllers"].items()}


def run_walk(job: tuple) -> dict:
    """One walk ``(gains, component, amplitude_deg_s, n_steps)``, stopping once converged: its result dict."""
    from biped_core.verification import walk

    gains, component, amplitude, n_steps = job
    k0, k1 = _W["k"]
    t0 = time.perf_counter()
    period = _W.get("period", 0.0)
    w = walk(_W["model"], _W["gait"], _W["xi"][gains], component, amplitude, n_steps=n_steps, k0=k0, k1=k1,
             stop_when_converged=True, controller=_W["controllers"][gains], period=period,
             floor=_W["floor"][gains] if period else None)
    return {"gains": gains, **w.as_dict(), "wall_s": time.perf_counter() - t0}


# --- the campaign ---------------------------------------------------------------------------------------------


def settings_of(xis: dict, *, n_steps: int, gait_path, subject_path, k0: float, k1: float, impact_correction: float = 0.0,
                period: float = 0.0, feedback_torque_limit: float = 0.0) -> dict:
    """What makes a walk the same walk (a resumed file must match): steps, gait and subject, gains, k0, k1
    (and the impact correction, the sampled loop's period and the feedback torque limit when on: earlier files
    keep their settings)."""
    from biped_core.gait import default_gait_path

    gait = Path(gait_path) if gait_path is not None else default_gait_path()
    return {
        "steps": int(n_steps),
        "gait_sha256": hashlib.sha256(gait.read_bytes()).hexdigest(),
        "subject_sha256": hashlib.sha256(Path(subject_path).read_bytes()).hexdigest() if subject_path else None,
        "gains_sha256": {label: hashlib.sha256(np.asarray(x, dtype=np.float64).tobytes()).hexdigest() for label, x in sorted(xis.items())},
        "k0": float(k0),
        "k1": float(k1),
        **({"impact_correction": float(impact_correction)} if impact_correction else {}),
        **({"period_s": float(period)} if period else {}),
        **({"feedback_torque_limit": float(feedback_torque_limit)} if feedback_torque_limit else {}),
    }


def run_basins(
    specs: Sequence[BasinSpec],
    xis: dict,
    results: ResultsFile,
    *,
    components: Sequence[int] = tuple(range(NQ)),
    n_steps: int = 50,
    gait_path=None,
    subject_path=None,
    k0: float = DEFAULT_K0,
    k1: float = DEFAULT_K1,
    impact_correction: float = 0.0,
    period: float = 0.0,
    feedback_torque_limit: float = 0.0,
    executor: str = "process",
    workers: int = 2,
    scheduler: str | None = None,
    progress: Callable[[str], None] | None = print,
    job: Callable[[tuple], dict] | None = None,
    initializer: Callable | None = None,
    provenance: dict | None = None,
) -> dict[str, float]:
    """Run the bisections ``specs`` together, every walk a job; returns ``{spec.name: basin in deg/s}``.

    Parameters
    ----------
    specs : sequence of BasinSpec
    xis : dict
        ``{gain set label: xi, shape (n_params,)}``; every ``spec.gains`` must be a key.
    results : ResultsFile
        Where each finished walk goes (and, resumed, the walks already done).
    components : sequence of int
        Velocity components of reading (a) (indices into dq, 0..8).
    n_steps : int
        Steps per walk (a walk stops early once converged).
    gait_path, subject_path : path or None
        Gait .npz and subject YAML (None: the shipped ones).
    k0, k1 : float
        Output gains, 1/s^2 and 1/s.
    impact_correction : float
        ``LocalGains.impact_correction`` of the walks' controllers (0: the paper's law).
    period : float
        s. 0: continuous control; > 0: the sampled loop at this period.
    feedback_torque_limit : float
        N m. Both controllers clip each joint's feedback torque at +-this (0: off;
        :class:`biped_core.controllers.OutputZeroingController`).
    executor, workers, scheduler :
        :class:`biped_core.campaign.JobRunner`.
    progress : callable or None
        Called with one line per finished walk and per decided probe.
    job, initializer : callables, optional
        The walk job and its per-process initializer (default :func:`run_walk`, :func:`init_worker`; the
        tests put a synthetic walk here). ``job((gains, component, amplitude, n_steps))`` returns a dict
        with at least ``gains, component, amplitude_deg_s, converged, label, status, steps, wall_s``.
    provenance : dict, optional
        Extra ``meta`` of the finished file (e.g. ``{"command": ...}``); the commit, host and cores are
        always recorded.

    Raises
    ------
    BasinError
        For an unknown gain set or a component outside 0..8.
    CampaignError
        For bad executor options.
    """
    say = progress or (lambda line: None)
    comps = [int(c) for c in components]
    if not comps or any(not 0 <= c < NQ for c in comps) or len(set(comps)) != len(comps):
        raise BasinError(f"--components must be distinct indices 0..{NQ - 1}, got {list(components)}")
    for s in specs:
        if s.gains not in xis:
            raise BasinError(f"bisection {s.name}: no gains {s.gains!r} (have {sorted(xis)})")
    if len({s.name for s in specs}) != len(specs):
        raise BasinError(f"two bisections of the same gains and reading: {[s.name for s in specs]}")
    bis = [Bisection(s) for s in specs]
    reused = len(results.results)
    t0 = time.perf_counter()
    ran = 0
    inflight: dict[str, object] = {}  # walk key -> runner handle

    def current(b: Bisection) -> list[tuple[str, tuple]]:
        return [(walk_key(b.spec.gains, c, a), (b.spec.gains, c, a, n_steps)) for c, a in probe_walks(b.spec.reading, b.amplitude, comps)]

    def walks_left() -> int:  # upper bound: remaining probes times walks per probe, less the current probe's known walks
        n = 0
        for b in bis:
            if not b.done:
                per = len(probe_walks(b.spec.reading, 1.0, comps))
                n += b.probes_left() * per - sum(1 for k, _ in current(b) if k in results or k in inflight)
        return n + len(inflight)

    initargs = (None if subject_path is None else str(subject_path), None if gait_path is None else str(gait_path),
                {label: [float(v) for v in np.asarray(x, dtype=float)] for label, x in xis.items()}, float(k0), float(k1),
                float(impact_correction), float(period), int(n_steps), float(feedback_torque_limit))  # init_worker's arguments
    if job is None:
        job, initializer = run_walk, init_worker
    runner = JobRunner(job, executor=executor, workers=workers, scheduler=scheduler, initializer=initializer,
                       initargs=initargs if initializer is not None else ())
    started = False
    try:
        while True:
            moved = True
            while moved:  # decide every probe the known walks decide, submit the walks of the undecided ones
                moved = False
                for b in bis:
                    if b.done:
                        continue
                    walks = current(b)
                    known = [results.results[k] for k, _ in walks if k in results]
                    failed = [r for r in known if not r["converged"]]
                    if failed or len(known) == len(walks):
                        good = not failed
                        say(f"[basin {b.spec.name}] {b.amplitude:.3f} deg/s: "
                            + ("converges" if good else f"fails ({', '.join(r['label'] for r in failed[:3])}{'...' if len(failed) > 3 else ''})"))
                        b.tell(good)
                        moved = True
                        continue
                    todo = [(k, w) for k, w in walks if k not in results and k not in inflight]
                    if todo and not started:
                        runner.__enter__()
                        started = True
                    for k, w in todo:
                        inflight[k] = runner.submit(w)
            if all(b.done for b in bis):
                break
            needed = {k for b in bis if not b.done for k, _ in current(b)}
            for k in [k for k in inflight if k not in needed]:  # walks of decided probes: drop those not started
                if runner.cancel(inflight[k]):
                    del inflight[k]
            done, r = runner.next_done()
            inflight.pop(walk_key(done[0], done[1], done[2]), None)
            results.add(r)
            ran += 1
            el = time.perf_counter() - t0
            say(f"  [{ran} walks, {el:6.0f} s, {format_eta(ran, ran + walks_left(), el)} at most] {r['gains']} {r['label']}: "
                f"{r['status']}, {r['steps']} steps, {'converged' if r['converged'] else 'NOT converged'} ({r['wall_s']:.0f} s)")
        while started and len(runner):  # walks of decided probes already running: keep them (a later run may use them)
            _, r = runner.next_done()
            results.add(r)
            ran += 1
    finally:
        if started:
            runner.__exit__(None, None, None)
    out = {b.spec.name: float(b.result) for b in bis}
    import os
    import platform

    from biped_core.provenance import git_commit

    where = {"git_commit": git_commit() or "unknown", "host": platform.node(), "cpus": os.cpu_count(), **(provenance or {})}
    results.write({"complete": True, "walks_run": ran, "walks_reused": reused, "wall_s": time.perf_counter() - t0, **where},
                  {"walks": list(results.results.values()),
                   "basins": [{"gains": b.spec.gains, "reading": b.spec.reading, "lo": b.spec.lo, "hi": b.spec.hi,
                               "resolution": b.spec.resolution, "basin_deg_s": b.result,
                               "probes": [{"amplitude_deg_s": a, "converges": g} for a, g in b.probes]} for b in bis]})
    return out


def gains_from_file(path: Path) -> tuple[str, np.ndarray, float, float, float]:
    """``(label, xi, k0, k1, impact_correction)`` of a gains parameter YAML; raises BasinError naming what is wrong
    (a missing file, or two subsystems with different k0, k1 or impact_correction, which one bisection cannot walk)."""
    from biped_core.errors import ParameterError
    from biped_core.gains import xi_from_gains
    from biped_core.gains_io import load_gains_yaml

    try:
        human, prosthesis = load_gains_yaml(path)
    except (OSError, ParameterError) as err:
        raise BasinError(f"--gains {str(path)!r}: {err}") from None
    for name in ("k0", "k1", "impact_correction"):
        if getattr(human, name) != getattr(prosthesis, name):
            raise BasinError(f"--gains {str(path)!r}: the two controllers differ in {name} ({getattr(human, name)} / "
                             f"{getattr(prosthesis, name)}); the basin walks take one value")
    return Path(path).stem, np.asarray(xi_from_gains(human, prosthesis), dtype=float), human.k0, human.k1, human.impact_correction


def parse_components(text: str) -> list[int]:
    """``"0,1,8"`` -> [0, 1, 8]."""
    try:
        return [int(c) for c in text.split(",") if c.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"--components takes comma-separated indices 0..{NQ - 1}, got {text!r}") from None


def main(argv: Sequence[str] | None = None) -> int:
    """Run the basin bisections of saved gains; exit status 0, or 2 for bad options or a file that cannot be resumed."""
    from biped_core.cli_text import plain

    ap = argparse.ArgumentParser(prog="python -m bmi_tuner.basin", description=plain(__doc__.split("\n")[0]))
    src = ap.add_mutually_exclusive_group()
    src.add_argument("--xi", type=Path, default=DEFAULT_XI, help="tuned gains as a .xi.npy parameter vector (ros2_ws/config/tuned.xi.npy), labelled 'tuned'")
    src.add_argument("--gains", type=Path, default=None, metavar="FILE",
                     help="the gains as a parameter YAML instead (e.g. ros2_ws/config/robust.yaml): its xi, k0, k1 and "
                          "impact_correction, labelled by the file's stem")
    ap.add_argument("--initial", action="store_true", help="also bisect the initial gains (label 'initial', bounds [lo, --hi-initial])")
    ap.add_argument("--readings", nargs="+", choices=READINGS, default=list(READINGS),
                    help="single: reading (a), each component alone at +-amp; all: reading (b), the nine at -amp (both)")
    ap.add_argument("--components", type=parse_components, default=list(range(NQ)), help="velocity components of reading (a), e.g. 0,1 (all 9)")
    ap.add_argument("--hi", type=float, default=DEFAULT_HI, help=f"upper bound of the tuned gains' bisection, deg/s ({DEFAULT_HI:g})")
    ap.add_argument("--hi-initial", type=float, default=DEFAULT_HI_INITIAL, help=f"upper bound for the initial gains, deg/s ({DEFAULT_HI_INITIAL:g})")
    ap.add_argument("--lo", type=float, default=0.0, help="lower bound, deg/s (0)")
    ap.add_argument("--resolution", type=float, default=DEFAULT_RESOLUTION, help=f"bisection resolution, deg/s ({DEFAULT_RESOLUTION:g})")
    ap.add_argument("--steps", type=int, default=50, help="steps per walk; a walk stops once converged (50)")
    ap.add_argument("--period", type=float, default=0.0, metavar="S",
                    help="walk the sampled loop of the ROS graph at this control period, s (e.g. 0.001; default 0: "
                         "continuous control). A sampled walk converges when it ends below "
                         "verification.SAMPLED_FLOOR_FACTOR times the floor of its unperturbed walk")
    ap.add_argument("--feedback-torque-limit", type=float, default=0.0, metavar="N_M",
                    help="both controllers clip each joint's feedback torque at +-N_M N m (0, default: the paper's law)")
    ap.add_argument("--k0", type=float, default=DEFAULT_K0, help=f"proportional output gain, 1/s^2 ({DEFAULT_K0:g})")
    ap.add_argument("--k1", type=float, default=DEFAULT_K1, help=f"derivative output gain, 1/s ({DEFAULT_K1:g})")
    ap.add_argument("--gait", type=Path, default=None, help="gait .npz (default: the shipped one)")
    ap.add_argument("--subject", type=Path, default=None, help="subject/device YAML (default: the shipped subject)")
    ap.add_argument("--json", type=Path, default=DEFAULT_JSON, metavar="PATH",
                    help="results file: every walk as it finishes, then the basins (ros2_ws/out/basin_walks.json)")
    add_arguments(ap, default_workers=2)
    args = ap.parse_args(argv)
    try:
        if args.steps < 1:
            raise BasinError(f"--steps must be >= 1, got {args.steps}")
        beta = 0.0
        if args.gains is not None:
            label, xi, args.k0, args.k1, beta = gains_from_file(args.gains)
            xis = {label: xi}
        elif not args.xi.is_file():
            raise BasinError(f"--xi {str(args.xi)!r} is not a file (bmi-tune writes ros2_ws/config/tuned.xi.npy)")
        else:
            label, xis = "tuned", {"tuned": np.load(args.xi)}
        if args.initial:
            from biped_core.gains import initial_gains, xi_from_gains

            xis["initial"] = xi_from_gains(*initial_gains(k0=args.k0, k1=args.k1))
        specs = [BasinSpec(name, r, hi=args.hi if name == label else args.hi_initial, lo=args.lo, resolution=args.resolution)
                 for name in xis for r in args.readings]
        if not (args.period == 0 or 0 < args.period <= 0.02):
            raise BasinError(f"--period must be 0 (continuous) or in (0, 0.02] s, got {args.period}")
        from biped_core.controllers import check_feedback_torque_limit

        try:
            check_feedback_torque_limit(args.feedback_torque_limit)
        except ValueError as exc:
            raise BasinError(f"--feedback-torque-limit: {exc}") from None
        settings = settings_of(xis, n_steps=args.steps, gait_path=args.gait, subject_path=args.subject, k0=args.k0, k1=args.k1,
                               impact_correction=beta, period=args.period, feedback_torque_limit=args.feedback_torque_limit)
        results = ResultsFile(args.json, TOOL, settings, result_key, resume=args.resume)
        print(f"basin: {len(specs)} bisection(s) ({', '.join(s.name for s in specs)}), {len(results.results)} walks already in "
              f"{args.json}", flush=True)
        basins = run_basins(specs, xis, results, components=args.components, n_steps=args.steps, gait_path=args.gait,
                            subject_path=args.subject, k0=args.k0, k1=args.k1, impact_correction=beta, period=args.period,
                            feedback_torque_limit=args.feedback_torque_limit, executor=args.executor, workers=args.workers,
                            provenance={"command": " ".join(["python", "-m", TOOL, *(sys.argv[1:] if argv is None else argv)])},
                            scheduler=args.scheduler, progress=lambda line: print(line, flush=True))
    except (BasinError, CampaignError, OSError) as exc:
        print(f"basin: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 2
    for name, v in basins.items():
        print(f"basin {name}: {v:.3f} deg/s", flush=True)
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
