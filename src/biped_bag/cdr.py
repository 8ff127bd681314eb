"""Fast decoding of the graph's per-tick messages from their CDR bytes (raw subscriptions).

Taking a message with rclpy builds the Python message twice over (the class constructor with its
default sub-messages and arrays, then every field again from the C struct): for a ``sensor_msgs/Imu``
that is ~18 us, for a ``JointState`` ~10 us, on every tick, on the critical path of a lockstep tick.
A raw subscription (``raw=True``) hands over the serialized bytes instead, and the decoders here read
them with :mod:`struct` into light read-only views with the attributes the nodes read
(``header.stamp.sec`` / ``.nanosec``, ``header.frame_id``, ``name``, ``position``, ``velocity``,
``effort``; ``orientation.x`` ... ``linear_acceleration_covariance``). The float64 values are the
message's bytes (``array.array('d')`` / Python floats): exactly what the rclpy message would hold.

Only plain little-endian CDR (the encapsulation rmw_fastrtps uses) is decoded here; any other
encapsulation, or bytes that do not parse to the buffer's length (up to its padding), are handed to
``rclpy.serialization.deserialize_message`` (the real message class), so a decoder can only ever be
faster, never different. ``tests/nodes/test_cdr.py`` checks the views against rclpy's messages.

This is the project's one CDR decoder: the nodes' raw subscriptions (:func:`decoder`) and the bag
reader (:mod:`biped_bag.run_reader`) both use it.

The writers (:class:`JointStateWriter`, :class:`ImuWriter`, :class:`ClockWriter`) go the other way for
the simulator's per-tick messages: the CDR bytes of a message whose layout is fixed for the run (names,
array lengths, frame id, covariances), built once, with writable float64 views at the offsets of its
numbers; per tick the node writes the numbers and the stamp and publishes the bytes (rclpy's
``publish(bytes)``: no Python message to fill, no conversion to the C struct, ~3x cheaper per message).
The padding bytes are zeros; ``tests/nodes/test_cdr.py`` checks the bytes against rclpy's own messages.
"""

from __future__ import annotations

import array
import re
import struct
from typing import Callable, NamedTuple

_CDR_LE = b"\x00\x01"
_U32 = struct.Struct("<I")
_STAMP = struct.Struct("<iI")
_D3 = struct.Struct("<3d")
_D4 = struct.Struct("<4d")
_D9 = struct.Struct("<9d")
_HDR = 4  # the encapsulation header; CDR alignment counts from its end


class Time(NamedTuple):
    sec: int
    nanosec: int


class Header(NamedTuple):
    stamp: Time
    frame_id: str


class JointStateView(NamedTuple):
    """The fields of a ``sensor_msgs/JointState`` (read-only)."""

    header: Header
    name: list
    position: array.array
    velocity: array.array
    effort: array.array


class Vector3(NamedTuple):
    x: float
    y: float
    z: float


class Quaternion(NamedTuple):
    x: float
    y: float
    z: float
    w: float


class ImuView(NamedTuple):
    """The fields of a ``sensor_msgs/Imu`` (read-only; the covariances as tuples of 9 floats)."""

    header: Header
    orientation: Quaternion
    orientation_covariance: tuple
    angular_velocity: Vector3
    angular_velocity_covariance: tuple
    linear_acceleration: Vector3
    linear_acceleration_covariance: tuple


class CdrError(ValueError):
    """Bytes that are not plain little-endian CDR of the expected type (another encapsulation, truncated,
    or longer than the message); decode them with ``rclpy.serialization.deserialize_message`` or
    ``mcap_ros2`` instead."""




def _align(off: int, n: int) -> int:
    r = (off - _HDR) % n
    return off + (n - r if r else 0)


def _string(buf, off: int) -> tuple[str, int]:
    off = _align(off, 4)
    (n,) = _U32.unpack_from(buf, off)
    off += 4
    if n == 0 or off + n > len(buf) or buf[off + n - 1] != 0:
        raise CdrError("malformed CDR string (length or terminating NUL)")
    return bytes(buf[off : off + n - 1]).decode("utf-8"), off + n


