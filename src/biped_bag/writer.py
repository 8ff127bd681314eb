"""Non-blocking writer of a rosbag2-layout MCAP bag: callers enqueue raw CDR bytes, one thread writes.

:class:`BagWriter` owns the output directory. :meth:`BagWriter.add_topic` and :meth:`BagWriter.write`
only append to a queue (a ``queue.SimpleQueue``: an atomic C-level append, no lock held by the
caller), so a subscription callback never waits for compression or disk I/O. A single writer thread
pops the queue and feeds ``mcap.writer.Writer``: chunked (``chunk_size`` bytes before compression),
zstd or lz4 compressed, message indexes after every chunk, summary (schemas, channels, statistics,
chunk and metadata indexes, summary offsets) at :meth:`BagWriter.close`, which then writes
``metadata.yaml``.

Crash safety: the writer thread also closes the chunk in progress every ``flush_period`` seconds and
flushes it to the OS, so a ``SIGKILL`` loses at most the last ``flush_period`` seconds (or the last
``chunk_size`` bytes, whichever is less) of messages; everything before is complete chunks that a
streaming reader decodes and that ``biped-bag recover`` turns back into a finalized bag.

The bytes are written exactly as given: nothing is deserialized or re-serialized.
"""

from __future__ import annotations

import math
import os
import queue
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

from mcap.writer import CompressionType, IndexType, Writer

from biped_bag.errors import BagArgumentError, BagExistsError
from biped_bag.format import (
    MCAP_METADATA_NAME,
    MCAP_PROFILE,
    SCHEMA_ENCODING,
    SERIALIZATION_FORMAT,
    BagInfo,
    FileInfo,
    MessageTypeError,
    TopicInfo,
    mcap_metadata_record,
    message_definition,
    qos_profiles_to_yaml,
    type_description_hash,
    write_metadata,
)

COMPRESSIONS = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
DEFAULT_CHUNK_SIZE = 1 << 20  # bytes of uncompressed chunk data (rosbag2's mcap default is 768 KiB)
DEFAULT_FLUSH_PERIOD = 0.5  # s: upper bound of the data lost by a SIGKILL
_STOP = object()


@dataclass
class WriterStats:
    """Throughput and latency figures of one recording.

    Attributes
    ----------
    messages : int
        Messages written.
    payload_bytes : int
        Sum of the serialized message sizes (the uncompressed data).
    file_bytes : int
        Size of the ``.mcap`` file (after :meth:`BagWriter.close`; the bytes written so far before).
    first_log_ns, last_log_ns : int
        Earliest and latest log time of the messages.
    latency_p50_us, latency_p99_us, latency_max_us : float
        Time from a message's reception to the moment the writer thread handed it to the
        MCAP writer, microseconds (p50/p99 from a log-spaced histogram, 5 % resolution).
    max_queue_depth : int
        Largest number of queued, not yet written items seen by the writer thread.
    chunks_flushed : int
        Chunks closed by the periodic flush (the others closed by reaching ``chunk_size``).
    """

    messages: int = 0
    payload_bytes: int = 0
    file_bytes: int = 0
    first_log_ns: int = 0
    last_log_ns: int = 0
    latency_p50_us: float = 0.0
    latency_p99_us: float = 0.0
    latency_max_us: float = 0.0
    max_queue_depth: int = 0
    chunks_flushed: int = 0

    @property
    def compression_ratio(self) -> float:
        """Payload bytes over file bytes (> 1 when compression pays)."""
        return self.payload_bytes / self.file_bytes if self.file_bytes else math.nan

    def as_dict(self) -> dict[str, Any]:
        d = dict(self.__dict__)
        d["compression_ratio"] = self.compression_ratio
        return d


