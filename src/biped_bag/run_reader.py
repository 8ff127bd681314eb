"""Read a recorded walking run from a bag into tick-aligned arrays (pure Python: no rclpy needed).

:func:`read_run` opens a bag (:func:`biped_bag.bag.open_bag`) and collects the ``sensor_msgs/JointState``
topics of the node graph that the analysis and the animation use -- ``/biped/state`` (ground truth),
``/gait/phase``, ``/human/effort_command``, ``/prosthesis/effort_command`` (names from
:mod:`biped_ros.topics`) -- plus the parameter history. :meth:`RecordedRun.ticks` aligns them on the
ground-truth stamps (sim time): t, x, stance (from ``/gait/phase``, the state's ``stance`` pseudo-joint
where a phase message is missing; its ``header.frame_id`` in bags recorded before the stance moved
into the data) and the applied torques u (NaN where a command is missing).

JointState messages are parsed straight from their CDR bytes by the project's one CDR decoder
(:func:`biped_bag.cdr.decode_joint_state`: little-endian XCDR1, what Fast DDS writes; about 3x faster
than the generic decoder, which matters for long runs: 2.4 million messages for 1000 steps); other
encodings go through ``mcap_ros2``. Both give the same numbers
(``tests/bag/test_run_tools.py``).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from biped_core.layout import HUMAN, NQ, NU, PROSTHESIS, Stance
from biped_core.visual import Trajectory, stance_foot_positions

from biped_bag.cdr import CdrError, decode_joint_state
from biped_bag.bag import Bag, ParameterChange, open_bag, parameter_history
from biped_bag.errors import BagFormatError
from biped_ros.conversions import stance_frame_id
from biped_ros.stamps import NS_PER_S
from biped_ros.topics import BIPED_STATE, COMMAND_TOPIC, GAIT_PHASE

_STANCE_OF_FRAME = {stance_frame_id(s): int(s) for s in Stance}


class RunDataError(BagFormatError):
    """A bag lacks the topics of a walking run, or one of its messages does not have the topic's layout."""


@dataclass
class JointStateSeries:
    """All messages of one ``sensor_msgs/JointState`` topic of a bag, as arrays.

    Attributes
    ----------
    topic : str
    names : tuple of str
        Joint names (of the first message; every message is checked against them).
    stamp_ns : (M,) int64 array
        ``header.stamp``, ns (sim time in this graph).
    log_ns : (M,) int64 array
        Reception time at the recorder, ns since the epoch.
    frame_id : list of str
    position, velocity, effort : (M, k) arrays
        k = 0 for a field the topic leaves empty.
    """

    topic: str
    names: tuple[str, ...]
    stamp_ns: np.ndarray
    log_ns: np.ndarray
    frame_id: list[str]
    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray

    def __len__(self) -> int:
        return int(self.stamp_ns.size)


def joint_state_tuple(msg: Any) -> tuple[int, str, list[str], np.ndarray, np.ndarray, np.ndarray]:
    """(stamp_ns, frame_id, names, position, velocity, effort) of a JointState message or of its
    :class:`biped_bag.cdr.JointStateView` (the same attributes)."""
    st = msg.header.stamp
    return (
        int(st.sec) * NS_PER_S + int(st.nanosec),
        str(msg.header.frame_id),
        list(msg.name),
        np.array(msg.position, dtype=float),
        np.array(msg.velocity, dtype=float),
        np.array(msg.effort, dtype=float),
    )