def _header(buf, off: int) -> tuple[Header, int]:
    sec, nanosec = _STAMP.unpack_from(buf, off)
    frame_id, off = _string(buf, off + 8)
    return Header(Time(sec, nanosec), frame_id), off


def _doubles(buf, off: int) -> tuple[array.array, int]:
    off = _align(off, 4)
    (n,) = _U32.unpack_from(buf, off)
    off += 4
    out = array.array("d")
    if n:
        off = _align(off, 8)
        end = off + 8 * n
        if end > len(buf):
            raise CdrError("truncated float64 sequence")
        out.frombytes(bytes(buf[off:end]))
        off = end
    return out, off


#: Bytes a serialized buffer may hold after its last field (rclpy's serializer leaves 8, the
#: transport pads to a multiple of 4).
_SLACK = 16


def _end(buf, off: int) -> None:
    """The parse must end at the buffer's end, up to :data:`_SLACK` bytes of padding."""
    if not (0 <= len(buf) - off <= _SLACK):
        raise CdrError("bytes do not parse to the buffer length")


def decode_joint_state(buf) -> JointStateView:
    """The :class:`JointStateView` of a CDR-serialized ``sensor_msgs/JointState``.

    Raises
    ------
    CdrError
        For another encapsulation than little-endian CDR, or bytes that do not parse to their length.
    """
    try:
        return _decode_joint_state(buf)
    except (struct.error, UnicodeDecodeError, IndexError) as exc:
        raise CdrError(f"not a little-endian CDR sensor_msgs/JointState ({exc})") from None


#: Layouts of the JointState messages seen last: ``(bytes from the frame id to the end of the names,
#: frame id, names)``. A topic's messages repeat those bytes (only the stamp and the numbers change), and
#: the same bytes at the same offset parse to the same strings, so a match skips parsing them.
_JS_LAYOUTS: list = []
_JS_MAX_LAYOUTS = 8
_NAMES_AT = _HDR + 8  # the frame id follows the stamp


def _decode_joint_state(buf) -> JointStateView:
    if buf[:2] != _CDR_LE:
        raise CdrError("not little-endian CDR (encapsulation header)")
    for prefix, frame_id, names in _JS_LAYOUTS:
        end = _NAMES_AT + len(prefix)
        if buf[_NAMES_AT:end] == prefix:
            sec, nanosec = _STAMP.unpack_from(buf, _HDR)
            header, off, names = Header(Time(sec, nanosec), frame_id), end, list(names)
            break
    else:
        header, off = _header(buf, _HDR)
        off = _align(off, 4)
        (n,) = _U32.unpack_from(buf, off)
        off += 4
        names = []
        for _ in range(n):
            s, off = _string(buf, off)
            names.append(s)
        if len(_JS_LAYOUTS) >= _JS_MAX_LAYOUTS:
            _JS_LAYOUTS.pop(0)
        _JS_LAYOUTS.append((bytes(buf[_NAMES_AT:off]), header.frame_id, tuple(names)))
    position, off = _doubles(buf, off)
    velocity, off = _doubles(buf, off)
    effort, off = _doubles(buf, off)
    _end(buf, off)
    return JointStateView(header, names, position, velocity, effort)


def decode_imu(buf) -> ImuView:
    """The :class:`ImuView` of a CDR-serialized ``sensor_msgs/Imu`` (raises :class:`CdrError` like
    :func:`decode_joint_state`)."""
    try:
        return _decode_imu(buf)
    except (struct.error, UnicodeDecodeError, IndexError) as exc:
        raise CdrError(f"not a little-endian CDR sensor_msgs/Imu ({exc})") from None


def _decode_imu(buf) -> ImuView:
    if buf[:2] != _CDR_LE:
        raise CdrError("not little-endian CDR (encapsulation header)")
    header, off = _header(buf, _HDR)
    off = _align(off, 8)
    q = Quaternion(*_D4.unpack_from(buf, off))
    oc = _D9.unpack_from(buf, off + 32)
    w = Vector3(*_D3.unpack_from(buf, off + 104))
    wc = _D9.unpack_from(buf, off + 128)
    a = Vector3(*_D3.unpack_from(buf, off + 200))
    ac = _D9.unpack_from(buf, off + 224)
    _end(buf, off + 296)
    return ImuView(header, q, oc, w, wc, a, ac)