class _LatencyHistogram:
    """Log-spaced histogram of latencies (1 us .. 100 s, 5 % wide bins) for approximate percentiles."""

    _RATIO = 1.05

    def __init__(self) -> None:
        self._log_ratio = math.log(self._RATIO)
        self._bins = [0] * (int(math.log(1e8) / self._log_ratio) + 2)
        self.max_us = 0.0
        self.count = 0

    def add(self, us: float) -> None:
        if us > self.max_us:
            self.max_us = us
        i = 0 if us <= 1.0 else min(int(math.log(us) / self._log_ratio) + 1, len(self._bins) - 1)
        self._bins[i] += 1
        self.count += 1

    def percentile(self, p: float) -> float:
        if not self.count:
            return 0.0
        target = p / 100.0 * self.count
        acc = 0
        for i, n in enumerate(self._bins):
            acc += n
            if acc >= target:
                return min(self._RATIO ** i, self.max_us) if i else 1.0
        return self.max_us


@dataclass
class _Topic:
    key: int
    info: TopicInfo
    definition: str
    channel_id: int = 0


class BagWriter:
    """Write a bag directory ``bag_dir`` = ``NAME/metadata.yaml`` + ``NAME/NAME_0.mcap``.

    Parameters
    ----------
    bag_dir : path
        Output directory; created. It must not exist or be empty.
    compression : {"zstd", "lz4", "none"}
        Chunk compression.
    chunk_size : int
        Uncompressed bytes per chunk before it is closed, compressed and written.
    flush_period : float
        Seconds after which an open chunk is closed and flushed anyway (bounds the loss on SIGKILL).
    custom_data : mapping of str to str, optional
        Written to ``custom_data`` of ``metadata.yaml``.

    Raises
    ------
    BagExistsError
        If ``bag_dir`` exists and is not empty.
    BagArgumentError
        If ``compression`` is unknown, ``chunk_size < 1`` or ``flush_period <= 0``.

    Notes
    -----
    Thread safety: :meth:`add_topic`, :meth:`write` and :meth:`stats` may be called from any thread;
    :meth:`close` from one thread, once (further calls return the same :class:`BagInfo`).
    """

    def __init__(
        self,
        bag_dir: str | os.PathLike[str],
        *,
        compression: str = "zstd",
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        flush_period: float = DEFAULT_FLUSH_PERIOD,
        custom_data: Mapping[str, str] | None = None,
    ) -> None:
        if compression not in COMPRESSIONS:
            raise BagArgumentError(f"compression {compression!r} is not one of {sorted(COMPRESSIONS)}")
        if chunk_size < 1:
            raise BagArgumentError(f"chunk_size must be >= 1 byte, got {chunk_size}")
        if not flush_period > 0:
            raise BagArgumentError(f"flush_period must be > 0 s, got {flush_period}")
        self.bag_dir = Path(bag_dir)
        if self.bag_dir.exists() and (not self.bag_dir.is_dir() or any(self.bag_dir.iterdir())):
            raise BagExistsError(
                f"output {str(self.bag_dir)!r} already exists and is not an empty directory; "
                f"choose a new --bag directory or remove the old one"
            )
        self.bag_dir.mkdir(parents=True, exist_ok=True)
        self.mcap_name = f"{self.bag_dir.name}_0.mcap"
        self.mcap_path = self.bag_dir / self.mcap_name
        self._custom_data = dict(custom_data) if custom_data else None
        self._file = open(self.mcap_path, "wb")
        self._writer = Writer(
            self._file,
            chunk_size=chunk_size,
            compression=COMPRESSIONS[compression],
            index_types=IndexType.ALL,
            repeat_channels=True,
            repeat_schemas=True,
            use_chunking=True,
            use_statistics=True,
            use_summary_offsets=True,
        )
        self._writer.start(profile=MCAP_PROFILE, library="biped_bag.writer (mcap-python)")
        self._flush_period = float(flush_period)
        self._queue: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self._topics: list[_Topic] = []
        self._topic_keys: dict[str, int] = {}
        self._schemas: dict[str, int] = {}
        self._counts: list[int] = []
        self._register_lock = threading.Lock()
        self._stats = WriterStats()
        self._hist = _LatencyHistogram()
        self._error: BaseException | None = None
        self._closed_info: BagInfo | None = None
        self._thread = threading.Thread(target=self._run, name="bag-writer", daemon=True)
        self._thread.start()

    # --- producer side (any thread) --------------------------------------------------------------------

    def add_topic(
        self,
        name: str,
        type_name: str,
        offered_qos_profiles: Sequence[Mapping[str, Any]] = (),
        *,
        definition: str | None = None,
        type_hash: str | None = None,
    ) -> int:
        """Declare a topic; returns the key to pass to :meth:`write`. Idempotent per topic name.

        Parameters
        ----------
        name, type_name : str
            Topic and ``pkg/msg/Type``.
        offered_qos_profiles : sequence of dict
            Publishers' QoS (``bag_format.qos_to_dict`` layout), stored in the channel metadata and
            in ``metadata.yaml``.
        definition : str, optional
            Full ``ros2msg`` definition; looked up from the installed ``.msg`` files by default. If it
            cannot be found the schema is written with encoding ``""`` and no data (the messages are
            still recorded, but generic readers cannot decode them).
        type_hash : str, optional
            ``RIHS01_...``; looked up from the installed ``.json`` files by default.
        """
        with self._register_lock:
            if name in self._topic_keys:
                return self._topic_keys[name]
            if definition is None:
                try:
                    definition = message_definition(type_name)
                except MessageTypeError:
                    definition = ""
            if type_hash is None:
                type_hash = type_description_hash(type_name)
            key = len(self._topics)
            info = TopicInfo(
                name=name,
                type=type_name,
                offered_qos_profiles=[dict(p) for p in offered_qos_profiles],
                type_description_hash=type_hash,
            )
            self._topics.append(_Topic(key, info, definition))
            self._counts.append(0)
            self._topic_keys[name] = key
            self._queue.put(("topic", key))
            return key

    def write(
        self, key: int, log_time_ns: int, data: bytes, publish_time_ns: int | None = None, sequence: int = 0,
        receive_ns: int | None = None,
    ) -> None:
        """Enqueue one serialized message of topic ``key`` (never blocks).

        Parameters
        ----------
        key : int
            From :meth:`add_topic`.
        log_time_ns : int
            The bag's time axis, ns: the reception time since the Unix epoch (wall-time recording) or the
            message's sim time (sim-time recording, :mod:`biped_bag.recorder`).
        data : bytes
            Serialized CDR message, written as is.
        publish_time_ns : int, optional
            Source (publication) time; defaults to ``log_time_ns`` as rosbag2 does.
        sequence : int
            Publisher sequence number, or 0.
        receive_ns : int, optional
            Wall-clock reception time (ns since the epoch) for the latency statistics when the log time is
            not one (sim time); default ``log_time_ns``.
        """
        self._queue.put((key, log_time_ns, data, log_time_ns if publish_time_ns is None else publish_time_ns, sequence,
                         log_time_ns if receive_ns is None else receive_ns))

    def stats(self) -> WriterStats:
        """A snapshot of the figures so far (see :class:`WriterStats`)."""
        s = WriterStats(**self._stats.__dict__)
        s.latency_p50_us = self._hist.percentile(50)
        s.latency_p99_us = self._hist.percentile(99)
        s.latency_max_us = self._hist.max_us
        try:
            s.file_bytes = self.mcap_path.stat().st_size
        except OSError:
            pass
        return s

    @property
    def error(self) -> BaseException | None:
        """The exception that stopped the writer thread, if any (e.g. disk full)."""
        return self._error

    # --- consumer side (the writer thread) ------------------------------------------------------------------

    def _register(self, key: int) -> None:
        t = self._topics[key]
        schema_id = self._schemas.get(t.info.type)
        if schema_id is None:
            encoding = SCHEMA_ENCODING if t.definition else ""
            schema_id = self._writer.register_schema(t.info.type, encoding, t.definition.encode("utf-8"))
            self._schemas[t.info.type] = schema_id
        t.channel_id = self._writer.register_channel(
            t.info.name,
            SERIALIZATION_FORMAT,
            schema_id,
            {
                "offered_qos_profiles": qos_profiles_to_yaml(t.info.offered_qos_profiles),
                "topic_type_hash": t.info.type_description_hash,
            },
        )

    def _run(self) -> None:
        get = self._queue.get
        period = self._flush_period
        next_flush = math.inf  # set when the first message enters an empty chunk
        stats, hist = self._stats, self._hist
        try:
            while True:
                if next_flush < math.inf:
                    remaining = next_flush - time.monotonic()
                    if remaining <= 0:
                        self._writer.flush()
                        stats.chunks_flushed += 1
                        next_flush = math.inf
                        continue
                    try:
                        item = get(timeout=remaining)
                    except queue.Empty:
                        continue
                else:
                    item = get()
                if item is _STOP:
                    break
                depth = self._queue.qsize() + 1
                if depth > stats.max_queue_depth:
                    stats.max_queue_depth = depth
                if item[0] == "topic":
                    self._register(item[1])
                    continue
                key, log_ns, data, pub_ns, seq, recv_ns = item
                self._writer.add_message(self._topics[key].channel_id, log_ns, data, pub_ns, seq)
                self._counts[key] += 1
                if stats.messages == 0 or log_ns < stats.first_log_ns:
                    stats.first_log_ns = log_ns
                stats.messages += 1
                stats.payload_bytes += len(data)
                if log_ns > stats.last_log_ns:
                    stats.last_log_ns = log_ns
                hist.add((time.time_ns() - recv_ns) / 1e3)
                if next_flush == math.inf:
                    next_flush = time.monotonic() + period
        except BaseException as exc:  # noqa: BLE001 - kept and re-raised by close()
            self._error = exc

    # --- finalization ------------------------------------------------------------------------------------------

    def close(self, timeout: float | None = None) -> BagInfo:
        """Drain the queue, write the MCAP summary and indexes, then ``metadata.yaml``.

        Parameters
        ----------
        timeout : float, optional
            Seconds to wait for the writer thread to drain the queue (``None``: as long as needed).

        Returns
        -------
        BagInfo
            What was written to ``metadata.yaml``.

        Raises
        ------
        OSError
            If writing failed (the writer thread's error is re-raised, e.g. no space left on device).
        TimeoutError
            If the queue was not drained within ``timeout``.
        """
        if self._closed_info is not None:
            return self._closed_info
        self._queue.put(_STOP)
        self._thread.join(timeout)
        if self._thread.is_alive():
            raise TimeoutError(
                f"the bag writer of {str(self.mcap_path)!r} did not drain its queue within {timeout} s; "
                f"{self._queue.qsize()} items left (disk too slow?)"
            )
        if self._error is not None:
            raise self._error
        # topics declared after the stop marker (a late add_topic) still get a channel
        while True:
            try:
                item = self._queue.get_nowait()
            except queue.Empty:
                break
            if item is not _STOP and item[0] == "topic":
                self._register(item[1])
        s = self._stats
        n = s.messages
        start = s.first_log_ns if n else 0  # the earliest log time (not the first written)
        duration = (s.last_log_ns - start) if n else 0
        topics = []
        for t, count in zip(self._topics, self._counts):
            t.info.message_count = count
            topics.append(t.info)
        info = BagInfo(
            starting_time_ns=start,
            duration_ns=duration,
            message_count=n,
            topics=topics,
            files=[FileInfo(self.mcap_name, start, duration, n)],
            custom_data=self._custom_data,
        )
        # rosbag2's mcap storage stores the bag metadata in the file too (a "rosbag2" metadata record)
        self._writer.add_metadata(MCAP_METADATA_NAME, mcap_metadata_record(info))
        self._writer.finish()
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()
        self._fix_start_from_summary(info)
        write_metadata(self.bag_dir, info)
        self._closed_info = info
        return info

    def _fix_start_from_summary(self, info: BagInfo) -> None:
        """Take start and duration from the MCAP Statistics record, the exact min/max of log times."""
        from mcap.reader import make_reader

        with open(self.mcap_path, "rb") as f:
            summary = make_reader(f).get_summary()
        if summary is None or summary.statistics is None or not summary.statistics.message_count:
            return
        st = summary.statistics
        info.starting_time_ns = int(st.message_start_time)
        info.duration_ns = int(st.message_end_time - st.message_start_time)
        info.files = [FileInfo(self.mcap_name, info.starting_time_ns, info.duration_ns, info.message_count)]

