"""The rosbag2 (Jazzy) bag layout, written and read without rosbag2: pure Python, it never imports rclpy
(the rclpy side of QoS profiles is :func:`biped_bag.qos.qos_from_dict`).

A bag is a directory ``NAME/`` holding ``metadata.yaml`` and one MCAP file ``NAME_0.mcap``, as
``ros2 bag record -s mcap`` writes it:

* MCAP profile ``ros2``; one schema per message type, encoding ``ros2msg``, whose data is the full
  message definition: the ``.msg`` text of the type, then for every nested type (depth first, each
  once, dependencies of one definition in sorted order) a block ::

      ================================================================================
      MSG: pkg/Type
      <text of pkg/msg/Type.msg>

* one channel per topic, message encoding ``cdr``, channel metadata ``offered_qos_profiles`` (the
  publishers' QoS as a YAML string, layout below) and ``topic_type_hash`` (``RIHS01_...``);
* ``metadata.yaml`` in rosbag2 metadata format version 9 (Jazzy)::

      rosbag2_bagfile_information:
        version: 9
        storage_identifier: mcap
        duration: {nanoseconds: N}
        starting_time: {nanoseconds_since_epoch: N}
        message_count: N
        topics_with_message_count:
          - topic_metadata:
              name: /topic
              type: pkg/msg/Type
              serialization_format: cdr
              offered_qos_profiles:        # a YAML list in version 9 (a string before)
                - history: keep_last       # rmw policy names; 'unknown' as the graph reports it
                  depth: 10
                  reliability: reliable
                  durability: volatile
                  deadline: {sec: 9223372036, nsec: 854775807}   # = infinite
                  lifespan: {sec: ..., nsec: ...}
                  liveliness: automatic
                  liveliness_lease_duration: {sec: ..., nsec: ...}
                  avoid_ros_namespace_conventions: false
              type_description_hash: RIHS01_...
            message_count: N
        compression_format: ''      # rosbag2-level (file/message) compression: none. The MCAP
        compression_mode: ''        # chunks are compressed inside the file (zstd or lz4), which
                                    # readers handle transparently, exactly like rosbag2's
                                    # mcap storage presets 'zstd_fast'/'zstd_small'.
        relative_file_paths: [NAME_0.mcap]
        files:
          - path: NAME_0.mcap
            starting_time: {nanoseconds_since_epoch: N}
            duration: {nanoseconds: N}
            message_count: N
        custom_data: ~
        ros_distro: jazzy

Message definitions are read from the ``share/<pkg>/msg/<Type>.msg`` files that the ROS wheels install
under the virtual environment (or any prefix of ``AMENT_PREFIX_PATH``); type description hashes from
the ``<Type>.json`` files generated beside them.
"""

from __future__ import annotations

import functools
import json
import os
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import yaml

from biped_bag.errors import BagFormatError, BagIncompleteError, BagNotFoundError, MessageTypeError

METADATA_FILENAME = "metadata.yaml"
METADATA_VERSION = 9  # rosbag2 metadata format of Jazzy
STORAGE_IDENTIFIER = "mcap"
SERIALIZATION_FORMAT = "cdr"
SCHEMA_ENCODING = "ros2msg"
MCAP_PROFILE = "ros2"
ROS_DISTRO = "jazzy"
DEFINITION_SEPARATOR = "=" * 80
#: Topic on which the recorder stores the parameter values of every node at the time it discovers it
#: (rcl_interfaces/msg/ParameterEvent, all values in ``new_parameters``); see :mod:`biped_bag.recorder`.
PARAMETER_SNAPSHOT_TOPIC = "/recorder/parameters"
PARAMETER_EVENT_TYPE = "rcl_interfaces/msg/ParameterEvent"

_PRIMITIVE_TYPES = frozenset(
    {
        "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
        "int32", "uint32", "int64", "uint64", "string", "wstring",
    }
)
_NAME_RE = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")
#: rmw's "infinite" duration (RMW_DURATION_INFINITE), as rosbag2 writes it.
INFINITE_NS = 2**63 - 1