def read_joint_states(bag: Bag, topic: str) -> JointStateSeries:
    """Every message of a JointState topic of ``bag`` (see :class:`JointStateSeries`).

    Raises
    ------
    RunDataError
        If the topic is not a JointState topic, or a message has other joint names or array lengths
        than the first (the message names the topic and the message index).
    """
    info = {t.name: t for t in bag.info.topics}.get(topic)
    if info is not None and info.type != "sensor_msgs/msg/JointState":
        raise RunDataError(f"{str(bag.path)!r}: topic {topic} has type {info.type}, expected sensor_msgs/msg/JointState")
    stamps, logs, frames, rows = [], [], [], ([], [], [])
    names: tuple[str, ...] | None = None
    lengths = None
    decoder = None
    for k, (_t, log_ns, data) in enumerate(bag.messages([topic], raw=True)):
        try:
            view = decode_joint_state(data)
        except CdrError:
            if decoder is None:
                decoder = _generic_decoder(bag, topic)
            view = decoder(data)
        parsed = joint_state_tuple(view)
        stamp, frame, nm, pos, vel, eff = parsed
        if names is None:
            names, lengths = tuple(nm), (pos.size, vel.size, eff.size)
        elif tuple(nm) != names or (pos.size, vel.size, eff.size) != lengths:
            raise RunDataError(
                f"{str(bag.path)!r}: message {k} of {topic} has joint names {nm} and array lengths "
                f"{(pos.size, vel.size, eff.size)}, the first had {list(names)} and {lengths}"
            )
        stamps.append(stamp)
        logs.append(log_ns)
        frames.append(frame)
        for row, arr in zip(rows, (pos, vel, eff)):
            row.append(arr)
    n = len(stamps)
    k = lengths or (0, 0, 0)
    arrays = [np.array(row, dtype=float).reshape(n, size) for row, size in zip(rows, k)]
    return JointStateSeries(
        topic, names or (), np.array(stamps, dtype=np.int64), np.array(logs, dtype=np.int64), frames, *arrays
    )


def _generic_decoder(bag: Bag, topic: str):
    from mcap_ros2.decoder import DecoderFactory

    summary = bag.summary()
    channel = next(c for c in summary.channels.values() if c.topic == topic)
    schema = summary.schemas[channel.schema_id]
    return DecoderFactory().decoder_for(channel.message_encoding, schema)


@dataclass
class TickArrays:
    """A run on its ticks (the ground-truth stamps), see :meth:`RecordedRun.ticks`.

    Attributes
    ----------
    stamp_ns : (N,) int64 array
    t : (N,) array
        Sim time, s.
    x : (N, 18) array
    stance : (N,) int array
    u : (N, 6) array
        Torques commanded for each tick (NaN where a command is missing), layout order.
    theta : (N,) array
        Phasing variable (NaN where ``/gait/phase`` is missing), rad.
    """

    stamp_ns: np.ndarray
    t: np.ndarray
    x: np.ndarray
    stance: np.ndarray
    u: np.ndarray
    theta: np.ndarray


