"""The run summary: written by the simulator node as JSON, read and printed by the launcher.

Floats are written with Python's shortest round-trip repr, so the post-impact states read back from the
file are bit-identical to the simulator's (tests compare them to an offline run to 1e-9).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field

import numpy as np

from biped_core.layout import COORDINATE_NAMES, NQ, Stance, mirror_x

#: Run statuses.
COMPLETED = "completed"
FELL = "fell"
TIMEOUT = "timeout"
INTERRUPTED = "interrupted"
STATUSES = (COMPLETED, FELL, TIMEOUT, INTERRUPTED)


def deviation_from(x_ref, stance_ref: Stance, x, stance: Stance) -> float:
    """2-norm distance of ``x`` from ``x_ref``, with ``x`` mirrored first when the stances differ.

    A post-impact state of left stance is compared, through the sagittal mirror, with a right-stance
    reference (the gait is mirror-symmetric), so the number is the distance from the reference orbit
    point whatever the stance.
    """
    x = np.asarray(x, dtype=float)
    if Stance(stance) is not Stance(stance_ref):
        x = mirror_x(x)
    return float(np.linalg.norm(x - np.asarray(x_ref, dtype=float)))


def describe_perturbation(deg_s) -> str:
    """``'-2 deg/s on d torso_roll (one velocity component: reading (a) of the paper's test)'`` for a 9-vector."""
    v = np.asarray(deg_s, dtype=float).ravel()
    nz = np.flatnonzero(v)
    if v.size == 0 or nz.size == 0:
        return "none"
    if nz.size == 1:
        return f"{v[nz[0]]:+g} deg/s on d {COORDINATE_NAMES[nz[0]]} (one velocity component: reading (a) of the paper's test)"
    if nz.size == v.size and np.all(v == v[0]):
        return f"{v[0]:+g} deg/s on all nine velocity components (reading (b) of the paper's test)"
    return "deg/s " + ", ".join(f"d {COORDINATE_NAMES[i]} {v[i]:+g}" for i in nz)


#: ``format`` prints every impact's x+ up to this many impacts, else the first and last few.
IMPACTS_SHOWN = 6