# --- message type names and definitions --------------------------------------------------------------


def split_type_name(type_name: str) -> tuple[str, str, str]:
    """Split ``pkg/msg/Type`` (or ``pkg/Type``) into ``(pkg, "msg", Type)``.

    Raises
    ------
    MessageTypeError
        If the name does not have that form.
    """
    parts = type_name.split("/")
    if len(parts) == 2:
        parts = [parts[0], "msg", parts[1]]
    if len(parts) != 3 or not all(_NAME_RE.match(p) for p in parts):
        raise MessageTypeError(
            f"message type {type_name!r} is not of the form 'pkg/msg/Type' (e.g. 'sensor_msgs/msg/JointState')"
        )
    return parts[0], parts[1], parts[2]


def share_directories() -> list[Path]:
    """The ``share`` directories searched for interface files, in search order.

    ``AMENT_PREFIX_PATH`` prefixes first (a sourced ROS installation), then the Python prefix of the
    running interpreter (where the ROS wheels of ``.venv`` put ``share/<pkg>/msg``).
    """
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    prefixes += [sys.prefix, sys.base_prefix]
    out: list[Path] = []
    for p in prefixes:
        d = Path(p) / "share"
        if d.is_dir() and d not in out:
            out.append(d)
    return out


def interface_file(type_name: str, extension: str) -> Path:
    """Path of ``share/<pkg>/<ns>/<Type><extension>`` for a type.

    Raises
    ------
    MessageTypeError
        If no share directory holds the file (the message package is not installed).
    """
    pkg, ns, name = split_type_name(type_name)
    searched = share_directories()
    for share in searched:
        path = share / pkg / ns / f"{name}{extension}"
        if path.is_file():
            return path
    where = ", ".join(str(s) for s in searched) or "(none)"
    raise MessageTypeError(
        f"no {pkg}/{ns}/{name}{extension} in the share directories {where}; install the package "
        f"that provides {pkg} (e.g. the ros-jazzy-{pkg.replace('_', '-')} wheel) or add its prefix to AMENT_PREFIX_PATH"
    )


def msg_dependencies(text: str, package: str) -> list[str]:
    """Nested (non-primitive) types that a ``.msg`` text refers to, as sorted ``pkg/Type`` names.

    Parameters
    ----------
    text : str
        Content of a ``.msg`` file.
    package : str
        Package of that file: types without a package (``Foo``) resolve to ``package/Foo``.
    """
    deps: set[str] = set()
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        type_spec = line.split()[0]
        base = type_spec.split("[", 1)[0].split("<=", 1)[0]
        if base in _PRIMITIVE_TYPES:
            continue
        if "/" not in base:
            base = f"{package}/{base}"
        parts = base.split("/")
        if len(parts) == 3:  # 'pkg/msg/Type' is legal in .msg files too
            base = f"{parts[0]}/{parts[2]}"
        deps.add(base)
    return sorted(deps)


@functools.lru_cache(maxsize=None)
def _msg_text(type_name: str) -> str:
    return interface_file(type_name, ".msg").read_text(encoding="utf-8")


@functools.lru_cache(maxsize=None)
def message_definition(type_name: str) -> str:
    """Full ``ros2msg`` definition of a message type, as rosbag2 stores it in an MCAP schema.

    Parameters
    ----------
    type_name : str
        ``pkg/msg/Type``.

    Returns
    -------
    str
        The ``.msg`` text of the type followed, for each nested type reached depth first (each once),
        by ``"\\n" + "=" * 80 + "\\nMSG: pkg/Type\\n" + text``.

    Raises
    ------
    MessageTypeError
        If the ``.msg`` file of the type or of a nested type cannot be found.
    """
    seen: set[str] = set()

    def expand(name: str, depth: int) -> str:
        if depth > 64:
            raise MessageTypeError(f"message definition of {type_name!r} nests deeper than 64 levels (a cycle?)")
        pkg, _, _ = split_type_name(name)
        text = _msg_text(name)
        out = text
        for dep in msg_dependencies(text, pkg):
            if dep in seen:
                continue
            seen.add(dep)
            out += f"\n{DEFINITION_SEPARATOR}\nMSG: {dep}\n" + expand(dep, depth + 1)
        return out

    return expand(type_name, 0)


