"""Read, inspect and recover rosbag2-layout MCAP bags (pure Python: no rclpy needed).

A bag is the directory that ``biped-recorder --bag DIR`` writes (layout in :mod:`biped_bag.format`).

Reading::

    from biped_bag.bag import open_bag
    bag = open_bag("ros2_ws/bags/run1")
    print({t.name: t.message_count for t in bag.info.topics})
    for topic, log_time_ns, msg in bag.messages([t.name for t in TOPICS]):   # biped_core.layout.TOPICS
        ...                       # msg: decoded by mcap_ros2 (attributes as in the .msg)
    for topic, log_time_ns, data in bag.messages(raw=True):
        ...                       # data: the CDR bytes exactly as recorded

Command line (``biped-bag``)::

    biped-bag info BAG             # like `ros2 bag info`: duration, start, end, count and type per topic
    biped-bag recover BAG          # finalize a bag whose recorder was killed (see below)
    biped-bag params BAG [--node N] # parameter values in effect: initial snapshot + every accepted change

Recovery
--------
If the recorder dies without finalizing (``SIGKILL``, power loss), the ``.mcap`` file has complete
chunks up to the last periodic flush (``--flush-period``, 0.5 s by default), possibly a partial chunk
after them, and no summary; ``metadata.yaml`` is missing. :func:`recover` (``biped-bag recover BAG``)
reads the file sequentially up to the first incomplete or corrupt record, rewrites every complete
message (bytes unchanged) into a new file with summary and indexes, keeps the damaged original as
``NAME_0.mcap.truncated`` (``--no-backup`` deletes it) and writes ``metadata.yaml``. A finalized file
is checked chunk by chunk (CRCs); if a chunk is damaged (reading it fails with a
:class:`~biped_bag.errors.BagFormatError` naming the file), the file is rewritten without the
damaged chunks in the same way. If the ``.mcap`` file is intact and only ``metadata.yaml`` is missing
or damaged, only the latter is rewritten.

Parameters in effect
--------------------
The recorder stores, for every node it discovers, the values of all its parameters at discovery time on
topic ``/recorder/parameters`` (one ``rcl_interfaces/msg/ParameterEvent`` per node, all values in
``new_parameters``), and records ``/parameter_events`` (every accepted change). :func:`parameter_history`
merges both into a time-ordered list of changes, :func:`parameters_at` gives the values in effect at a
time.
"""

from __future__ import annotations

import argparse
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Iterator, NamedTuple, Sequence

from biped_bag.errors import BagFormatError, BagIncompleteError, BagNotFoundError
from biped_bag.format import (
    MCAP_METADATA_NAME,
    METADATA_FILENAME,
    PARAMETER_SNAPSHOT_TOPIC,
    BagInfo,
    bag_info_from_summary,
    format_info,
    mcap_metadata_record,
    read_metadata,
    write_metadata,
)

PARAMETER_EVENTS_TOPIC = "/parameter_events"


class BagMessage(NamedTuple):
    """One message of a bag: ``(topic, log_time_ns, message)``.

    ``message`` is the mcap_ros2-decoded object, or the CDR ``bytes`` with ``raw=True``.
    """

    topic: str
    log_time_ns: int
    message: Any


def _mcap_magic_ok(path: Path) -> bool:
    with open(path, "rb") as f:
        return f.read(8) == b"\x89MCAP0\r\n"