@dataclass
class RunSummary:
    """What a simulator run did.

    Attributes
    ----------
    status : str
        One of :data:`STATUSES`.
    reason : str
        Why it stopped (empty when completed).
    mode : str
        ``"lockstep"`` or ``"realtime"``.
    steps_requested, steps_walked, ticks : int
    sim_time, wall_time : float
        s (wall time of the tick loop, discovery excluded).
    control_period : float
        s.
    real_time_factor : float or None
        Realtime mode: sim seconds per wall second the loop was paced at (None in lockstep).
    initial_state : list of float
        (18,) unperturbed initial state (the deviation reference).
    initial_stance : str
    perturbation_deg_s : list of float
        (9,) deg/s added to the rates of ``initial_state`` at the start (empty: none recorded).
    impacts : list of dict
        Per impact: ``index``, ``stance`` (of the step that ended), ``t_impact`` (s), ``x_plus`` (18 floats).
    final_deviation : float or None
        :func:`deviation_from` of the last post-impact state from ``initial_state`` (None without impacts).
    tick_compute : dict
        Percentiles (s) of the simulator's own work per tick (measure, publish, integrate).
    command_age_ms : dict
        Realtime mode: ``{subsystem: percentiles of (tick time - command stamp), ms}``.
    ticks_without_command : dict
        Realtime mode: ``{subsystem: ticks held at zero torque because no command had arrived yet}``.
    late_ticks : int
        Realtime mode: ticks started more than one (wall) period after their deadline.
    domain_id : str
    published : dict
        ``{topic: messages the simulator published}`` (compared with a bag's counts).
    intrusions : dict
        ``{command topic: {"pinned": [nodes], "foreign_publishers": {node: gid}, "dropped": {node: messages}}}``
        for each command topic another publisher appeared on (:mod:`biped_core.pinning`); empty: none.
    cpu_per_tick_ms : float or None
        CPU time of the simulator process (all its threads: the DDS ones too) over the ticks, per tick,
        ms: the work per tick whatever the machine's load (the wall figures include waiting for a core).
    """

    status: str
    reason: str = ""
    mode: str = "lockstep"
    steps_requested: int = 0
    steps_walked: int = 0
    ticks: int = 0
    sim_time: float = 0.0
    wall_time: float = 0.0
    control_period: float = 1e-3
    real_time_factor: float | None = None
    initial_state: list = field(default_factory=list)
    initial_stance: str = "right"
    perturbation_deg_s: list = field(default_factory=list)
    impacts: list = field(default_factory=list)
    final_deviation: float | None = None
    tick_compute: dict = field(default_factory=dict)
    command_age_ms: dict = field(default_factory=dict)
    ticks_without_command: dict = field(default_factory=dict)
    late_ticks: int = 0
    domain_id: str = ""
    published: dict = field(default_factory=dict)
    intrusions: dict = field(default_factory=dict)
    cpu_per_tick_ms: float | None = None

    @property
    def wall_per_sim(self) -> float:
        """Wall seconds per simulated second (inf when no time was simulated)."""
        return self.wall_time / self.sim_time if self.sim_time > 0 else float("inf")

    @property
    def deviations(self) -> list[float]:
        """:func:`deviation_from` ``initial_state`` of the post-impact state of every impact (the deviation
        after each step)."""
        if not self.initial_state:
            return []
        stance0 = Stance[self.initial_stance.upper()]
        return [
            deviation_from(self.initial_state, stance0, imp["x_plus"], Stance[imp["stance"].upper()].other)
            for imp in self.impacts
        ]

    @property
    def start_state(self) -> np.ndarray:
        """(18,) the state the run started from: ``initial_state`` with ``perturbation_deg_s`` (deg/s)
        added to its rates."""
        x = np.array(self.initial_state, dtype=float)
        if self.perturbation_deg_s:
            x[NQ:] += np.deg2rad(np.asarray(self.perturbation_deg_s, dtype=float))
        return x

    @property
    def impact_states(self) -> np.ndarray:
        """(n_impacts, 18) post-impact states."""
        return np.array([imp["x_plus"] for imp in self.impacts], dtype=float).reshape(-1, 18)

    def to_json(self) -> str:
        return json.dumps(asdict(self), indent=1)

    @classmethod
    def from_json(cls, text: str) -> "RunSummary":
        return cls(**json.loads(text))

    def write(self, path: str) -> None:
        with open(path, "w") as fh:
            fh.write(self.to_json())

    @classmethod
    def read(cls, path: str) -> "RunSummary":
        with open(path) as fh:
            return cls.from_json(fh.read())

    def format(self) -> str:
        """A few human-readable lines."""
        lines = [
            f"run {self.status}{': ' + self.reason if self.reason else ''}",
            f"  steps walked: {self.steps_walked} of {self.steps_requested} "
            f"({self.ticks} ticks, {self.sim_time:.3f} s simulated in {self.wall_time:.2f} s wall, "
            f"{self.wall_per_sim:.2f} wall s per sim s, {self.mode}"
            + (f" paced at {self.real_time_factor:g} sim s per wall s" if self.real_time_factor not in (None, 1.0) else "")
            + ")",
        ]
        if self.perturbation_deg_s:
            lines.append(f"  initial perturbation: {describe_perturbation(self.perturbation_deg_s)}")
        dev = self.deviations
        if dev:
            lines.append("  deviation from the initial state after each step (2-norm, mirrored):")
            for k in range(0, len(dev), 10):
                lines.append("    " + "  ".join(f"{i + 1:>2}: {d:.2e}" for i, d in enumerate(dev[k : k + 10], start=k)))
        if self.final_deviation is not None:
            lines.append(f"  final deviation from the initial state: {self.final_deviation:.3g} (2-norm, mirrored)")
        n = len(self.impacts)
        shown = range(n) if n <= IMPACTS_SHOWN else [*range(IMPACTS_SHOWN // 2), *range(n - IMPACTS_SHOWN // 2, n)]
        for j, i in enumerate(shown):
            if j and i != shown[j - 1] + 1:
                lines.append(f"  ... ({i - shown[j - 1] - 1} more impacts in the summary JSON)")
            imp = self.impacts[i]
            x = ", ".join(f"{v:+.4f}" for v in imp["x_plus"])
            lines.append(f"  impact {imp['index']} at t = {imp['t_impact']:.4f} s ({imp['stance']} stance ended): x+ = [{x}]")
        for sub, stats in self.command_age_ms.items():
            if stats.get("n"):
                lines.append(
                    f"  {sub} command age: p50 {stats['p50']:.2f} / p90 {stats['p90']:.2f} / "
                    f"p99 {stats['p99']:.2f} / max {stats['max']:.2f} ms; "
                    f"{self.ticks_without_command.get(sub, 0)} ticks without a command"
                )
        if self.mode == "realtime":
            lines.append(f"  late ticks (> 1 period behind): {self.late_ticks}")
        for topic, what in self.intrusions.items():
            dropped = ", ".join(f"{n} from {who}" for who, n in what["dropped"].items()) or "none"
            lines.append(f"  INTRUSION on {topic}: foreign publishers {', '.join(what['foreign_publishers']) or 'none seen in the graph'}; "
                         f"messages dropped: {dropped}; accepted only {', '.join(what['pinned']) or 'nobody'}")  # fmt: skip
        return "\n".join(lines)
