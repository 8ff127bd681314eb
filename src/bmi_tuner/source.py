"""Where the tuner node's gains come from: a cached ``bmi-tune`` result, or a tuning run now (ROS-free).

:func:`load_cached` reads a parameter YAML written by ``bmi-tune`` (default :data:`DEFAULT_TUNED_FILE`,
``ros2_ws/config/tuned.yaml``); :func:`tune_now` runs the paper's iterative BMI
(:func:`bmi_tuner.biped.tune_biped`) from xi0 and, optionally, the transient refinement
(:func:`bmi_tuner.biped.refine_biped`, an extension beyond the paper), as ``bmi-tune`` does. Both return
a :class:`TunedGains`; the node (:mod:`bmi_tuner_node.node`) only pushes it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

from biped_core.gains import DEFAULT_K0, DEFAULT_K1, LocalGains

REPO = Path(__file__).resolve().parents[2]
#: The cached result of ``bmi-tune`` (paper BMI + transient refinement).
DEFAULT_TUNED_FILE = REPO / "ros2_ws" / "config" / "tuned.yaml"
#: Sources of :func:`tuned_gains`.
SOURCES = ("cache", "tune")


class TuningFailed(RuntimeError):
    """The BMI did not reach its target: there is nothing to push."""


@dataclass(frozen=True)
class TunedGains:
    """A gain set for both controllers and where it came from.

    Attributes
    ----------
    human, prosthesis : LocalGains
    source : str
        ``"cache"`` or ``"tune"``.
    description : str
        One line for the log: the file (and its header comment), or the BMI's outcome.
    rho : float or None
        Spectral radius of the two-step Poincaré map with these gains, when known (tuning run).
    seconds : float
        Wall time spent getting them.
    """

    human: LocalGains
    prosthesis: LocalGains
    source: str
    description: str
    rho: float | None = None
    seconds: float = 0.0

    def for_node(self, subsystem_name: str) -> LocalGains:
        return self.human if subsystem_name == "human" else self.prosthesis


def load_cached(path: str | Path | None = None) -> TunedGains:
    """The gains of a ``bmi-tune`` parameter YAML (default :data:`DEFAULT_TUNED_FILE`).

    Raises
    ------
    biped_core.errors.ParameterError
        Naming the file and the problem (missing, not YAML, a section or gain missing or invalid).
    """
    from biped_core.gains_io import load_gains_yaml

    t0 = time.perf_counter()
    path = Path(path) if path else DEFAULT_TUNED_FILE
    human, prosthesis = load_gains_yaml(path)
    header = [line.lstrip("# ").strip() for line in path.read_text().splitlines() if line.startswith("#")]
    about = f" ({' '.join(h for h in header if h)})" if header else ""
    return TunedGains(human, prosthesis, "cache", f"{path}{about}", None, time.perf_counter() - t0)


def tune_now(
    gait_file: str | Path | None = None,
    *,
    subject_file: str | Path | None = None,
    k0: float = DEFAULT_K0,
    k1: float = DEFAULT_K1,
    max_iter: int | None = None,
    target: float = 0.5,
    refine: bool = True,
    refine_time: float = 400.0,
    progress=None,
) -> TunedGains:
    """Run the paper's iterative BMI from xi0 on the gait (then, with ``refine``, the transient refinement).

    Takes minutes (orbit linearization, then one SDP sequence per BMI iteration); ``progress(line)``
    gets one line per iteration.

    Raises
    ------
    TuningFailed
        If the BMI stops without reaching ``target``.
    biped_core.errors.GaitFileError
        If the gait file does not load.
    biped_core.subject.SubjectMismatchError
        If the gait was designed for another subject than ``subject_file`` (default: today's subject).
    """
    from biped_core.gait import Gait
    from biped_core.gains import gains_from_xi
    from biped_core.model import build_model
    from biped_core.poincare import jacobian, linearize_orbit

    from .algorithm import format_record
    from .biped import DEFAULT_MAX_ITER, refine_biped, tune_biped

    t0 = time.perf_counter()
    say = progress or (lambda _line: None)
    from biped_core.subject import check_subject_match, subject_or_default

    gait = Gait.load(gait_file or None)
    subject = subject_or_default(subject_file or None)
    check_subject_match(gait.subject, subject, what="the tuner's subject_file")
    lin = linearize_orbit(build_model(subject), gait)
    say(f"orbit linearization: {lin.build_s:.1f} s")
    tuning = tune_biped(lin, k0=k0, k1=k1, max_iter=DEFAULT_MAX_ITER if max_iter is None else max_iter, target=target, progress=lambda r: say(format_record(r)))
    res = tuning.result
    if res.status != "converged":
        raise TuningFailed(f"the BMI did not reach rho < {target:g}: {res.status}: {res.message}")
    xi, what = tuning.xi, f"paper BMI: rho {tuning.rho_initial:.4f} -> {tuning.rho_final:.4f} in {res.iterations} iterations"
    rho = tuning.rho_final
    if refine:
        ref = refine_biped(lin, tuning.xi, k0=k0, k1=k1, time_limit=refine_time, progress=say)
        if ref.spectral_radius < rho:
            xi, rho = ref.xi, float(jacobian(lin, ref.xi, k0=k0, k1=k1).spectral_radius)
            what += f", transient refinement -> {rho:.4f}"
    human, prosthesis = gains_from_xi(xi, k0=k0, k1=k1)
    return TunedGains(human, prosthesis, "tune", what, float(rho), time.perf_counter() - t0)