@functools.lru_cache(maxsize=None)
def type_description_hash(type_name: str) -> str:
    """The REP-2011 type hash (``RIHS01_<sha256>``) of a type, from the ``.json`` file the wheels ship.

    Returns ``""`` (what rosbag2 writes for an unknown hash) when the file is missing.
    """
    try:
        path = interface_file(type_name, ".json")
        data = json.loads(path.read_text(encoding="utf-8"))
    except (MessageTypeError, OSError, ValueError):
        return ""
    pkg, ns, name = split_type_name(type_name)
    full = f"{pkg}/{ns}/{name}"
    for entry in data.get("type_hashes", []):
        if entry.get("type_name") == full:
            return str(entry.get("hash_string", ""))
    return ""


def import_message_class(type_name: str) -> type:
    """Import the rclpy message class of ``pkg/msg/Type`` (what ``rosidl_runtime_py.get_message`` does).

    Raises
    ------
    MessageTypeError
        If the package is not importable or has no such message.
    """
    import importlib

    pkg, ns, name = split_type_name(type_name)
    try:
        module = importlib.import_module(f"{pkg}.{ns}")
    except ImportError as exc:
        raise MessageTypeError(
            f"cannot import {pkg}.{ns} for type {type_name!r} ({exc}); install the message package "
            f"(ros-jazzy-{pkg.replace('_', '-')}) into the environment that runs the recorder/player"
        ) from None
    try:
        return getattr(module, name)
    except AttributeError:
        raise MessageTypeError(f"{pkg}.{ns} has no message {name!r} (type {type_name!r})") from None


# --- QoS profiles as rosbag2 writes them ------------------------------------------------------------------


def _duration_to_dict(ns: int) -> dict[str, int]:
    ns = min(int(ns), INFINITE_NS)
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def duration_from_dict(d: Mapping[str, Any]) -> int:
    return int(d.get("sec", 0)) * 1_000_000_000 + int(d.get("nsec", 0))


def qos_to_dict(profile: Any) -> dict[str, Any]:
    """One offered QoS profile (an ``rclpy.qos.QoSProfile``) in the rosbag2 v9 layout.

    Policies are written by their rmw names (``keep_last``, ``reliable``, ``transient_local``,
    ``automatic``, ``unknown``...), durations as ``{sec, nsec}`` with infinite as
    ``{sec: 9223372036, nsec: 854775807}``.
    """
    return {
        "history": profile.history.short_key,
        "depth": int(profile.depth),
        "reliability": profile.reliability.short_key,
        "durability": profile.durability.short_key,
        "deadline": _duration_to_dict(profile.deadline.nanoseconds),
        "lifespan": _duration_to_dict(profile.lifespan.nanoseconds),
        "liveliness": profile.liveliness.short_key,
        "liveliness_lease_duration": _duration_to_dict(profile.liveliness_lease_duration.nanoseconds),
        "avoid_ros_namespace_conventions": bool(profile.avoid_ros_namespace_conventions),
    }


def qos_profiles_to_yaml(profiles: Sequence[Mapping[str, Any]]) -> str:
    """The ``offered_qos_profiles`` string of MCAP channel metadata (a YAML list of profiles)."""
    if not profiles:
        return ""
    return yaml.safe_dump([dict(p) for p in profiles], sort_keys=False, default_flow_style=False)


def qos_profiles_from_yaml(text: str | Sequence[Any] | None) -> list[dict[str, Any]]:
    """Parse ``offered_qos_profiles`` (a YAML string, a list, or empty) into a list of profile dicts."""
    if text is None or text == "":
        return []
    data = yaml.safe_load(text) if isinstance(text, str) else text
    if data is None:
        return []
    if not isinstance(data, list):
        raise BagFormatError(f"offered_qos_profiles is not a list of QoS profiles: {text!r}")
    return [dict(p) for p in data]