# --- writers: fixed-layout messages refilled in place -----------------------------------------------------


class _Writer:
    """A growing CDR buffer (the encapsulation header first) with the helpers the writers build with."""

    def __init__(self):
        self._buf = bytearray(b"\x00\x01\x00\x00")  # little-endian CDR, no options

    def _pad(self, n: int) -> None:
        self._buf += bytes(_align(len(self._buf), n) - len(self._buf))

    def _u32(self, v: int) -> None:
        self._pad(4)
        self._buf += _U32.pack(v)

    def _string(self, text: str) -> None:
        raw = text.encode("utf-8") + b"\x00"
        self._u32(len(raw))
        self._buf += raw

    def _header(self, frame_id: str) -> None:
        self._buf += bytes(8)  # stamp: sec, nanosec (written per message)
        self._string(frame_id)

    def _doubles(self, n: int, *, sequence: bool) -> int:
        """Room for n float64 (a sequence: its length first); returns the offset of the first."""
        if sequence:
            self._u32(n)
        if not n:
            return len(self._buf)
        self._pad(8)
        off = len(self._buf)
        self._buf += bytes(8 * n)
        return off

    def _view(self, off: int, n: int):
        import numpy as np

        return np.frombuffer(self._buf, dtype=np.float64, count=n, offset=off)

    def _done(self) -> None:
        self._pad(4)  # the transport's granularity
        self._buf = bytearray(self._buf)  # no further growth: the views below stay valid

    def to_bytes(self, stamp_ns: int | None = None) -> bytes:
        """The message's CDR bytes, with ``header.stamp`` set to ``stamp_ns`` (ns) when given."""
        if stamp_ns is not None:
            _STAMP.pack_into(self._buf, _HDR, *divmod(int(stamp_ns), 1_000_000_000))
        return bytes(self._buf)


class JointStateWriter(_Writer):
    """CDR bytes of a ``sensor_msgs/JointState`` with fixed ``names``, array lengths and ``frame_id``.

    Attributes
    ----------
    position, velocity, effort : (n,) float64 arrays
        Writable views into the bytes (length ``n_position`` ... ; empty arrays for length 0).
    """

    def __init__(self, names, n_position: int, n_velocity: int, n_effort: int, frame_id: str = ""):
        super().__init__()
        self._header(frame_id)
        self._u32(len(names))
        for name in names:
            self._string(name)
        offs = [(self._doubles(n, sequence=True), n) for n in (n_position, n_velocity, n_effort)]
        self._done()
        self.position, self.velocity, self.effort = (self._view(off, n) for off, n in offs)


class ImuWriter(_Writer):
    """CDR bytes of a ``sensor_msgs/Imu`` with a fixed ``frame_id`` and covariances ((9,) row-major each).

    Attributes
    ----------
    orientation : (4,) float64 array
        x, y, z, w (writable view into the bytes); likewise ``angular_velocity`` and
        ``linear_acceleration`` (3,).
    """

    def __init__(self, frame_id: str, orientation_covariance, angular_velocity_covariance, linear_acceleration_covariance):
        super().__init__()
        self._header(frame_id)
        offs = []
        for n in (4, 3, 3):  # orientation, angular velocity, linear acceleration, each with its covariance
            offs += [(self._doubles(n, sequence=False), n), (self._doubles(9, sequence=False), 9)]
        self._done()
        v = [self._view(off, n) for off, n in offs]
        self.orientation, self.angular_velocity, self.linear_acceleration = v[0], v[2], v[4]
        for view, cov in zip((v[1], v[3], v[5]), (orientation_covariance, angular_velocity_covariance, linear_acceleration_covariance)):
            view[:] = cov


class ClockWriter(_Writer):
    """CDR bytes of a ``rosgraph_msgs/Clock`` (its one field is the time: :meth:`to_bytes` sets it)."""

    def __init__(self):
        super().__init__()
        self._buf += bytes(8)
        self._done()