class Bag:
    """An opened bag directory.

    Parameters
    ----------
    path : path
        The bag directory (holding ``metadata.yaml`` and the ``.mcap`` file).

    Attributes
    ----------
    path : Path
    info : BagInfo
        Parsed ``metadata.yaml``.
    mcap_path : Path
        The (single) storage file.

    Raises
    ------
    BagNotFoundError
        Missing directory or ``.mcap`` file.
    BagIncompleteError
        Missing ``metadata.yaml`` or MCAP summary: run ``biped-bag recover``.
    BagFormatError
        Unparsable ``metadata.yaml``, not an MCAP file, or a storage other than ``mcap``.
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        if self.path.is_file() and self.path.suffix == ".mcap":
            raise BagNotFoundError(
                f"{str(self.path)!r} is an .mcap file; pass its bag directory {str(self.path.parent)!r} "
                f"(the one holding metadata.yaml)"
            )
        self.info = read_metadata(self.path)
        if self.info.storage_identifier != "mcap":
            raise BagFormatError(
                f"{str(self.path / METADATA_FILENAME)!r}: storage {self.info.storage_identifier!r} is not supported, "
                f"only 'mcap' (convert the bag with `ros2 bag convert`)"
            )
        if len(self.info.files) != 1:
            raise BagFormatError(
                f"{str(self.path)!r} has {len(self.info.files)} storage files; split bags are not supported"
            )
        self.mcap_path = self.path / self.info.files[0].path
        if not self.mcap_path.is_file():
            raise BagNotFoundError(
                f"{str(self.mcap_path)!r} listed in {METADATA_FILENAME} does not exist; the bag is incomplete "
                f"(copy the file back, or delete {METADATA_FILENAME} if the .mcap was renamed and run `biped-bag recover`)"
            )
        if not _mcap_magic_ok(self.mcap_path):
            raise BagFormatError(f"{str(self.mcap_path)!r} is not an MCAP file (bad magic bytes)")
        self._summary: Any = None

    @property
    def file_size(self) -> int:
        """Size of the ``.mcap`` file, bytes."""
        return self.mcap_path.stat().st_size

    def summary(self) -> Any:
        """The MCAP summary (``mcap.summary.Summary``: schemas, channels, statistics, chunk indexes).

        Raises
        ------
        BagIncompleteError
            If the file has no summary (not finalized).
        """
        if self._summary is None:
            from mcap.reader import make_reader

            try:
                with open(self.mcap_path, "rb") as f:
                    summary = make_reader(f).get_summary()
            except Exception as exc:  # noqa: BLE001 - any parse failure means an unfinished file
                raise BagIncompleteError(
                    f"{str(self.mcap_path)!r} has no readable summary ({type(exc).__name__}: {exc}); "
                    f"run `biped-bag recover {self.path}`"
                ) from None
            if summary is None or summary.statistics is None:
                raise BagIncompleteError(
                    f"{str(self.mcap_path)!r} has no summary (the recording was not finalized); "
                    f"run `biped-bag recover {self.path}`"
                )
            self._summary = summary
        return self._summary

    def messages(
        self,
        topics: Sequence[str] | None = None,
        *,
        raw: bool = False,
        start_ns: int | None = None,
        end_ns: int | None = None,
    ) -> Iterator[BagMessage]:
        """Iterate the messages in log-time order.

        Parameters
        ----------
        topics : sequence of str, optional
            Only these topics (all by default).
        raw : bool
            Yield the recorded CDR bytes instead of decoded messages.
        start_ns, end_ns : int, optional
            Log-time window ``[start_ns, end_ns)``.

        Yields
        ------
        BagMessage
            ``(topic, log_time_ns, message)``.

        Raises
        ------
        BagIncompleteError
            The file was not finalized.
        BagFormatError
            A chunk is damaged (bad CRC, undecodable record or message): the message says after how
            many messages, and that ``biped-bag recover`` keeps every intact chunk.
        """
        n = 0
        try:
            for item in self._messages(topics, raw=raw, start_ns=start_ns, end_ns=end_ns):
                yield item
                n += 1
        except (BagIncompleteError, BagNotFoundError, GeneratorExit):
            raise
        except Exception as exc:  # noqa: BLE001 - mcap/zstd/CDR errors of a damaged file come in many types
            raise BagFormatError(
                f"{str(self.mcap_path)!r} is damaged: reading failed after {n} messages ({type(exc).__name__}: {exc}); "
                f"run `biped-bag recover {self.path}` to rewrite it without the damaged chunks"
            ) from None

    def _messages(self, topics, *, raw, start_ns, end_ns) -> Iterator[BagMessage]:
        from mcap.reader import make_reader

        self.summary()  # typed error for an unfinished file
        with open(self.mcap_path, "rb") as f:
            if raw:
                reader = make_reader(f)
                for _schema, channel, message in reader.iter_messages(
                    topics=list(topics) if topics is not None else None,
                    start_time=start_ns,
                    end_time=end_ns,
                    log_time_order=True,
                ):
                    yield BagMessage(channel.topic, message.log_time, message.data)
            else:
                from mcap_ros2.decoder import DecoderFactory

                reader = make_reader(f, decoder_factories=[DecoderFactory()])
                for _schema, channel, message, decoded in reader.iter_decoded_messages(
                    topics=list(topics) if topics is not None else None,
                    start_time=start_ns,
                    end_time=end_ns,
                    log_time_order=True,
                ):
                    yield BagMessage(channel.topic, message.log_time, decoded)

    def info_text(self) -> str:
        """What ``biped-bag info`` prints."""
        return format_info(self.info, self.path, self.file_size)


def open_bag(path: str | os.PathLike[str]) -> Bag:
    """Open a bag directory; see :class:`Bag`."""
    return Bag(path)


# --- reading an unfinished file and recovering it ----------------------------------------------------------


@dataclass
class StreamScan:
    """Result of reading an MCAP file sequentially up to its end or its first damaged record.

    Attributes
    ----------
    schemas, channels : dict
        ``mcap.records.Schema`` / ``Channel`` by id.
    messages : list
        ``mcap.records.Message`` records, in file order.
    complete : bool
        The footer was reached (the file was finalized).
    error : str
        Why reading stopped early (``""`` if ``complete``).
    """

    schemas: dict[int, Any]
    channels: dict[int, Any]
    messages: list[Any]
    complete: bool
    error: str


def scan_mcap(path: str | os.PathLike[str]) -> StreamScan:
    """Read an MCAP file with the non-seeking ``mcap.stream_reader.StreamReader`` (chunk CRCs checked).

    Works on truncated files: reading stops at the first record that is incomplete or fails its CRC,
    and everything before it is returned.

    Raises
    ------
    BagNotFoundError
        If the file does not exist.
    BagFormatError
        If it is not an MCAP file at all.
    """
    from mcap.records import Channel, Footer, Message, Schema
    from mcap.stream_reader import StreamReader

    path = Path(path)
    if not path.is_file():
        raise BagNotFoundError(f"{str(path)!r} does not exist")
    if not _mcap_magic_ok(path):
        raise BagFormatError(f"{str(path)!r} is not an MCAP file (bad magic bytes)")
    schemas: dict[int, Any] = {}
    channels: dict[int, Any] = {}
    messages: list[Any] = []
    complete, error = False, ""
    with open(path, "rb") as f:
        try:
            for record in StreamReader(f, validate_crcs=True).records:
                if isinstance(record, Message):
                    messages.append(record)
                elif isinstance(record, Channel):
                    channels.setdefault(record.id, record)
                elif isinstance(record, Schema):
                    schemas.setdefault(record.id, record)
                elif isinstance(record, Footer):
                    complete = True
        except Exception as exc:  # noqa: BLE001 - a truncated record fails in many ways (EOF, struct, zstd, CRC)
            error = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
    if not complete and not error:
        error = "no footer"
    return StreamScan(schemas, channels, messages, complete, error)


def scan_chunks(path: str | os.PathLike[str], summary: Any) -> StreamScan:
    """Read a finalized MCAP file chunk by chunk (CRCs checked), skipping damaged chunks.

    Unlike :func:`scan_mcap`, which stops at the first damaged record, this uses the summary's chunk
    index, so the chunks after a damaged one are kept. ``complete`` is False and ``error`` names the
    damaged chunks when there are any.
    """
    import io

    from mcap.exceptions import EndOfFile
    from mcap.records import Message
    from mcap.stream_reader import StreamReader

    messages: list[Any] = []
    bad: list[str] = []
    with open(path, "rb") as f:
        for k, ci in enumerate(summary.chunk_indexes):
            f.seek(ci.chunk_start_offset)
            data = f.read(ci.chunk_length)
            found = []
            try:
                for r in StreamReader(io.BytesIO(data), skip_magic=True, validate_crcs=True).records:
                    if isinstance(r, Message):
                        found.append(r)
            except EndOfFile:  # the end of this chunk's bytes: the chunk was read whole
                pass
            except Exception as exc:  # noqa: BLE001 - CRC mismatch, bad record, decompression error
                bad.append(f"chunk {k} at byte {ci.chunk_start_offset} ({type(exc).__name__})")
                continue
            messages.extend(found)
    messages.sort(key=lambda m: m.log_time)
    error = ("damaged: " + ", ".join(bad)) if bad else ""
    return StreamScan(dict(summary.schemas), dict(summary.channels), messages, not bad, error)


def recover(path: str | os.PathLike[str], *, backup: bool = True, compression: str = "zstd") -> BagInfo:
    """Finalize a bag whose recording was interrupted; see the module docstring.

    Parameters
    ----------
    path : path
        Bag directory (with exactly one ``*.mcap`` file if ``metadata.yaml`` is missing).
    backup : bool
        Keep the damaged file as ``<file>.truncated`` (default) instead of deleting it.
    compression : {"zstd", "lz4", "none"}
        Chunk compression of the rewritten file.

    Returns
    -------
    BagInfo
        The ``metadata.yaml`` written.

    Raises
    ------
    BagNotFoundError
        If the directory or its ``.mcap`` file does not exist.
    BagFormatError
        If the file is not MCAP, or several ``.mcap`` files make the choice ambiguous.
    """
    from mcap.reader import make_reader
    from mcap.writer import IndexType, Writer

    from biped_bag.writer import COMPRESSIONS

    bag_dir = Path(path)
    if not bag_dir.is_dir():
        raise BagNotFoundError(f"bag directory {str(bag_dir)!r} does not exist (or is not a directory)")
    mcap_path = None
    custom = None  # kept from an existing metadata.yaml (the time axis, ...): the summary does not hold it
    try:
        info = read_metadata(bag_dir)
        custom = info.custom_data
        if len(info.files) == 1:
            mcap_path = bag_dir / info.files[0].path
    except (BagIncompleteError, BagFormatError):
        pass
    if mcap_path is None or not mcap_path.is_file():
        candidates = sorted(bag_dir.glob("*.mcap"))
        if not candidates:
            raise BagNotFoundError(f"no .mcap file in {str(bag_dir)!r}; nothing to recover")
        if len(candidates) > 1:
            raise BagFormatError(
                f"{str(bag_dir)!r} holds several .mcap files ({', '.join(c.name for c in candidates)}); "
                f"move all but one out of the directory and run recover again"
            )
        mcap_path = candidates[0]
    if not _mcap_magic_ok(mcap_path):
        raise BagFormatError(f"{str(mcap_path)!r} is not an MCAP file (bad magic bytes); it cannot be recovered")

    # a finalized file: rewrite metadata.yaml, and the file too if a chunk fails its CRC
    try:
        with open(mcap_path, "rb") as f:
            summary = make_reader(f).get_summary()
    except Exception:  # noqa: BLE001
        summary = None
    if summary is not None and summary.statistics is not None:
        scan = scan_chunks(mcap_path, summary)
        has_record = any(mi.name == MCAP_METADATA_NAME for mi in summary.metadata_indexes)
        if scan.complete and has_record:
            info = bag_info_from_summary(summary, mcap_path.name)
            info.custom_data = custom or info.custom_data
            write_metadata(bag_dir, info)
            return info
        if scan.complete:  # finalized without the rosbag2 record (an older bag): rewrite it with the record
            scan = scan_mcap(mcap_path)
    else:
        scan = scan_mcap(mcap_path)
    tmp = mcap_path.with_name(mcap_path.name + ".recovering")

    def rewrite(record: dict[str, str] | None) -> None:
        with open(tmp, "wb") as out:
            w = Writer(out, compression=COMPRESSIONS[compression], index_types=IndexType.ALL)
            w.start(profile="ros2", library="biped_bag.bag recover (mcap-python)")
            schema_map: dict[int, int] = {}
            channel_map: dict[int, int] = {}
            for sid in sorted(scan.schemas):
                s = scan.schemas[sid]
                schema_map[sid] = w.register_schema(s.name, s.encoding, s.data)
            for cid in sorted(scan.channels):
                c = scan.channels[cid]
                channel_map[cid] = w.register_channel(c.topic, c.message_encoding, schema_map.get(c.schema_id, 0), c.metadata)
            for m in scan.messages:
                if m.channel_id in channel_map:
                    w.add_message(channel_map[m.channel_id], m.log_time, m.data, m.publish_time, m.sequence)
            if record is not None:
                w.add_metadata(MCAP_METADATA_NAME, record)
            w.finish()
            out.flush()
            os.fsync(out.fileno())

    # twice: the first pass gives the summary the metadata is made of, the second stores it in the file
    rewrite(None)
    with open(tmp, "rb") as f:
        info = bag_info_from_summary(make_reader(f).get_summary(), mcap_path.name)
    info.custom_data = custom or info.custom_data
    rewrite(mcap_metadata_record(info))
    if backup:
        os.replace(mcap_path, mcap_path.with_name(mcap_path.name + ".truncated"))
    os.replace(tmp, mcap_path)
    with open(mcap_path, "rb") as f:
        summary = make_reader(f).get_summary()
    info = bag_info_from_summary(summary, mcap_path.name)
    info.custom_data = custom or info.custom_data
    write_metadata(bag_dir, info)
    return info


# --- parameters in effect ------------------------------------------------------------------------------------


class ParameterChange(NamedTuple):
    """One parameter value taking effect: ``(log_time_ns, node, name, value, source)``.

    ``source`` is ``"snapshot"`` (value at discovery, from ``/recorder/parameters``), ``"new"``,
    ``"changed"`` or ``"deleted"`` (from ``/parameter_events``; ``value`` is None when deleted).
    """

    log_time_ns: int
    node: str
    name: str
    value: Any
    source: str


def parameter_value(value: Any) -> Any:
    """The Python value of a decoded ``rcl_interfaces/msg/ParameterValue`` (by its ``type`` field)."""
    fields = {
        1: "bool_value", 2: "integer_value", 3: "double_value", 4: "string_value", 5: "byte_array_value",
        6: "bool_array_value", 7: "integer_array_value", 8: "double_array_value", 9: "string_array_value",
    }
    name = fields.get(int(value.type))
    if name is None:
        return None
    v = getattr(value, name)
    return list(v) if name.endswith("array_value") else v


def parameter_history(bag: Bag) -> list[ParameterChange]:
    """Initial snapshot and accepted changes of every node's parameters, in log-time order."""
    topics = [t for t in (PARAMETER_SNAPSHOT_TOPIC, PARAMETER_EVENTS_TOPIC) if t in {x.name for x in bag.info.topics}]
    out: list[ParameterChange] = []
    if not topics:
        return out
    for topic, t, ev in bag.messages(topics):
        snapshot = topic == PARAMETER_SNAPSHOT_TOPIC
        for p in ev.new_parameters:
            out.append(ParameterChange(t, ev.node, p.name, parameter_value(p.value), "snapshot" if snapshot else "new"))
        for p in ev.changed_parameters:
            out.append(ParameterChange(t, ev.node, p.name, parameter_value(p.value), "changed"))
        for p in ev.deleted_parameters:
            out.append(ParameterChange(t, ev.node, p.name, None, "deleted"))
    out.sort(key=lambda c: c.log_time_ns)
    return out