# --- metadata.yaml ------------------------------------------------------------------------------------------


@dataclass
class TopicInfo:
    """One topic of a bag (one MCAP channel).

    Attributes
    ----------
    name, type : str
        Topic name and ``pkg/msg/Type``.
    message_count : int
    offered_qos_profiles : list of dict
        The publishers' QoS profiles at subscription time (:func:`qos_to_dict` layout).
    type_description_hash : str
        ``RIHS01_...`` or ``""`` when unknown.
    serialization_format : str
        ``cdr``.
    """

    name: str
    type: str
    message_count: int = 0
    offered_qos_profiles: list[dict[str, Any]] = field(default_factory=list)
    type_description_hash: str = ""
    serialization_format: str = SERIALIZATION_FORMAT


@dataclass
class FileInfo:
    """One storage file of a bag (``path`` relative to the bag directory); times in ns."""

    path: str
    starting_time_ns: int
    duration_ns: int
    message_count: int


@dataclass
class BagInfo:
    """The content of ``metadata.yaml``.

    Attributes
    ----------
    starting_time_ns : int
        Log time of the first message, ns since the Unix epoch (0 for an empty bag).
    duration_ns : int
        Last minus first log time, ns.
    message_count : int
    topics : list of TopicInfo
    files : list of FileInfo
    compression_format, compression_mode : str
        rosbag2-level compression (always ``""`` here: MCAP chunks are compressed inside the file).
    custom_data : dict or None
    ros_distro : str
    version : int
    storage_identifier : str
    """

    starting_time_ns: int
    duration_ns: int
    message_count: int
    topics: list[TopicInfo]
    files: list[FileInfo]
    compression_format: str = ""
    compression_mode: str = ""
    custom_data: dict[str, str] | None = None
    ros_distro: str = ROS_DISTRO
    version: int = METADATA_VERSION
    storage_identifier: str = STORAGE_IDENTIFIER

    @property
    def relative_file_paths(self) -> list[str]:
        return [f.path for f in self.files]

    def topic(self, name: str) -> TopicInfo:
        """The topic called ``name``; ``KeyError`` listing the bag's topics if there is none."""
        for t in self.topics:
            if t.name == name:
                return t
        raise KeyError(f"the bag has no topic {name!r}; it has: {', '.join(t.name for t in self.topics)}")

    def to_yaml_dict(self) -> dict[str, Any]:
        """The ``metadata.yaml`` document (a dict with key ``rosbag2_bagfile_information``)."""
        return {
            "rosbag2_bagfile_information": {
                "version": self.version,
                "storage_identifier": self.storage_identifier,
                "duration": {"nanoseconds": int(self.duration_ns)},
                "starting_time": {"nanoseconds_since_epoch": int(self.starting_time_ns)},
                "message_count": int(self.message_count),
                "topics_with_message_count": [
                    {
                        "topic_metadata": {
                            "name": t.name,
                            "type": t.type,
                            "serialization_format": t.serialization_format,
                            "offered_qos_profiles": [dict(p) for p in t.offered_qos_profiles],
                            "type_description_hash": t.type_description_hash,
                        },
                        "message_count": int(t.message_count),
                    }
                    for t in self.topics
                ],
                "compression_format": self.compression_format,
                "compression_mode": self.compression_mode,
                "relative_file_paths": self.relative_file_paths,
                "files": [
                    {
                        "path": f.path,
                        "starting_time": {"nanoseconds_since_epoch": int(f.starting_time_ns)},
                        "duration": {"nanoseconds": int(f.duration_ns)},
                        "message_count": int(f.message_count),
                    }
                    for f in self.files
                ],
                "custom_data": dict(self.custom_data) if self.custom_data else None,
                "ros_distro": self.ros_distro,
            }
        }


#: ``custom_data`` key of ``metadata.yaml`` naming the bag's time axis: ``"sim"`` (each message logged at its
#: sim time, ``biped-recorder --use-sim-time``) or ``"wall"`` (the reception time).
LOG_CLOCK_KEY = "biped.log_clock"

