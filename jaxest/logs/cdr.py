"""Vectorised decoding of the fixed-layout ROS 2 messages a log carries (CDR, little endian).

``sensor_msgs/msg/Imu``, ``geometry_msgs/msg/WrenchStamped`` and ``geometry_msgs/msg/Wrench``
hold one variable-length field at most (``header.frame_id``), so every message of a topic
whose frame id has one length has one layout: a batch of them is one ``(n, size)`` byte array,
and each field is a strided view of it. That decodes a message in well under a microsecond,
against 10-45 us for the general, per-message CDR deserialisers (``mcap_ros2``, ``rosbags``).

:func:`decode` returns ``None`` for anything outside the fast path (big-endian or XCDR2
encapsulation, truncated or over-long messages); callers then use a general deserialiser, so
that the fast path only decides the speed, never which messages are accepted.

Layout (OMG CDR, XCDR1, as rclcpp writes it): a 4-byte encapsulation header ``00 01 00 00``,
then the fields with alignment counted from the byte after that header: ``header.stamp``
(int32 sec, uint32 nanosec), ``header.frame_id`` (uint32 length n including the NUL, n bytes),
padding to 8, then float64 fields.

This module imports numpy only.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

#: float64 fields after the header, in order, as (name, count); covariances are skipped.
LAYOUTS: dict[str, tuple[bool, tuple[tuple[str, int], ...]]] = {
    # type name: (has a std_msgs/Header, fields)
    "sensor_msgs/msg/Imu": (True, (("orientation", 4), ("orientation_covariance", 9),
                                   ("angular_velocity", 3), ("angular_velocity_covariance", 9),
                                   ("linear_acceleration", 3),
                                   ("linear_acceleration_covariance", 9))),
    "geometry_msgs/msg/WrenchStamped": (True, (("force", 3), ("torque", 3))),
    "geometry_msgs/msg/Wrench": (False, (("force", 3), ("torque", 3))),
}
_CDR_LE = b"\x00\x01"


class Decoded(NamedTuple):
    """A batch of messages of one type, decoded. Leading axis n (the messages, in order)."""

    stamp_ns: np.ndarray | None  # (n,) int64 header.stamp in ns; None for an unstamped type
    frame_id: list[str] | None  # (n,) header.frame_id; None for an unstamped type
    fields: dict[str, np.ndarray]  # name -> (n, k) float64, every float64 field of LAYOUTS


def _float_fields(rows: np.ndarray, start: int, spec: tuple[tuple[str, int], ...]
                  ) -> dict[str, np.ndarray]:
    n_doubles = sum(k for _, k in spec)
    block = np.ascontiguousarray(rows[:, start:start + 8 * n_doubles]).view("<f8")
    out, j = {}, 0
    for name, k in spec:
        out[name] = block[:, j:j + k].astype(np.float64)
        j += k
    return out


def decode(msgtype: str, datas: Sequence[bytes | memoryview]) -> Decoded | None:
    """Decode ``datas`` (raw CDR messages of ``msgtype``, a key of :data:`LAYOUTS`) at once.

    Returns None when a message falls outside the fast path (see the module docstring); the
    caller then deserialises the batch message by message.
    """
    stamped, spec = LAYOUTS[msgtype]
    n = len(datas)
    body = 8 * sum(k for _, k in spec)
    if n == 0:
        return Decoded(np.zeros(0, np.int64) if stamped else None, [] if stamped else None,
                       {name: np.zeros((0, k)) for name, k in spec})
    lengths = np.fromiter((len(d) for d in datas), np.int64, n)
    if not stamped:
        if (lengths != 4 + body).any():
            return None
        rows = np.frombuffer(b"".join(datas), np.uint8).reshape(n, 4 + body)
        if (rows[:, :2] != np.frombuffer(_CDR_LE, np.uint8)).any():
            return None
        return Decoded(None, None, _float_fields(rows, 4, spec))
    if (lengths < 16).any():
        return None
    name_lens = np.fromiter((int.from_bytes(d[12:16], "little") for d in datas), np.int64, n)
    if (name_lens < 1).any() or (name_lens > lengths).any():
        return None
    stamp = np.zeros(n, np.int64)
    frames: list[str] = [""] * n
    fields = {name: np.zeros((n, k)) for name, k in spec}
    keys = lengths * (1 << 32) + name_lens
    for key in np.unique(keys).tolist():  # one layout per message and frame-id length
        idx = np.flatnonzero(keys == key)
        size, n_len = key >> 32, key & 0xFFFFFFFF
        start = 4 + (12 + n_len + 7) // 8 * 8
        if size != start + body:  # trailing bytes or a truncated message: not this layout
            return None
        rows = np.frombuffer(b"".join(datas[i] for i in idx.tolist()), np.uint8).reshape(-1, size)
        if (rows[:, :2] != np.frombuffer(_CDR_LE, np.uint8)).any():
            return None
        sec = np.ascontiguousarray(rows[:, 4:8]).view("<i4")[:, 0].astype(np.int64)
        nsec = np.ascontiguousarray(rows[:, 8:12]).view("<u4")[:, 0].astype(np.int64)
        stamp[idx] = sec * 1_000_000_000 + nsec
        names = rows[:, 16:16 + n_len]
        if (names[:, -1] != 0).any():
            return None
        if (names == names[0]).all():
            text = bytes(names[0, :-1]).decode("utf-8", "replace")
            for i in idx.tolist():
                frames[i] = text
        else:
            for r, i in enumerate(idx.tolist()):
                frames[i] = bytes(names[r, :-1]).decode("utf-8", "replace")
        for name, arr in _float_fields(rows, start, spec).items():
            fields[name][idx] = arr
    return Decoded(stamp, frames, fields)


def decode_slow(msgtype: str, datas: Sequence[bytes | memoryview], deserialize) -> Decoded:
    """The same result as :func:`decode` through a general deserialiser, message by message:
    ``deserialize(data)`` returns an object with the ROS message's attributes (``mcap_ros2``'s
    or ``rosbags``' classes). Raises what the deserialiser raises, with the message's index in
    ``exc.index``."""
    stamped, spec = LAYOUTS[msgtype]
    n = len(datas)
    stamp = np.zeros(n, np.int64) if stamped else None
    frames: list[str] | None = [] if stamped else None
    fields = {name: np.zeros((n, k)) for name, k in spec}
    for i, d in enumerate(datas):
        try:
            m = deserialize(d)
            if stamped:
                assert stamp is not None and frames is not None
                stamp[i] = int(m.header.stamp.sec) * 1_000_000_000 + int(m.header.stamp.nanosec)
                frames.append(str(m.header.frame_id))
            src = m.wrench if msgtype.endswith("WrenchStamped") else m
            for name, k in spec:
                v = getattr(src, name)
                if k == 3:
                    fields[name][i] = (v.x, v.y, v.z)
                elif k == 4:
                    fields[name][i] = (v.x, v.y, v.z, v.w)
                else:
                    fields[name][i] = np.asarray(v, np.float64).reshape(k)
        except Exception as exc:
            exc.index = i  # type: ignore[attr-defined]
            raise
    return Decoded(stamp, frames, fields)


def encode(msgtype: str, fields: dict[str, np.ndarray], stamp_ns: np.ndarray | None = None,
           frame_id: str = "") -> list[bytes]:
    """The inverse of :func:`decode` for one frame id: ``fields`` as in :class:`Decoded`
    (covariances default to 0), ``stamp_ns`` (n,) int ns for a stamped type. Returns the n
    raw CDR messages (little endian, XCDR1)."""
    stamped, spec = LAYOUTS[msgtype]
    n = len(next(iter(fields.values())))
    doubles = np.concatenate(
        [np.asarray(fields[name], np.float64).reshape(n, k) if name in fields
         else np.zeros((n, k)) for name, k in spec], axis=1)
    head = np.zeros((n, 4), np.uint8)
    head[:, 1] = 1
    if not stamped:
        rows = np.concatenate([head, doubles.astype("<f8").view(np.uint8)], axis=1)
    else:
        name = frame_id.encode() + b"\x00"
        start = 4 + (12 + len(name) + 7) // 8 * 8
        t = np.asarray(stamp_ns, np.int64)
        rows = np.zeros((n, start + doubles.shape[1] * 8), np.uint8)
        rows[:, :4] = head
        rows[:, 4:8] = (t // 1_000_000_000).astype("<i4").reshape(n, 1).view(np.uint8)
        rows[:, 8:12] = (t % 1_000_000_000).astype("<u4").reshape(n, 1).view(np.uint8)
        rows[:, 12:16] = np.full((n, 1), len(name), "<u4").view(np.uint8)
        rows[:, 16:16 + len(name)] = np.frombuffer(name, np.uint8)
        rows[:, start:] = doubles.astype("<f8").view(np.uint8)
    return [r.tobytes() for r in rows]