#: ``msg_type`` -> decoder of its CDR bytes (the inner functions: the wrapper's error translation
#: would cost a frame per tick, and :func:`decoder` catches the raw errors itself).
DECODERS: dict[str, Callable] = {
    "sensor_msgs/msg/JointState": _decode_joint_state,
    "sensor_msgs/msg/Imu": _decode_imu,
}


def decoder(msg_type: str, msg_class: type) -> Callable | None:
    """``decode(raw bytes) -> message view`` for ``msg_type`` (None when there is no fast decoder):
    any other encapsulation or malformed bytes give the real message from rclpy's deserializer."""
    fast = DECODERS.get(msg_type)
    if fast is None:
        return None
    from rclpy.serialization import deserialize_message

    def decode(raw):
        try:
            return fast(raw)
        except (CdrError, struct.error, UnicodeDecodeError, IndexError):
            return deserialize_message(raw, msg_class)

    return decode


# --- exact length of any message, from its definition -------------------------------------------------------

_PRIMITIVE_SIZE = {
    "bool": 1, "byte": 1, "char": 1, "int8": 1, "uint8": 1, "int16": 2, "uint16": 2, "int32": 4, "uint32": 4,
    "float32": 4, "int64": 8, "uint64": 8, "float64": 8,
}
_FIELD_RE = re.compile(r"^([A-Za-z][\w/]*)(<=\d+)?(\[(<=)?(\d*)\])?\s+([a-z][a-z0-9_]*)(\s.*)?$")


def _parse_definitions(type_name: str, text: str) -> dict[str, list[tuple[str, str | None, int | None]]]:
    """``{pkg/Type: [(field type, array kind, fixed size), ...]}`` of a full ``ros2msg`` definition (the
    schema text of :func:`biped_bag.format.message_definition`). Array kind: None, ``"fixed"`` or
    ``"seq"`` (unbounded or bounded sequence). Constants (``TYPE NAME=VALUE``) and comments are skipped."""
    pkg, _, name = type_name.split("/")
    blocks = re.split(r"^={80}\nMSG: ", text, flags=re.MULTILINE)
    defs: dict[str, list] = {}
    for i, block in enumerate(blocks):
        if i == 0:
            full, body = f"{pkg}/{name}", block
        else:
            head, _, body = block.partition("\n")
            full = head.strip()
        own_pkg = full.split("/")[0]
        fields = []
        for raw in body.splitlines():
            line = raw.split("#", 1)[0].strip()
            if not line:
                continue
            m = _FIELD_RE.match(line)
            if m is None or (m.group(7) or "").lstrip().startswith("=") or "=" in line.split()[1]:
                continue  # a constant, or not a field line
            ftype = m.group(1)
            if ftype not in _PRIMITIVE_SIZE and ftype not in ("string", "wstring") and "/" not in ftype:
                ftype = f"{own_pkg}/{ftype}"
            kind = None if m.group(3) is None else ("fixed" if m.group(5) and not m.group(4) else "seq")
            size = int(m.group(5)) if kind == "fixed" else None
            fields.append((ftype, kind, size))
        defs[full] = fields
    return defs


def message_length(buf, type_name: str, definition: str) -> int:
    """The exact byte length (encapsulation header included) of the little-endian CDR message of type
    ``type_name`` at the start of ``buf``, found by walking its fields as the definition lays them out.

    Raises
    ------
    CdrError
        For another encapsulation, a ``wstring`` field, or bytes shorter than the message.
    """
    if bytes(buf[:2]) != _CDR_LE:
        raise CdrError(f"{type_name}: not little-endian CDR (encapsulation header {bytes(buf[:2])!r})")
    defs = _parse_definitions(type_name, definition)
    n = len(buf)

    def need(off: int) -> None:
        if off > n:
            raise CdrError(f"{type_name}: the bytes end at {n}, inside the message (offset {off})")

    def count(off: int) -> tuple[int, int]:
        off = _align(off, 4)
        need(off + 4)
        return _U32.unpack_from(buf, off)[0], off + 4

    def one(ftype: str, off: int) -> int:
        size = _PRIMITIVE_SIZE.get(ftype)
        if size is not None:
            off = _align(off, size) + size
        elif ftype == "string":
            k, off = count(off)
            off += k
        elif ftype == "wstring":
            raise CdrError(f"{type_name}: wstring fields are not supported")
        else:
            off = walk(ftype, off)
        need(off)
        return off

    def walk(full: str, off: int) -> int:
        fields = defs.get(full)
        if fields is None:
            raise CdrError(f"{type_name}: no definition of the nested type {full}")
        if not fields:
            return off + 1  # an empty message is one uint8 in the IDL
        for ftype, kind, fixed in fields:
            if kind is None:
                off = one(ftype, off)
                continue
            if kind == "fixed":
                k = fixed or 0
            else:
                k, off = count(off)
            size = _PRIMITIVE_SIZE.get(ftype)
            if size is not None and k:
                off = _align(off, size) + k * size  # a primitive array: aligned once, then packed
                need(off)
            else:
                for _ in range(k):
                    off = one(ftype, off)
        return off

    return walk(type_name.replace("/msg/", "/"), _HDR)