def parameters_at(bag: Bag, time_ns: int | None = None) -> dict[str, dict[str, Any]]:
    """Parameter values in effect at ``time_ns`` (end of the bag by default): ``{node: {name: value}}``."""
    state: dict[str, dict[str, Any]] = {}
    for c in parameter_history(bag):
        if time_ns is not None and c.log_time_ns > time_ns:
            break
        node = state.setdefault(c.node, {})
        if c.source == "deleted":
            node.pop(c.name, None)
        else:
            node[c.name] = c.value
    return state


# --- command line ------------------------------------------------------------------------------------------------


def _cmd_info(args: argparse.Namespace) -> int:
    bag = open_bag(args.bag)
    print(bag.info_text())
    return 0


def _cmd_recover(args: argparse.Namespace) -> int:
    info = recover(args.bag, backup=not args.no_backup)
    print(format_info(info, args.bag))
    return 0


def _cmd_params(args: argparse.Namespace) -> int:
    bag = open_bag(args.bag)
    t0 = bag.info.starting_time_ns
    for c in parameter_history(bag):
        if args.node and c.node != args.node:
            continue
        print(f"{(c.log_time_ns - t0) / 1e9:12.6f} s  {c.source:8s} {c.node} {c.name} = {c.value!r}")
    return 0


def main(argv: Iterable[str] | None = None) -> int:
    """``biped-bag {info,recover,params} BAG``: see the module docstring."""
    parser = argparse.ArgumentParser(prog="biped-bag", description="Inspect and recover rosbag2-layout MCAP bags.")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("info", help="print duration, start, end, message count and type of every topic")
    p.add_argument("bag", help="bag directory (holding metadata.yaml and the .mcap file)")
    p.set_defaults(func=_cmd_info)
    p = sub.add_parser("recover", help="finalize a bag whose recorder was killed (rewrite summary, indexes, metadata.yaml)")
    p.add_argument("bag", help="bag directory")
    p.add_argument("--no-backup", action="store_true", help="delete the damaged .mcap instead of keeping it as .truncated")
    p.set_defaults(func=_cmd_recover)
    p = sub.add_parser("params", help="print the parameter values at discovery and every accepted change")
    p.add_argument("bag", help="bag directory")
    p.add_argument("--node", help="only this node (fully qualified, e.g. /prosthesis_controller)")
    p.set_defaults(func=_cmd_params)
    args = parser.parse_args(list(argv) if argv is not None else None)
    try:
        return args.func(args)
    except (OSError, ValueError, LookupError) as exc:
        print(f"biped-bag {args.command}: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