#: Name of the MCAP metadata record in which rosbag2's mcap storage plugin stores the bag metadata.
MCAP_METADATA_NAME = "rosbag2"


def metadata_yaml(info: BagInfo) -> str:
    """The ``metadata.yaml`` text of ``info``."""
    return yaml.safe_dump(info.to_yaml_dict(), sort_keys=False, default_flow_style=False, width=1000)


def mcap_metadata_record(info: BagInfo) -> dict[str, str]:
    """The ``rosbag2`` MCAP metadata record, as rosbag2's mcap storage writes it when it closes a file:
    ``serialized_metadata`` (the ``metadata.yaml`` document) and ``ROS_DISTRO``."""
    return {"serialized_metadata": metadata_yaml(info), "ROS_DISTRO": info.ros_distro or ROS_DISTRO}


def write_metadata(bag_dir: str | os.PathLike[str], info: BagInfo) -> Path:
    """Write ``bag_dir/metadata.yaml`` atomically (temporary file + rename); returns its path."""
    path = Path(bag_dir) / METADATA_FILENAME
    tmp = path.with_name(path.name + ".tmp")
    text = metadata_yaml(info)
    with open(tmp, "w", encoding="utf-8") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    return path


def read_metadata(bag_dir: str | os.PathLike[str]) -> BagInfo:
    """Parse ``bag_dir/metadata.yaml`` (rosbag2 metadata versions 5..9).

    Raises
    ------
    BagNotFoundError
        If ``bag_dir`` does not exist or is not a directory.
    BagIncompleteError
        If the directory exists but has no ``metadata.yaml`` (recording not finalized).
    BagFormatError
        If the file is not valid rosbag2 metadata.
    """
    bag_dir = Path(bag_dir)
    if not bag_dir.exists():
        raise BagNotFoundError(f"bag {str(bag_dir)!r} does not exist; pass the directory that holds metadata.yaml")
    if not bag_dir.is_dir():
        raise BagNotFoundError(
            f"bag {str(bag_dir)!r} is not a directory; pass the bag directory (the one holding metadata.yaml "
            f"and the .mcap file), e.g. {str(bag_dir.parent)!r}"
        )
    path = bag_dir / METADATA_FILENAME
    if not path.is_file():
        raise BagIncompleteError(
            f"{str(path)!r} does not exist: the recording was not finalized (recorder killed?); "
            f"run `biped-bag recover {bag_dir}` to rebuild it from the .mcap file"
        )
    try:
        doc = yaml.safe_load(path.read_text(encoding="utf-8"))
        m = doc["rosbag2_bagfile_information"]
        version = int(m["version"])
        topics = []
        for entry in m["topics_with_message_count"] or []:
            tm = entry["topic_metadata"]
            topics.append(
                TopicInfo(
                    name=str(tm["name"]),
                    type=str(tm["type"]),
                    message_count=int(entry["message_count"]),
                    offered_qos_profiles=qos_profiles_from_yaml(tm.get("offered_qos_profiles")),
                    type_description_hash=str(tm.get("type_description_hash", "") or ""),
                    serialization_format=str(tm.get("serialization_format", SERIALIZATION_FORMAT)),
                )
            )
        files = [
            FileInfo(
                path=str(f["path"]),
                starting_time_ns=int(f["starting_time"]["nanoseconds_since_epoch"]),
                duration_ns=int(f["duration"]["nanoseconds"]),
                message_count=int(f["message_count"]),
            )
            for f in (m.get("files") or [])
        ]
        if not files:
            files = [FileInfo(str(p), 0, 0, 0) for p in m["relative_file_paths"]]
        return BagInfo(
            starting_time_ns=int(m["starting_time"]["nanoseconds_since_epoch"]),
            duration_ns=int(m["duration"]["nanoseconds"]),
            message_count=int(m["message_count"]),
            topics=topics,
            files=files,
            compression_format=str(m.get("compression_format", "") or ""),
            compression_mode=str(m.get("compression_mode", "") or ""),
            custom_data=m.get("custom_data") or None,
            ros_distro=str(m.get("ros_distro", "") or ""),
            version=version,
            storage_identifier=str(m["storage_identifier"]),
        )
    except (yaml.YAMLError, KeyError, TypeError, ValueError) as exc:
        raise BagFormatError(
            f"{str(path)!r} is not valid rosbag2 metadata ({type(exc).__name__}: {exc}); "
            f"delete it and run `biped-bag recover {bag_dir}` to rebuild it from the .mcap file"
        ) from None