def exact_bytes(buf, type_name: str, definition: str) -> bytes:
    """``buf`` cut to its message (:func:`message_length`) and zero-padded to a multiple of 4 bytes, the
    layout DDS delivers. ``rclpy.serialization.serialize_message`` returns the serializer's *estimated*
    size, i.e. the message followed by up to a few dozen bytes of uninitialized memory, which strict
    readers (``rosbags``) reject as a size mismatch."""
    end = message_length(buf, type_name, definition)
    return bytes(buf[:end]) + b"\x00" * (-(end - _HDR) % 4)


def serialize(msg, type_name: str | None = None) -> bytes:
    """CDR bytes of an rclpy message, exactly the message (:func:`exact_bytes` of ``serialize_message``)."""
    from rclpy.serialization import serialize_message

    from biped_bag.format import message_definition

    if type_name is None:
        type_name = f"{type(msg).__module__.split('.')[0]}/msg/{type(msg).__name__}"
    return exact_bytes(serialize_message(msg), type_name, message_definition(type_name))


# --- the sim time of a message, for sim-time recording ----------------------------------------------------------


CLOCK_TYPE = "rosgraph_msgs/msg/Clock"


def _stamp_at(buf, off: int) -> int | None:
    """``sec * 1e9 + nanosec`` of the ``builtin_interfaces/Time`` at ``off``; None if short or not positive."""
    if len(buf) < off + 8 or bytes(buf[:2]) != _CDR_LE:
        return None
    sec, nanosec = _STAMP.unpack_from(buf, off)
    ns = sec * 1_000_000_000 + nanosec
    return ns if ns > 0 else None


def stamp_reader(type_name: str, definition: str) -> Callable | None:
    """``read(cdr bytes) -> ns | None``: the time a message carries, read from its bytes without decoding it.

    * a type whose first field is ``std_msgs/Header`` (JointState, Imu, DiagnosticArray, ...): its
      ``header.stamp``;
    * ``rosgraph_msgs/Clock``: its time (other types that start with a bare ``builtin_interfaces/Time``,
      ``rcl_interfaces/Log`` and ``ParameterEvent``, carry their node's clock, the wall time here: None);
    * a type whose first field is a sequence of such messages (``visualization_msgs/MarkerArray``): the
      stamp of the first element (None for an empty sequence);
    * any other type: None (no reader). The reader gives None too for a zero (unset) stamp.
    """
    defs = _parse_definitions(type_name, definition)
    fields = defs.get(type_name.replace("/msg/", "/")) or []
    if not fields:
        return None
    ftype, kind, _ = fields[0]
    if kind is None and (ftype == "std_msgs/Header" or (ftype == "builtin_interfaces/Time" and type_name == CLOCK_TYPE)):
        return lambda buf: _stamp_at(buf, _HDR)
    if kind == "seq":
        inner = defs.get(ftype) or []
        if inner and inner[0][0] == "std_msgs/Header" and inner[0][1] is None:

            def first_element(buf):
                if len(buf) < _HDR + 4 or not _U32.unpack_from(buf, _HDR)[0]:
                    return None
                return _stamp_at(buf, _HDR + 4)

            return first_element
    return None