@dataclass
class RecordedRun:
    """The walking-run topics of one bag. Build it with :func:`read_run`.

    Attributes
    ----------
    path : Path
    state, phase : JointStateSeries
        ``/biped/state`` and ``/gait/phase`` (``phase`` may be empty).
    commands : dict
        ``{"human": JointStateSeries, "prosthesis": JointStateSeries}`` of the effort commands (may be empty).
    parameter_changes : list of ParameterChange
        :func:`biped_bag.bag.parameter_history`.
    """

    path: Path
    state: JointStateSeries
    phase: JointStateSeries
    commands: dict
    parameter_changes: list[ParameterChange] = field(default_factory=list)

    def ticks(self) -> TickArrays:
        """Every topic aligned on the ``/biped/state`` stamps (the last message wins a duplicated stamp).

        Raises
        ------
        RunDataError
            If a ``/biped/state`` message has other names or a frame_id that is not a stance.
        """
        st = self.state
        order = np.argsort(st.stamp_ns, kind="stable")
        stamps, keep = np.unique(st.stamp_ns[order][::-1], return_index=True)
        sel = order[::-1][keep]
        x = np.concatenate([st.position[sel, :NQ], st.velocity[sel, :NQ]], axis=1)
        if st.position.shape[1] == NQ + 1:  # the stance pseudo-joint (biped_ros.conversions.STATE_NAMES)
            stance = np.rint(st.position[sel, NQ]).astype(int)
            if not np.all(np.isin(stance, (0, 1))):
                raise RunDataError(f"{str(self.path)!r}: a {st.topic} message has a stance code other than 0 or 1")
        else:  # a bag recorded before the stance moved into the data: it was the header.frame_id
            try:
                stance = np.array([_STANCE_OF_FRAME[st.frame_id[i]] for i in sel], dtype=int)
            except KeyError as exc:
                raise RunDataError(
                    f"{str(self.path)!r}: a {st.topic} message has header.frame_id {exc.args[0]!r}, not one of "
                    f"{sorted(_STANCE_OF_FRAME)}"
                ) from None
        theta = np.full(stamps.size, np.nan)
        ph = self.phase
        if len(ph) and ph.position.shape[1] >= 1 and ph.effort.shape[1] >= 1:
            pos = np.searchsorted(stamps, ph.stamp_ns)
            ok = (pos < stamps.size) & (stamps[np.minimum(pos, stamps.size - 1)] == ph.stamp_ns)
            theta[pos[ok]] = ph.position[ok, 0]
            stance[pos[ok]] = np.rint(ph.effort[ok, 0]).astype(int)
        u = np.full((stamps.size, NU), np.nan)
        for sub in (HUMAN, PROSTHESIS):
            cmd = self.commands.get(sub.name)
            if cmd is None or not len(cmd):
                continue
            pos = np.searchsorted(stamps, cmd.stamp_ns)
            ok = (pos < stamps.size) & (stamps[np.minimum(pos, stamps.size - 1)] == cmd.stamp_ns)
            u[np.ix_(pos[ok], list(sub.u_idx))] = cmd.effort[ok]
        return TickArrays(stamps, stamps / NS_PER_S, x, stance, u, theta)

    def sim_time_of_log(self, log_ns: int) -> float | None:
        """Sim time (s) of the last ground-truth message the recorder had received by ``log_ns``
        (None if it came before the first one)."""
        i = int(np.searchsorted(self.state.log_ns, log_ns, side="right")) - 1
        return None if i < 0 else float(self.state.stamp_ns[i]) / NS_PER_S

    def trajectory(self, model) -> Trajectory:
        """The run as a :class:`biped_core.visual.Trajectory` (stance feet reconstructed from the states,
        :func:`biped_core.visual.stance_foot_positions`), for the animation."""
        tk = self.ticks()
        feet = stance_foot_positions(model, model.create_workspace(), tk.t, tk.x, tk.stance)
        return Trajectory(tk.t, tk.x, tk.stance, feet)


def read_run(path: str | os.PathLike[str], *, parameters: bool = True) -> RecordedRun:
    """Read the walking-run topics of a bag.

    Parameters
    ----------
    path : path
        Bag directory.
    parameters : bool
        Also read the parameter history (default).

    Raises
    ------
    biped_bag.errors.BagNotFoundError, BagIncompleteError, BagFormatError
        From :func:`biped_bag.bag.open_bag` (missing, unfinished or unreadable bag).
    RunDataError
        If the bag has no ``/biped/state`` messages, or a message has the wrong layout.
    """
    bag = open_bag(path)
    counts = {t.name: t.message_count for t in bag.info.topics}
    if not counts.get(BIPED_STATE.name):
        recorded = ", ".join(sorted(counts)) or "none"
        raise RunDataError(
            f"{str(bag.path)!r} has no {BIPED_STATE.name} messages (recorded topics: {recorded}); "
            f"record a run of the node graph (the simulator publishes {BIPED_STATE.name} every tick)"
        )
    state = read_joint_states(bag, BIPED_STATE.name)
    if len(state.names) and (state.position.shape[1], state.velocity.shape[1]) not in ((NQ + 1, NQ + 1), (NQ, NQ)):
        raise RunDataError(
            f"{str(bag.path)!r}: {BIPED_STATE.name} messages have {state.position.shape[1]} positions, expected "
            f"{NQ + 1} (the coordinates and the stance; {NQ} in older bags)"
        )
    phase = read_joint_states(bag, GAIT_PHASE.name)
    commands = {name: read_joint_states(bag, t.name) for name, t in COMMAND_TOPIC.items()}
    for name, cmd in commands.items():
        sub = HUMAN if name == HUMAN.name else PROSTHESIS
        if len(cmd) and cmd.effort.shape[1] != sub.nu:
            raise RunDataError(f"{str(bag.path)!r}: {cmd.topic} messages have {cmd.effort.shape[1]} efforts, expected {sub.nu}")
    changes = parameter_history(bag) if parameters else []
    return RecordedRun(Path(path), state, phase, commands, changes)