def bag_info_from_summary(summary: Any, relative_path: str) -> BagInfo:
    """Build :class:`BagInfo` from the summary of an MCAP file (an ``mcap.summary.Summary``).

    Topic order follows channel ids; counts, start and duration come from the Statistics record.
    """
    stats = summary.statistics
    if stats is None:
        raise BagFormatError(f"{relative_path!r} has a summary without a Statistics record; run `biped-bag recover`")
    counts = stats.channel_message_counts
    topics = []
    for cid in sorted(summary.channels):
        ch = summary.channels[cid]
        schema = summary.schemas.get(ch.schema_id)
        topics.append(
            TopicInfo(
                name=ch.topic,
                type=schema.name if schema is not None else "",
                message_count=int(counts.get(cid, 0)),
                offered_qos_profiles=qos_profiles_from_yaml(ch.metadata.get("offered_qos_profiles", "")),
                type_description_hash=ch.metadata.get("topic_type_hash", ""),
                serialization_format=ch.message_encoding,
            )
        )
    n = int(stats.message_count)
    start = int(stats.message_start_time) if n else 0
    duration = int(stats.message_end_time - stats.message_start_time) if n else 0
    return BagInfo(
        starting_time_ns=start,
        duration_ns=duration,
        message_count=n,
        topics=topics,
        files=[FileInfo(relative_path, start, duration, n)],
    )


def format_info(info: BagInfo, bag_dir: str | os.PathLike[str], file_size: int | None = None) -> str:
    """Human-readable summary of a bag, laid out like ``ros2 bag info``."""
    import datetime

    sim = (info.custom_data or {}).get(LOG_CLOCK_KEY) == "sim"

    def stamp(ns: int) -> str:
        if sim:  # sim time from 0: a date would say 1970
            return f"{ns // 1_000_000_000}.{ns % 1_000_000_000:09d} s (sim time)"
        t = datetime.datetime.fromtimestamp(ns / 1e9)
        return f"{t.strftime('%b %d %Y %H:%M:%S')}.{ns % 1_000_000_000:09d} ({ns // 1_000_000_000}.{ns % 1_000_000_000:09d})"

    size = ""
    if file_size is not None:
        size = f"{file_size / 2**20:.1f} MiB" if file_size >= 2**20 else f"{file_size / 2**10:.1f} KiB"
    lines = [
        f"Files:             {', '.join(info.relative_file_paths)}",
        f"Bag path:          {bag_dir}",
        f"Bag size:          {size}",
        f"Storage id:        {info.storage_identifier}",
        f"ROS Distro:        {info.ros_distro}",
        f"Duration:          {info.duration_ns / 1e9:.9f}s",
        f"Start:             {stamp(info.starting_time_ns)}",
        f"End:               {stamp(info.starting_time_ns + info.duration_ns)}",
        f"Messages:          {info.message_count}",
    ]
    width = max((len(t.name) for t in info.topics), default=0)
    type_width = max((len(t.type) for t in info.topics), default=0)
    for i, t in enumerate(info.topics):
        head = "Topic information: " if i == 0 else " " * 19
        lines.append(
            f"{head}Topic: {t.name:<{width}} | Type: {t.type:<{type_width}} | Count: {t.message_count} | "
            f"Serialization Format: {t.serialization_format}"
        )
    if not info.topics:
        lines.append("Topic information: ")
    return "\n".join(lines)


def topics_by_name(topics: Iterable[TopicInfo]) -> dict[str, TopicInfo]:
    """Index topics by name."""
    return {t.name: t for t in topics}
