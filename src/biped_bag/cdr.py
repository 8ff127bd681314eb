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
"""

from __future__ import annotations

import array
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


def _decode_joint_state(buf) -> JointStateView:
    if buf[:2] != _CDR_LE:
        raise CdrError("not little-endian CDR (encapsulation header)")
    header, off = _header(buf, _HDR)
    off = _align(off, 4)
    (n,) = _U32.unpack_from(buf, off)
    off += 4
    names = []
    for _ in range(n):
        s, off = _string(buf, off)
        names.append(s)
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
