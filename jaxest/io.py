"""Log I/O: read and write the MCAP logs of ``LOG_FORMAT.md`` (the contract with other tools).

Reading (:func:`read_log`) turns an input log into a :class:`Log` of plain numpy arrays with a
leading axis ``T`` (one entry per ``/plan`` message, the filter's steps). Writing covers input
logs (:func:`write_log`, for the simulator) and the ``/estimate`` output of ``jaxest filter``
(:func:`write_estimate`). Every file is written atomically (:func:`atomic_path`).

Contract summary (LOG_FORMAT.md is the authority):

* topics ``/plan`` (``jaxest.Plan``), ``/imu`` (``jaxest.Imu``), ``/ft/right`` and ``/ft/left``
  (``jaxest.Wrench``), ``/truth`` (``jaxest.Truth``); channels ``message_encoding="json"``,
  schemas ``encoding="jsonschema"``. ROS 2 ``cdr`` encodings of ``sensor_msgs/msg/Imu`` on
  ``/imu`` and ``geometry_msgs/msg/WrenchStamped`` on ``/ft/*`` are accepted as well;
* ``log_time`` is the sample time in integer ns, strictly increasing within a channel;
* SI units; a non-finite sensor sample (``NaN``, ``Infinity``, ``-Infinity``, ``null``) is a
  missing sample, not an error; anything else that breaks the contract raises
  :class:`LogFormatError` naming the file, the topic, the first offending message (index,
  ``log_time`` in ns and s) and the field.

Alignment: a sensor message belongs to the last ``/plan`` step at or before its ``log_time``
(``np.searchsorted(t_plan, t_sensor, side="right") - 1``). Messages before the first step are
dropped (counted in :attr:`Log.dropped`). Non-finite samples are skipped (counted in
:attr:`Log.skipped`) before alignment, and so are finite samples beyond the plausibility limits
:data:`SENSOR_LIMITS` (counted in :attr:`Log.implausible`); of several finite samples in one
step the latest is used and the others are counted in :attr:`Log.merged`. A step without a
usable sample holds NaN and its mask is False.

Performance: the MCAP records are framed here with :mod:`struct` (the ``mcap`` package parses
schema, channel and metadata records; its per-message readers cost 3-6 us a message, more than
the JSON decode) and messages are decoded in batches (:data:`_BATCH` per channel) that go
straight into numpy blocks, so memory stays bounded by the output arrays plus one batch.

This module imports numpy, ``mcap`` and (optionally) ``orjson`` and ``mcap_ros2``; never JAX.
"""

from __future__ import annotations

import contextlib
import gc
import io as _stdio
import json
import math
import os
import re
import struct
import tempfile
import zlib
from collections.abc import Callable, Iterator, Mapping, Sequence
from array import array
from itertools import chain
from operator import itemgetter
from types import ModuleType
from typing import Any, NamedTuple, cast

import numpy as np

from jaxest.schema import (  # noqa: F401  (the contract's tables, also io's names)
    CONTACT_ROBOT_KEYS,
    ESTIMATE_FIELDS,
    IMU_FIELDS,
    LOLA_ROBOT,
    PLAN_FIELDS,
    SWITCH_FIELDS,
    TRUTH_FIELDS,
    WRENCH_FIELDS,
    Fields,
)

_orjson: ModuleType | None
try:  # optional fast JSON; the standard library is the fallback (and reads NaN/Infinity tokens)
    import orjson as _orjson
except ImportError:  # pragma: no cover - exercised only without orjson
    _orjson = None

__all__ = [
    "LOLA_ROBOT",
    "Log",
    "LogFormatError",
    "Truth",
    "atomic_path",
    "read_log",
    "read_topics",
    "write_estimate",
    "write_json",
    "write_log",
]

# ----------------------------------------------------------------------------------------------
# The contract's tables (jaxest.schema) and the topics that carry them
# ----------------------------------------------------------------------------------------------
class _Spec(NamedTuple):
    """One contract topic: its JSON schema name, fields, and accepted ROS 2 schema names."""

    topic: str
    schema: str
    fields: Fields
    prefix: str  # prefix of the Log field names ("" for the plan)
    finite_required: bool  # True for /plan (not a sensor): non-finite is an error
    ros_schemas: tuple[str, ...]


_SPECS: dict[str, _Spec] = {
    s.topic: s
    for s in (
        _Spec("/plan", "jaxest.Plan", PLAN_FIELDS, "", True, ()),
        _Spec("/imu", "jaxest.Imu", IMU_FIELDS, "imu_", False, ("sensor_msgs/msg/Imu",)),
        _Spec(
            "/ft/right",
            "jaxest.Wrench",
            WRENCH_FIELDS,
            "ft_right_",
            False,
            ("geometry_msgs/msg/WrenchStamped", "geometry_msgs/msg/Wrench"),
        ),
        _Spec(
            "/ft/left",
            "jaxest.Wrench",
            WRENCH_FIELDS,
            "ft_left_",
            False,
            ("geometry_msgs/msg/WrenchStamped", "geometry_msgs/msg/Wrench"),
        ),
        _Spec("/truth", "jaxest.Truth", TRUTH_FIELDS, "", False, ()),
    )
}
_SENSOR_TOPICS = ("/imu", "/ft/right", "/ft/left", "/truth")

#: Plausibility limits of sensor samples, SI units, per topic and field. For a vector field the
#: limit is the largest plausible absolute value of a component; for ``orientation`` it is the
#: largest plausible deviation of the quaternion's norm from 1. A finite sample beyond a limit
#: (an IMU saturating, a wrench of meganewtons, a zeroed quaternion) is skipped like a
#: non-finite one and counted in :attr:`Log.implausible`. The values sit below the ranges of
#: the common sensors (gyroscopes of +-1000 or +-2000 deg/s = 17.5 or 34.9 rad/s,
#: accelerometers of +-8 or +-16 g = 78 or 157 m/s^2), so that their saturation is caught, and
#: far above what a walking biped's torso and ankles see (LOLA, 61 kg: below 3 rad/s, 2 g,
#: 1.5 kN and 300 N m). ``read_log(limits=...)`` replaces them ({} turns the check off).
SENSOR_LIMITS: dict[str, dict[str, float]] = {
    "/imu": {"orientation": 0.1, "angular_velocity": 15.0, "linear_acceleration": 60.0},
    "/ft/right": {"force": 2.0e4, "torque": 2.0e3},
    "/ft/left": {"force": 2.0e4, "torque": 2.0e3},
}
#: Plausibility limits of ``/plan`` values: the largest absolute value of any component, SI
#: units (positions in the stance-foot frame T [m], velocities [m/s], accelerations [m/s^2],
#: angles [rad], rates [rad/s], angular accelerations [rad/s^2]). They are two orders of
#: magnitude above anything a walking biped plans (the sample logs stay below 0.9 m, 2.4 m/s,
#: 1.7 m/s^2, 0.01 rad), so only corrupt values or wrong units (mm for m) exceed them. The
#: plan is not a sensor, so a step cannot be skipped: a log that exceeds them is refused.
PLAN_LIMITS: dict[str, float] = {
    "com_position": 100.0, "com_velocity": 100.0, "com_acceleration": 1000.0,
    "right_foot_position": 100.0, "right_foot_velocity": 100.0,
    "left_foot_position": 100.0, "left_foot_velocity": 100.0,
    "torso_tilt": 10.0, "torso_tilt_rate": 100.0, "torso_tilt_acceleration": 1.0e4,
    "foot_tilt_correction": 10.0, "foot_tilt_correction_rate": 100.0,
    "foot_height_correction": 10.0, "switch_shift": 100.0,
}
#: [s] A gap longer than this between usable samples of a sensor topic is a dropout, and a gap
#: between ``/plan`` messages longer than ``PLAN_GAP_FACTOR`` times the median step is a plan
#: gap; both are reported in :attr:`Log.warnings`. (The filter pipeline also stops re-using a
#: held IMU sample once it is older than this, see :func:`jaxest.pipeline.steps_from_log`.)
DROPOUT_S = 0.1
PLAN_GAP_FACTOR = 10.0

_BATCH = 8192  # messages decoded at once per channel (bounds memory, amortises numpy calls)


# ----------------------------------------------------------------------------------------------
# Containers
# ----------------------------------------------------------------------------------------------
class Truth(NamedTuple):
    """``/truth`` aligned to the plan steps (synthetic logs only). Leading axis T.

    States follow LOG_FORMAT.md: ``x_V = (phi_V, z_V, y_V, dphi_V, dz_V, dy_V)`` and
    ``x_S = (phi_S, z_S, x_S, dphi_S, dz_S, dx_S)`` [rad, m, m, rad/s, m/s, m/s].
    """

    x_V: np.ndarray  # (T, 6) true front-view state
    x_S: np.ndarray  # (T, 6) true side-view state
    com_position: np.ndarray  # (T, 3) m, true COM in I
    com_velocity: np.ndarray  # (T, 3) m/s, true COM velocity in I
    external_force: np.ndarray  # (T, 3) N, unplanned force at the COM, in I
    mask: np.ndarray  # (T,) bool, True where the step received a finite /truth message


class Log(NamedTuple):
    """An input log aligned to the filter's steps (one step per ``/plan`` message).

    All arrays are numpy, float64 unless noted, with leading axis T = number of plan steps,
    SI units, plan quantities in the planning frame T. Sensor arrays hold NaN on steps whose
    mask is False (no usable sample in that step).
    """

    path: str  # the file that was read
    t_ns: np.ndarray  # (T,) int64, plan log_time in ns, exactly as in the file (absolute)
    t: np.ndarray  # (T,) s, t_ns / 1e9 (absolute, not shifted to zero)
    dt: np.ndarray  # (T,) s, dt[k] = t[k] - t[k-1]; dt[0] = dt[1] (0.0 when T == 1)
    # --- /plan (jaxest.Plan), names as in LOG_FORMAT.md ---
    com_position: np.ndarray  # (T, 3) m, planned COM r_COM
    com_velocity: np.ndarray  # (T, 3) m/s
    com_acceleration: np.ndarray  # (T, 3) m/s^2
    right_foot_position: np.ndarray  # (T, 3) m, node point E
    right_foot_velocity: np.ndarray  # (T, 3) m/s
    left_foot_position: np.ndarray  # (T, 3) m, node point F
    left_foot_velocity: np.ndarray  # (T, 3) m/s
    torso_tilt: np.ndarray  # (T, 2) rad, (beta_V, beta_S)
    torso_tilt_rate: np.ndarray  # (T, 2) rad/s
    torso_tilt_acceleration: np.ndarray  # (T, 2) rad/s^2
    torso_yaw: np.ndarray  # (T,) rad, phi_z of the IMU frame relative to I
    foot_tilt_correction: np.ndarray  # (T, 4) rad, (alpha_rV, alpha_lV, alpha_rS, alpha_lS)
    foot_tilt_correction_rate: np.ndarray  # (T, 4) rad/s
    foot_height_correction: np.ndarray  # (T, 2) m, (dr_E3, dr_F3)
    switch: np.ndarray  # (T,) bool, stance_switch non-null on that step
    switch_shift: np.ndarray  # (T, 2) m, Delta r_T (dx, dy) in I before the switch; 0 if none
    switch_yaw: np.ndarray  # (T,) rad, dphi_z of the switch; 0 if none
    # --- /imu (jaxest.Imu or sensor_msgs/msg/Imu) ---
    imu_orientation: np.ndarray  # (T, 4) quaternion (x, y, z, w)
    imu_angular_velocity: np.ndarray  # (T, 3) rad/s, IMU frame
    imu_linear_acceleration: np.ndarray  # (T, 3) m/s^2, specific force, IMU frame
    imu_mask: np.ndarray  # (T,) bool, True where the step received a finite IMU sample
    # --- /ft/right, /ft/left (jaxest.Wrench or geometry_msgs/msg/WrenchStamped), in T ---
    ft_right_force: np.ndarray  # (T, 3) N at point K
    ft_right_torque: np.ndarray  # (T, 3) N m about K
    ft_right_mask: np.ndarray  # (T,) bool (all False when the topic is absent)
    ft_left_force: np.ndarray  # (T, 3) N at point L
    ft_left_torque: np.ndarray  # (T, 3) N m about L
    ft_left_mask: np.ndarray  # (T,) bool (all False when the topic is absent)
    # --- /truth ---
    truth: Truth | None  # None when the log has no /truth
    # --- metadata and bookkeeping ---
    robot: dict[str, float]  # jaxest.robot as floats, LOLA table F.1 for missing keys
    robot_missing: tuple[str, ...]  # keys of jaxest.robot that fell back to table F.1
    source: str | None  # jaxest.log "source": "sim" | "real" (None when not given)
    scenario: str | None  # jaxest.log "scenario" (None when not given)
    metadata: dict[str, dict[str, str]]  # every metadata record, by name
    topics: tuple[str, ...]  # contract topics present in the log
    skipped: dict[str, int]  # per sensor topic: non-finite samples skipped
    merged: dict[str, int]  # per sensor topic: finite samples superseded in the same step
    dropped: dict[str, int]  # per sensor topic: samples before the first plan step
    implausible: dict[str, int]  # per sensor topic: finite samples beyond SENSOR_LIMITS, skipped
    warnings: tuple[str, ...]  # human-readable notes on all of the above

    def plan(self) -> dict[str, np.ndarray]:
        """The plan as the estimator and the gait generator hold it: a dict of the
        ``/plan`` fields and the switch arrays (:func:`jaxest.schema.plan_shapes`)."""
        return {name: getattr(self, name) for name in _PLAN_NAMES}

    def imu(self) -> dict[str, np.ndarray]:
        """The IMU samples as a dict of :data:`IMU_FIELDS` (NaN where ``imu_mask`` is False)."""
        return {name: getattr(self, f"imu_{name}") for name, _ in IMU_FIELDS}


_PLAN_NAMES = tuple(name for name, _ in (*PLAN_FIELDS, *SWITCH_FIELDS))


class LogFormatError(ValueError):
    """A log breaks LOG_FORMAT.md. The message names file, topic, message (time) and field.

    Attributes ``path``, ``topic``, ``index`` (message number within its channel, from 0),
    ``log_time_ns`` and ``field`` hold the same facts for programs (None where not applicable).
    """

    def __init__(
        self,
        path: str,
        reason: str = "the log breaks LOG_FORMAT.md",
        topic: str | None = None,
        index: int | None = None,
        log_time_ns: int | None = None,
        field: str | None = None,
    ) -> None:
        self.path, self.reason, self.topic = path, reason, topic
        self.index, self.log_time_ns, self.field = index, log_time_ns, field
        super().__init__(_error_text(path, reason, topic, index, log_time_ns, field))

    def __reduce__(self):  # keep pickling (multiprocessing) working with the keyword fields
        return (
            type(self),
            (self.path, self.reason, self.topic, self.index, self.log_time_ns, self.field),
        )


def _seconds(ns: int) -> str:
    """Integer ns as exact decimal seconds with 9 digits (no float rounding)."""
    sign, ns = ("-", -ns) if ns < 0 else ("", ns)
    return f"{sign}{ns // 1_000_000_000}.{ns % 1_000_000_000:09d}"


def _error_text(
    path: str,
    reason: str,
    topic: str | None,
    index: int | None,
    log_time_ns: int | None,
    field: str | None,
) -> str:
    """``"<path>: topic '<t>', message #<i> at log_time <ns> ns (<s> s), field '<f>': <why>"``.

    Parts that do not apply are left out.
    """
    parts = []
    if topic is not None:
        parts.append(f"topic {topic!r}")
    if index is not None or log_time_ns is not None:
        msg = "message" if index is None else f"message #{index}"
        if log_time_ns is not None:
            msg += f" at log_time {int(log_time_ns)} ns ({_seconds(int(log_time_ns))} s)"
        parts.append(msg)
    if field is not None:
        parts.append(f"field {field!r}")
    where = f"{path}: " + ", ".join(parts) if parts else str(path)
    return f"{where}: {reason}"


# ----------------------------------------------------------------------------------------------
# MCAP framing (reading)
# ----------------------------------------------------------------------------------------------
_MAGIC = b"\x89MCAP0\r\n"
_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 1, 2, 3, 4, 5, 6
_OP_METADATA, _OP_DATA_END = 0x0C, 0x0F
_REC = struct.Struct("<BQ")  # opcode, record length
_MSG = struct.Struct("<HIQQ")  # channel id, sequence, log_time, publish_time
_CHUNK_HEAD = struct.Struct("<QQQII")  # start, end, uncompressed size, crc, compression len


def _parse_with_mcap(kind: Any, payload: bytes) -> Any:
    """Parse one Schema/Channel/Metadata record body with the ``mcap`` package's reader."""
    from mcap.data_stream import ReadDataStream

    return kind.read(ReadDataStream(_stdio.BytesIO(payload)))


def _decompress(path: str, payload: bytes) -> bytes:
    """Chunk record body -> the decompressed records it holds (CRC checked when present)."""
    start, end, size, crc, clen = _CHUNK_HEAD.unpack_from(payload, 0)
    compression = bytes(payload[32 : 32 + clen]).decode("utf-8")
    (dlen,) = struct.unpack_from("<Q", payload, 32 + clen)
    data = payload[40 + clen : 40 + clen + dlen]
    if len(data) != dlen:
        raise LogFormatError(path, "corrupted MCAP file: chunk shorter than its length field")
    if compression not in ("zstd", "lz4", ""):
        raise LogFormatError(path, f"unsupported chunk compression {compression!r}")
    try:
        if compression == "zstd":
            import zstandard

            data = zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
        elif compression == "lz4":
            import lz4.frame

            data = lz4.frame.decompress(data)
    except Exception as exc:  # zstandard.ZstdError, lz4's RuntimeError
        raise LogFormatError(
            path, f"corrupted MCAP file: {compression} chunk cannot be decompressed ({exc})"
        ) from exc
    if len(data) != size:
        raise LogFormatError(path, "corrupted MCAP file: chunk size does not match its header")
    if crc != 0 and zlib.crc32(data) != crc:
        raise LogFormatError(path, "corrupted MCAP file: chunk CRC mismatch")
    return data


def _iter_top_records(path: str, f: Any, size: int) -> Iterator[tuple[int, bytes]]:
    """Yield ``(opcode, body)`` of every top-level record up to the footer; check framing.

    Raises LogFormatError for a file that is not MCAP, is truncated, or whose data-section CRC
    (DataEnd record) does not match.
    """
    magic = f.read(8)
    if magic != _MAGIC:
        raise LogFormatError(path, "not an MCAP file (bad magic bytes at the start)")
    crc = zlib.crc32(magic)
    pos = 8
    while True:
        head = f.read(9)
        if len(head) < 9:
            raise LogFormatError(path, "truncated MCAP file: ends without a footer record")
        op, length = _REC.unpack(head)
        if length > size - pos - 9:
            raise LogFormatError(
                path, f"truncated or corrupted MCAP file: record at byte {pos} overruns the file"
            )
        body = f.read(length)
        if op == _OP_DATA_END and length >= 4:
            (want,) = struct.unpack_from("<I", body, 0)
            if want != 0 and want != crc:
                raise LogFormatError(path, "corrupted MCAP file: data section CRC mismatch")
        crc = zlib.crc32(body, zlib.crc32(head, crc))
        pos += 9 + length
        yield op, body
        if op == _OP_FOOTER:
            if f.read(8) != _MAGIC:
                raise LogFormatError(path, "truncated or corrupted MCAP file: bad closing magic")
            return


class _Scan(NamedTuple):
    """What a pass over the file collected (internal)."""

    channels: dict[int, Any]  # channel id -> mcap.records.Channel
    schemas: dict[int, Any]  # schema id -> mcap.records.Schema
    blocks: dict[int, list]  # channel id -> list of _Block (contract topics only)
    counts: dict[int, int]  # channel id -> messages seen
    metadata: dict[str, dict[str, str]]


class _Block(NamedTuple):
    """A decoded batch of one channel's messages (internal)."""

    t_ns: np.ndarray  # (n,) int64
    cols: dict[str, np.ndarray]  # field -> (n,) or (n, k) float64
    valid: np.ndarray  # (n,) bool, all fields finite
    switch: np.ndarray | None  # plan only: (n,) bool
    shift: np.ndarray | None  # plan only: (n, 2)
    yaw: np.ndarray | None  # plan only: (n,)


def _scan(path: str) -> _Scan:
    """One pass over the file: frame records, decode contract topics batch by batch."""
    from mcap.exceptions import McapError
    from mcap.records import Channel, Metadata, Schema

    channels: dict[int, Any] = {}
    schemas: dict[int, Any] = {}
    pend: dict[int, list] = {}  # contract channels: [times, datas, may hold JSON booleans]
    blocks: dict[int, list] = {}
    counts: dict[int, int] = {}
    last_t: dict[int, int] = {}
    decoders: dict[int, Callable] = {}
    metadata: dict[str, dict[str, str]] = {}
    in_summary = False

    def flush(cid: int) -> None:
        times, datas, suspect = pend[cid]
        if not times:
            return
        pend[cid] = [[], [], False]
        ch = channels[cid]
        t = np.asarray(times, dtype=np.int64) if max(times) < 2**63 else None
        if t is None:
            raise LogFormatError(path, "log_time does not fit in int64", ch.topic, counts[cid])
        start = counts[cid]
        if cid not in decoders:
            decoders[cid] = _make_decoder(path, ch, schemas, start, int(t[0]))
        bad = _first_time_violation(t, last_t.get(cid))
        stop = len(t) if bad is None else bad
        if stop:
            blocks[cid].append(decoders[cid](t[:stop], datas[:stop], start, suspect))
        if bad is not None:
            prev = int(t[bad - 1]) if bad else last_t[cid]
            what = "duplicated" if int(t[bad]) == prev else "decreasing"
            raise LogFormatError(
                path,
                f"log_time not strictly increasing within the channel ({what}; previous "
                f"message at {prev} ns)",
                ch.topic,
                start + bad,
                int(t[bad]),
                "log_time",
            )
        last_t[cid] = int(t[-1])
        counts[cid] = start + len(t)

    def on_channel(ch: Any) -> None:
        if ch.id in channels:
            return
        channels[ch.id] = ch
        counts[ch.id] = 0
        if ch.topic in _SPECS:
            pend[ch.id] = [[], [], False]
            blocks[ch.id] = []

    def on_message(cid: int, log_time: int, data: bytes) -> None:
        if cid not in channels:
            raise LogFormatError(
                path, f"corrupted MCAP file: message on channel id {cid} with no Channel record"
            )
        acc = pend.get(cid)
        if acc is None:
            counts[cid] += 1
            return
        acc[0].append(log_time)
        acc[1].append(data)
        acc[2] = acc[2] or b"true" in data or b"false" in data
        if len(acc[0]) >= _BATCH:
            flush(cid)

    size = os.path.getsize(path)
    with open(path, "rb") as f:
        try:
            for op, body in _iter_top_records(path, f, size):
                if op == _OP_CHUNK:
                    _scan_chunk(
                        path, _decompress(path, body), pend, on_message, on_channel, schemas
                    )
                    for cid, acc in pend.items():
                        if len(acc[0]) >= _BATCH:
                            flush(cid)
                elif op == _OP_MESSAGE and not in_summary:
                    if len(body) < 22:
                        raise LogFormatError(path, "corrupted MCAP file: message record too short")
                    cid, _seq, lt, _pt = _MSG.unpack_from(body, 0)
                    on_message(cid, lt, body[22:])
                elif op == _OP_SCHEMA and not in_summary:
                    sc = _parse_with_mcap(Schema, body)
                    schemas.setdefault(sc.id, sc)
                elif op == _OP_CHANNEL and not in_summary:
                    on_channel(_parse_with_mcap(Channel, body))
                elif op == _OP_METADATA:
                    md = _parse_with_mcap(Metadata, body)
                    metadata[md.name] = dict(md.metadata)
                elif op == _OP_DATA_END:
                    in_summary = True
        except LogFormatError:
            raise
        except (struct.error, UnicodeDecodeError, EOFError, McapError) as exc:
            # cut or garbled records, as found by struct or by the mcap package's parsers
            raise LogFormatError(
                path, f"truncated or corrupted MCAP file ({type(exc).__name__}: {exc})"
            ) from exc
    for cid in pend:
        flush(cid)
        if cid not in decoders:  # a contract channel without messages: still check its schema
            _make_decoder(path, channels[cid], schemas, None, None)
    return _Scan(channels, schemas, blocks, counts, metadata)


def _scan_chunk(
    path: str,
    buf: bytes,
    pend: dict[int, list],
    on_message: Callable,
    on_channel: Callable,
    schemas: dict[int, Any],
) -> None:
    """Walk the records of one decompressed chunk, appending contract messages to ``pend``
    (the per-message hot loop lives here; the caller flushes full batches after the chunk)."""
    from mcap.records import Channel, Schema

    suspect = b"true" in buf or b"false" in buf  # JSON booleans where numbers belong?
    n = len(buf)
    pos = 0
    rec, msg = _REC.unpack_from, _MSG.unpack_from
    while pos < n:
        op, length = rec(buf, pos)
        body = pos + 9
        end = body + length
        if end > n or (op == _OP_MESSAGE and length < 22):
            raise LogFormatError(path, "corrupted MCAP file: bad record length inside a chunk")
        if op == _OP_MESSAGE:
            cid, _seq, lt, _pt = msg(buf, body)
            acc = pend.get(cid)
            if acc is not None:
                acc[0].append(lt)
                acc[1].append(buf[body + 22 : end])
            else:
                on_message(cid, lt, b"")
        elif op == _OP_CHANNEL:
            on_channel(_parse_with_mcap(Channel, buf[body:end]))
        elif op == _OP_SCHEMA:
            sc = _parse_with_mcap(Schema, buf[body:end])
            schemas.setdefault(sc.id, sc)
        pos = end
    if suspect:
        for acc in pend.values():
            acc[2] = acc[2] or bool(acc[0])


def _first_time_violation(t: np.ndarray, prev: int | None) -> int | None:
    """Index of the first log_time not after its predecessor (``prev`` = last of the previous
    batch), or None when the batch is strictly increasing."""
    if prev is not None and t[0] <= prev:
        return 0
    bad = np.flatnonzero(np.diff(t) <= 0)
    return int(bad[0]) + 1 if bad.size else None


# ----------------------------------------------------------------------------------------------
# Message decoding
# ----------------------------------------------------------------------------------------------
def _make_decoder(
    path: str, ch: Any, schemas: dict[int, Any], index: int | None, log_time: int | None
) -> Callable[[np.ndarray, list, int, bool], _Block]:
    """Check a contract channel's encoding and schema; return its batch decoder."""
    spec = _SPECS[ch.topic]
    schema = schemas.get(ch.schema_id) if ch.schema_id else None
    where = dict(topic=ch.topic, index=index, log_time_ns=log_time)
    got = f"message_encoding {ch.message_encoding!r}, " + (
        "no schema" if schema is None else f"schema {schema.name!r} ({schema.encoding!r})"
    )
    if ch.schema_id and schema is None:
        raise LogFormatError(path, f"channel refers to unknown schema id {ch.schema_id}", **where)
    if ch.message_encoding == "json":
        if schema is None or schema.encoding != "jsonschema" or schema.name != spec.schema:
            raise LogFormatError(
                path, f"wrong schema: expected {spec.schema!r} (jsonschema), got {got}", **where
            )
        return lambda t, datas, start, suspect: _json_block(path, spec, t, datas, start, suspect)
    if ch.message_encoding == "cdr" and spec.ros_schemas:
        if schema is None or schema.encoding != "ros2msg" or schema.name not in spec.ros_schemas:
            raise LogFormatError(
                path,
                f"wrong schema: expected one of {spec.ros_schemas} (ros2msg), got {got}",
                **where,
            )
        from mcap_ros2.decoder import DecoderFactory

        try:
            decode = DecoderFactory().decoder_for("cdr", schema)
        except Exception as exc:
            raise LogFormatError(
                path, f"ROS 2 schema {schema.name!r} cannot be parsed ({exc})", **where
            ) from exc
        assert decode is not None  # decoder_for gives None only for another encoding or schema
        return lambda t, datas, start, _suspect: _cdr_block(
            path, spec, schema.name, decode, t, datas, start
        )
    accepted = "'json'" + (" or 'cdr'" if spec.ros_schemas else "")
    raise LogFormatError(path, f"wrong message encoding: expected {accepted}, got {got}", **where)


def _loads_all(datas: Sequence[bytes]) -> tuple[list, int | None, str | None]:
    """Decode JSON messages. Returns ``(objects, bad_index, reason)``; the objects stop before
    the first message that is not valid JSON (bad_index None when all are valid).

    orjson decodes the bulk; a message it refuses is retried with the standard library, which
    also reads the ``NaN``/``Infinity``/``-Infinity`` tokens of the contract.
    """
    if _orjson is not None:
        try:
            return list(map(_orjson.loads, datas)), None, None
        except ValueError:
            pass
    objs = []
    for i, d in enumerate(datas):
        try:
            objs.append(_orjson.loads(d) if _orjson is not None else json.loads(d))
            continue
        except ValueError:
            pass
        try:
            objs.append(json.loads(d))
        except (ValueError, RecursionError) as exc:
            return objs, i, f"message is not valid JSON ({exc})"
    return objs, None, None


def _json_block(
    path: str, spec: _Spec, t: np.ndarray, datas: list, start: int, suspect: bool
) -> _Block:
    """Decode one batch of a JSON channel into a block; raise on the first bad message.

    ``suspect``: the batch's chunks contain the bytes ``true``/``false``. numpy would turn a
    JSON boolean among numbers into 1.0/0.0, so such messages take the checked path.
    """
    objs, bad, reason = _loads_all(datas)
    n = len(objs)
    block = None
    if n:
        guard = suspect and any(b"true" in d or b"false" in d for d in datas[:n])
        block = None if guard else _columns_fast(spec, t[:n], objs)
        if block is None:  # something odd: check message by message, raising the first error
            block = _columns_checked(path, spec, t[:n], objs, start)
    if bad is not None:
        assert reason is not None  # _loads_all gives a reason with every bad index
        raise LogFormatError(path, reason, spec.topic, start + bad, int(t[bad]))
    assert block is not None  # at least one message: decoded (n > 0) or bad (raised above)
    return block


def _columns_fast(spec: _Spec, t: np.ndarray, objs: list) -> _Block | None:
    """Vectorised conversion; None when anything is not plain and valid (then the checked path
    finds and names the problem, or handles null/non-finite sensor values)."""
    n = len(objs)
    cols: dict[str, np.ndarray] = {}
    finite = np.ones(n, dtype=bool)
    try:
        for name, k in spec.fields:
            a = _column(list(map(itemgetter(name), objs)), n, k)
            finite &= np.isfinite(a).all(axis=1) if k else np.isfinite(a)
            cols[name] = a
        switch = shift = yaw = None
        if spec.topic == "/plan":
            raw = list(map(itemgetter("stance_switch"), objs))
            switch, shift, yaw = _switches_fast(raw)
            if switch is None:
                return None
    except (KeyError, TypeError, ValueError, IndexError, OverflowError):
        return None
    if spec.finite_required and not finite.all():
        return None
    return _Block(t, cols, finite, switch, shift, yaw)


def _column(col: list, n: int, k: int) -> np.ndarray:
    """n JSON values -> (n, k) float64 (k = 0: (n,)). Raises TypeError/ValueError/OverflowError
    for anything but numbers (null, strings, objects, nested or ragged arrays); JSON booleans
    would pass as 1.0/0.0 and are screened before (see :func:`_json_block`)."""
    if k == 0:
        return np.frombuffer(array("d", col), dtype=np.float64)
    lengths = set(map(len, col))  # TypeError for a number/null where an array belongs
    if lengths != {k}:
        raise ValueError("ragged")
    # array("d") accepts only real numbers (a str/list/dict/None element raises TypeError)
    return np.frombuffer(array("d", chain.from_iterable(col)), dtype=np.float64).reshape(n, k)


def _switches_fast(raw: list) -> tuple[np.ndarray | None, np.ndarray | None, np.ndarray | None]:
    """stance_switch column -> (switch (n,), shift (n, 2), yaw (n,)); Nones if any is odd."""
    n = len(raw)
    switch = np.zeros(n, dtype=bool)
    shift = np.zeros((n, 2))
    yaw = np.zeros(n)
    for i in [i for i, s in enumerate(raw) if s is not None]:
        s = raw[i]
        if not isinstance(s, dict):
            return None, None, None
        sh, y = s.get("shift"), s.get("yaw")
        if (
            not isinstance(sh, list)
            or len(sh) != 2
            or not all(_is_number(v) for v in sh)
            or not _is_number(y)
        ):
            return None, None, None
        switch[i] = True
        shift[i] = sh
        yaw[i] = y
    if not (np.isfinite(shift).all() and np.isfinite(yaw).all()):
        return None, None, None
    return switch, shift, yaw


def _is_number(v: Any) -> bool:
    """JSON number (bool is not a number; None is not either)."""
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _json_type(v: Any) -> str:
    """The JSON type name of a decoded value, for error messages."""
    return {
        bool: "boolean",
        int: "number",
        float: "number",
        str: "string",
        list: "array",
        dict: "object",
        type(None): "null",
    }.get(type(v), type(v).__name__)


def _check_value(v: Any, k: int, finite_required: bool) -> tuple[Any, bool, str | None]:
    """Validate one field value. Returns ``(value, finite, error)``; value is a float (k = 0)
    or a list of k floats, NaN standing in for null."""
    if v is None:
        if finite_required:
            return None, False, "null (non-finite) value; /plan must be finite"
        return (math.nan if k == 0 else [math.nan] * k), False, None
    if k == 0:
        if not _is_number(v):
            return None, False, f"expected a number, got {_json_type(v)} {_short(v)}"
        x: float | list[float] | None = _to_float(v)
        if x is None:
            return None, False, f"number {_short(v)} out of float64 range"
    else:
        if not isinstance(v, list):
            return None, False, f"expected an array of {k} numbers, got {_json_type(v)} {_short(v)}"
        if len(v) != k:
            return None, False, f"expected an array of {k} numbers, got {len(v)} elements"
        x = []
        for j, e in enumerate(v):
            if e is None and not finite_required:
                x.append(math.nan)
                continue
            if e is None:
                return None, False, f"element {j} is null (non-finite); /plan must be finite"
            if not _is_number(e):
                return None, False, f"element {j} is not a number: {_json_type(e)} {_short(e)}"
            xe = _to_float(e)
            if xe is None:
                return None, False, f"element {j} ({_short(e)}) out of float64 range"
            x.append(xe)
    fin = bool(np.isfinite(x).all())
    if finite_required and not fin:
        return None, False, f"non-finite value {_short(v)}; /plan must be finite"
    return x, fin, None


def _to_float(v: int | float) -> float | None:
    try:
        return float(v)
    except OverflowError:
        return None


def _short(v: Any) -> str:
    """A short repr for error messages."""
    s = repr(v)
    return s if len(s) <= 60 else s[:57] + "..."


def _columns_checked(path: str, spec: _Spec, t: np.ndarray, objs: list, start: int) -> _Block:
    """Message-by-message conversion with full checks; raises at the first offending message."""
    n = len(objs)
    cols = {name: np.full((n, k) if k else (n,), np.nan) for name, k in spec.fields}
    valid = np.ones(n, dtype=bool)
    plan = spec.topic == "/plan"
    switch, shift, yaw = (np.zeros(n, bool), np.zeros((n, 2)), np.zeros(n)) if plan else (None,) * 3

    def fail(i: int, field: str | None, reason: str) -> LogFormatError:
        return LogFormatError(path, reason, spec.topic, start + i, int(t[i]), field)

    for i, o in enumerate(objs):
        if not isinstance(o, dict):
            raise fail(i, None, f"message is not a JSON object (got {_json_type(o)})")
        for name, k in spec.fields:
            if name not in o:
                raise fail(i, name, "missing field")
            x, fin, err = _check_value(o[name], k, spec.finite_required)
            if err is not None:
                raise fail(i, name, err)
            cols[name][i] = x
            valid[i] &= fin
        if plan:
            if "stance_switch" not in o:
                raise fail(i, "stance_switch", "missing field (use null when there is no switch)")
            s = o["stance_switch"]
            if s is None:
                continue
            if not isinstance(s, dict):
                raise fail(i, "stance_switch", f"expected an object or null, got {_json_type(s)}")
            for sub, k in (("shift", 2), ("yaw", 0)):
                if sub not in s:
                    raise fail(i, f"stance_switch.{sub}", "missing field")
                x, _fin, err = _check_value(s[sub], k, True)
                if err is not None:
                    raise fail(i, f"stance_switch.{sub}", err)
            assert switch is not None and shift is not None and yaw is not None  # plan
            switch[i], shift[i], yaw[i] = True, s["shift"], s["yaw"]
    return _Block(t, cols, valid, switch, shift, yaw)


def _cdr_block(
    path: str,
    spec: _Spec,
    schema_name: str,
    decode: Callable[[bytes], Any],
    t: np.ndarray,
    datas: list,
    start: int,
) -> _Block:
    """Decode a batch of ROS 2 messages (sensor_msgs/msg/Imu, geometry_msgs WrenchStamped or
    Wrench), mapped field for field onto the JSON fields: vectorised (:mod:`jaxest.cdr`), and
    message by message with ``decode`` where a message falls outside its fixed layouts."""
    from jaxest import cdr

    dec = cdr.decode(schema_name, datas)
    if dec is None:
        try:
            dec = cdr.decode_slow(schema_name, datas, decode)
        except Exception as exc:
            i = getattr(exc, "index", 0)
            raise LogFormatError(
                path,
                f"message is not valid CDR for {schema_name} ({type(exc).__name__}: {exc})",
                spec.topic,
                start + i,
                int(t[i]),
            ) from exc
    cols = {name: dec.fields[name] for name, _ in spec.fields}
    valid = np.isfinite(np.concatenate(list(cols.values()), axis=1)).all(axis=1)
    return _Block(t, cols, valid, None, None, None)


# ----------------------------------------------------------------------------------------------
# Assembly
# ----------------------------------------------------------------------------------------------
def _topic_blocks(scan: _Scan, topic: str) -> _Block:
    """Concatenate (and release from ``scan``) the blocks of every channel on ``topic``;
    several channels on one topic are merged in time (stable). The topic must have messages."""
    cids = [c for c, ch in scan.channels.items() if ch.topic == topic]
    parts = [b for c in cids for b in scan.blocks.pop(c, [])]
    cat = _cat_blocks(parts)
    del parts
    if len(cids) > 1:
        order = np.argsort(cat.t_ns, kind="stable")
        cat = _Block(
            cat.t_ns[order],
            {k: v[order] for k, v in cat.cols.items()},
            cat.valid[order],
            *(None if a is None else a[order] for a in (cat.switch, cat.shift, cat.yaw)),
        )
    return cat


def _cat_blocks(parts: list[_Block]) -> _Block:
    """Concatenate blocks along the message axis, releasing each field of the parts as soon as
    it is copied (peak memory: the parts plus one field)."""
    if len(parts) == 1:
        return parts[0]

    def cat(xs: list) -> np.ndarray | None:
        return None if xs[0] is None else np.concatenate(xs)

    cols = {k: np.concatenate([p.cols.pop(k) for p in parts]) for k in list(parts[0].cols)}
    return _Block(
        cast(np.ndarray, cat([p.t_ns for p in parts])),  # t_ns and valid are never None
        cols,
        cast(np.ndarray, cat([p.valid for p in parts])),
        cat([p.switch for p in parts]),
        cat([p.shift for p in parts]),
        cat([p.yaw for p in parts]),
    )


class _Aligned(NamedTuple):
    cols: dict[str, np.ndarray]  # field -> (T, ...) with NaN where mask is False
    mask: np.ndarray  # (T,) bool
    dropped: int  # samples before the first plan step
    skipped: int  # non-finite samples (at or after the first step)
    merged: int  # finite samples superseded by a later one in the same step


def _align(t_plan: np.ndarray, block: _Block) -> _Aligned:
    """Put each sample on the last plan step at or before it; keep the latest finite one."""
    T = t_plan.shape[0]
    idx = np.searchsorted(t_plan, block.t_ns, side="right") - 1
    keep = idx >= 0
    use = keep & block.valid
    iu = idx[use]
    last = np.ones(iu.shape[0], dtype=bool)
    last[:-1] = iu[1:] != iu[:-1]  # t sorted -> iu non-decreasing: last of each run
    steps = iu[last]
    mask = np.zeros(T, dtype=bool)
    mask[steps] = True
    cols = {}
    for name, v in block.cols.items():
        out = np.full((T,) + v.shape[1:], np.nan)
        out[steps] = v[use][last]
        cols[name] = out
    return _Aligned(
        cols,
        mask,
        int((~keep).sum()),
        int((keep & ~block.valid).sum()),
        int(iu.shape[0] - steps.shape[0]),
    )


def _where(t_ns: int) -> str:
    return f"log_time {t_ns} ns ({_seconds(t_ns)} s)"


def _beyond_limits(block: _Block, limits: Mapping[str, float]) -> tuple[np.ndarray, str | None]:
    """(n,) bool: finite samples beyond the plausibility ``limits`` (see
    :data:`SENSOR_LIMITS`), and a description of the first one (time, field, value)."""
    n = block.t_ns.shape[0]
    bad = np.zeros(n, dtype=bool)
    first: tuple[int, str, Any] | None = None
    for name, limit in limits.items():
        v = block.cols.get(name)
        if v is None:
            continue
        with np.errstate(invalid="ignore", over="ignore"):
            if name == "orientation":
                x = np.linalg.norm(v, axis=-1)
                b = np.abs(x - 1.0) > limit
            else:
                x = np.max(np.abs(v), axis=-1) if v.ndim > 1 else np.abs(v)
                b = x > limit
        b &= block.valid
        if b.any():
            i = int(np.argmax(b))
            if first is None or i < first[0]:
                what = "norm" if name == "orientation" else "value"
                first = (i, name, f"{what} {_short(v[i].tolist())}")
            bad |= b
    if first is None:
        return bad, None
    i, name, value = first
    return bad, f"{_where(int(block.t_ns[i]))}, field {name!r}: {value}"


def _dropout_warnings(topic: str, usable_ns: np.ndarray, t_plan: np.ndarray) -> list[str]:
    """Gaps longer than :data:`DROPOUT_S` without a usable sample within the plan's time
    span (the start and the end of the log count too)."""
    if usable_ns.size == 0:
        return [f"{topic}: no usable sample in the whole log"]
    edges = np.concatenate([[t_plan[0]], usable_ns, [t_plan[-1]]])
    edges = np.clip(edges, t_plan[0], t_plan[-1])
    gaps = np.diff(edges)
    long = np.flatnonzero(gaps > DROPOUT_S * 1e9)
    if long.size == 0:
        return []
    j = int(long[np.argmax(gaps[long])])
    return [
        f"{topic}: {long.size} dropout(s) longer than {DROPOUT_S:g} s without a usable sample; "
        f"the longest {gaps[j] / 1e9:.3f} s from {_where(int(edges[j]))}"
    ]


def _plan_gap_warnings(t_ns: np.ndarray) -> list[str]:
    """/plan intervals longer than :data:`PLAN_GAP_FACTOR` times the median step."""
    d = np.diff(t_ns)
    med = float(np.median(d))
    long = np.flatnonzero(d > PLAN_GAP_FACTOR * med)
    if long.size == 0:
        return []
    j = int(long[np.argmax(d[long])])
    return [
        f"/plan: {long.size} gap(s) longer than {PLAN_GAP_FACTOR:g} x the median step "
        f"({med / 1e9:.6f} s); the longest {d[j] / 1e9:.3f} s before step {j + 1} at "
        f"{_where(int(t_ns[j + 1]))} (the filter predicts across it in one step)"
    ]


def _robot(path: str, meta: Mapping[str, str] | None) -> tuple[dict[str, float], tuple[str, ...]]:
    """``jaxest.robot`` -> floats, LOLA table F.1 for missing keys, the optional contact keys
    where given; raises on a bad value."""
    meta = meta or {}

    def value(key: str, positive: bool) -> float:
        try:
            val = float(meta[key])
        except (TypeError, ValueError):
            val = math.nan
        if not math.isfinite(val) or (positive and val <= 0):
            kind = "positive finite" if positive else "finite"
            raise LogFormatError(path, f"metadata record 'jaxest.robot': value {meta[key]!r} "
                                 f"is not a {kind} decimal number", field=key)
        return val

    robot = {key: value(key, False) if key in meta else default
             for key, default in LOLA_ROBOT.items()}
    missing = tuple(key for key in LOLA_ROBOT if key not in meta)
    robot.update({key: value(key, True) for key in CONTACT_ROBOT_KEYS if key in meta})
    return robot, missing


def _log_meta(path: str, meta: Mapping[str, str] | None) -> tuple[str | None, str | None]:
    """``jaxest.log`` -> (source 'sim'|'real'|None, scenario|None)."""
    meta = meta or {}
    source = meta.get("source")
    if source is not None:
        source = source.strip().lower()
        if source not in ("sim", "real"):
            raise LogFormatError(
                path,
                f"metadata record 'jaxest.log': expected 'sim' or 'real', got {meta['source']!r}",
                field="source",
            )
    return source, meta.get("scenario")


def read_log(
    path: str | os.PathLike,
    require_ft: bool = False,
    require_truth: bool = False,
    limits: Mapping[str, Mapping[str, float]] | None = None,
) -> Log:
    """Read a LOG_FORMAT.md input log and align it to the plan steps.

    Args:
        path: the MCAP file.
        require_ft: refuse a log without ``/ft/right`` and ``/ft/left`` (the KMS model needs
            them); otherwise missing FT topics give all-False masks and a warning.
        require_truth: refuse a log without ``/truth`` (evaluation, tuning).
        limits: plausibility limits of sensor samples, ``{topic: {field: limit}}`` (default
            :data:`SENSOR_LIMITS`; ``{}`` accepts every finite value). Samples beyond them are
            skipped and counted in :attr:`Log.implausible`.

    A required topic (``/plan``, ``/imu``, and the ones ``require_*`` names) must have at least
    one usable sample. Plan gaps and sensor dropouts (:data:`DROPOUT_S`) are not errors; they
    are reported in :attr:`Log.warnings`.

    Returns:
        A :class:`Log` (see its field comments for shapes and units).

    Raises:
        LogFormatError: the file breaks the contract (message: file, topic, message index and
            log_time in ns and s, field, reason).
        FileNotFoundError: no such file.
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise FileNotFoundError(path)
    gc_was_on = gc.isenabled()
    gc.disable()  # millions of short-lived JSON containers: the cyclic GC would cost ~40 %
    try:
        scan = _scan(path)
    finally:
        if gc_was_on:
            gc.enable()
    warnings: list[str] = []

    required = ["/plan", "/imu"] + (["/ft/right", "/ft/left"] if require_ft else [])
    required += ["/truth"] if require_truth else []
    present = []
    for topic in _SPECS:
        cids = [c for c, ch in scan.channels.items() if ch.topic == topic]
        n = sum(scan.counts[c] for c in cids)
        if n:
            present.append(topic)
        elif topic in required:
            why = "has no messages" if cids else "is missing"
            if topic == "/plan" and cids:
                why = "is empty (no messages): the filter needs at least one step"
            raise LogFormatError(path, f"required topic {why}", topic)

    plan = _topic_blocks(scan, "/plan")
    if sum(1 for ch in scan.channels.values() if ch.topic == "/plan") > 1:
        dup = _first_time_violation(plan.t_ns, None)
        if dup is not None:
            raise LogFormatError(
                path,
                "log_time duplicated across /plan channels",
                "/plan",
                dup,
                int(plan.t_ns[dup]),
                "log_time",
            )
    t_ns = plan.t_ns
    T = t_ns.shape[0]
    dt = np.empty(T)
    if T > 1:
        dt[1:] = np.diff(t_ns) / 1e9
        dt[0] = dt[1]
    else:
        dt[0] = 0.0

    out: dict[str, Any] = dict(plan.cols)
    out.update(switch=plan.switch, switch_shift=plan.shift, switch_yaw=plan.yaw)
    for name, limit in PLAN_LIMITS.items():
        v = out[name]
        over = (np.max(np.abs(v), axis=-1) if v.ndim > 1 else np.abs(v)) > limit
        if over.any():
            i = int(np.argmax(over))
            raise LogFormatError(
                path,
                f"implausible value {_short(v[i].tolist())}: beyond the limit |x| <= {limit:g} "
                "(SI units, PLAN_LIMITS)",
                "/plan",
                i,
                int(t_ns[i]),
                "stance_switch.shift" if name == "switch_shift" else name,
            )
    del plan
    if T > 2:
        warnings.extend(_plan_gap_warnings(t_ns))
    limits = SENSOR_LIMITS if limits is None else limits
    skipped, merged, dropped, implausible = {}, {}, {}, {}
    truth = None
    for topic in _SENSOR_TOPICS:
        spec = _SPECS[topic]
        if topic not in present:
            if topic == "/truth":
                continue
            for name, k in spec.fields:
                out[spec.prefix + name] = np.full((T, k), np.nan)
            out[spec.prefix + "mask"] = np.zeros(T, dtype=bool)
            skipped[topic] = merged[topic] = dropped[topic] = implausible[topic] = 0
            warnings.append(f"{topic} absent: its mask is all False")
            continue
        block = _topic_blocks(scan, topic)
        bad, first_bad = _beyond_limits(block, limits.get(topic, {}))
        n_bad = int((bad & (block.t_ns >= t_ns[0])).sum())
        if n_bad:
            block = block._replace(valid=block.valid & ~bad)
            warnings.append(
                f"{topic}: {n_bad} implausible samples skipped (beyond the limits "
                f"{dict(limits[topic])}; the first at {first_bad})"
            )
        al = _align(t_ns, block)
        skipped[topic], merged[topic], dropped[topic] = al.skipped - n_bad, al.merged, al.dropped
        implausible[topic] = n_bad
        if al.dropped:
            warnings.append(f"{topic}: {al.dropped} messages before the first /plan step dropped")
        if skipped[topic]:
            warnings.append(f"{topic}: {skipped[topic]} non-finite samples skipped")
        if al.merged:
            warnings.append(
                f"{topic}: {al.merged} samples merged (several in one plan step: the latest kept)"
            )
        usable = block.t_ns[block.valid & (block.t_ns >= t_ns[0])]
        del block
        if usable.size == 0 and topic in required:
            raise LogFormatError(
                path,
                "required topic has no usable sample: every message is non-finite, implausible "
                "(SENSOR_LIMITS) or before the first /plan step",
                topic,
            )
        if topic != "/truth":
            warnings.extend(_dropout_warnings(topic, usable, t_ns))
        if topic == "/truth":
            truth = Truth(**al.cols, mask=al.mask)
        else:
            for name, v in al.cols.items():
                out[spec.prefix + name] = v
            out[spec.prefix + "mask"] = al.mask

    robot, missing = _robot(path, scan.metadata.get("jaxest.robot"))
    if missing:
        which = (
            "record absent"
            if "jaxest.robot" not in scan.metadata
            else f"lacks keys {list(missing)}"
        )
        warnings.append(f"jaxest.robot metadata {which}: LOLA values of thesis table F.1 used")
    source, scenario = _log_meta(path, scan.metadata.get("jaxest.log"))
    if source is None or scenario is None:
        lacking = [k for k, v in (("source", source), ("scenario", scenario)) if v is None]
        warnings.append(f"jaxest.log metadata lacks {lacking}")

    return Log(
        path=path,
        t_ns=t_ns,
        t=t_ns / 1e9,
        dt=dt,
        **out,
        truth=truth,
        robot=robot,
        robot_missing=missing,
        source=source,
        scenario=scenario,
        metadata=scan.metadata,
        topics=tuple(present),
        skipped=skipped,
        merged=merged,
        dropped=dropped,
        implausible=implausible,
        warnings=tuple(warnings),
    )


# ----------------------------------------------------------------------------------------------
# Writing
# ----------------------------------------------------------------------------------------------
@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[str]:
    """Context manager for an atomic file write: yields a temporary path next to ``path``.

    Write the whole file to the yielded path. On normal exit it is fsynced and moved over
    ``path`` with :func:`os.replace` (an existing file keeps its permission bits); on any
    exception the temporary file is removed and an existing ``path`` is left untouched::

        with atomic_path("out.mcap") as tmp:
            with open(tmp, "wb") as f:
                ...
    """
    path = os.fspath(path)
    directory = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix=f".{os.path.basename(path)}.", suffix=".tmp", dir=directory)
    os.close(fd)
    try:
        yield tmp
        fd = os.open(tmp, os.O_RDWR)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        try:
            mode = os.stat(path).st_mode & 0o7777
        except FileNotFoundError:
            mode = 0o644
        os.chmod(tmp, mode)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    with contextlib.suppress(OSError):  # make the rename durable (not possible everywhere)
        dfd = os.open(directory, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)


def write_json(path: str | os.PathLike, data: Any) -> None:
    """Write ``data`` as indented JSON (a trailing newline; no NaN or Infinity, which JSON
    has not) to ``path`` atomically (:func:`atomic_path`), making its folder if needed."""
    text = json.dumps(data, indent=2, allow_nan=False) + "\n"  # before any file is made
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with atomic_path(path) as tmp, open(tmp, "w", encoding="utf-8") as fh:
        fh.write(text)


def _dumps(obj: Any) -> bytes:
    """JSON bytes; non-finite floats become ``null`` (orjson) or ``NaN`` tokens (stdlib), both
    allowed by the contract."""
    if _orjson is not None:
        return _orjson.dumps(obj)
    return json.dumps(obj, separators=(",", ":")).encode()


def _schema_json(title: str, fields: Fields, nullable: bool, extra: dict | None = None) -> bytes:
    """A jsonschema for an object of numeric arrays (``nullable``: items may be null)."""
    num = {"type": ["number", "null"]} if nullable else {"type": "number"}
    props: dict[str, Any] = {
        name: (num if k == 0 else {"type": "array", "items": num, "minItems": k, "maxItems": k})
        for name, k in fields
    }
    props.update(extra or {})
    return _dumps(
        {
            "$schema": "https://json-schema.org/draft/2020-12/schema",
            "title": title,
            "type": "object",
            "properties": props,
            "required": list(props),
        }
    )


_SWITCH_SCHEMA = {
    "oneOf": [
        {"type": "null"},
        {
            "type": "object",
            "properties": {
                "shift": {
                    "type": "array",
                    "items": {"type": "number"},
                    "minItems": 2,
                    "maxItems": 2,
                },
                "yaw": {"type": "number"},
            },
            "required": ["shift", "yaw"],
        },
    ]
}


def _get(obj: Any, name: str, default: Any = KeyError) -> Any:
    """Field of a NamedTuple/object or key of a mapping."""
    if isinstance(obj, Mapping):
        if name in obj:
            return obj[name]
    elif hasattr(obj, name):
        return getattr(obj, name)
    if default is KeyError:
        raise ValueError(f"write_log: log_like has no field {name!r}")
    return default


def _times_ns(t: Any, what: str) -> np.ndarray:
    """(T,) int64 ns from integer ns (kept exactly) or float seconds (rounded to ns)."""
    a = np.asarray(t)
    if a.ndim != 1 or a.shape[0] == 0:
        raise ValueError(f"{what}: expected a non-empty (T,) array of times, got shape {a.shape}")
    if a.dtype.kind in "iu":
        out = a.astype(np.int64)
    elif a.dtype.kind == "f":
        if not np.isfinite(a).all():
            raise ValueError(f"{what}: non-finite times")
        out = np.round(a * 1e9).astype(np.int64)
    else:
        raise ValueError(f"{what}: times must be integer ns or float s, got dtype {a.dtype}")
    if (out < 0).any():
        raise ValueError(f"{what}: negative times cannot be MCAP log_time")
    if (np.diff(out) <= 0).any():
        raise ValueError(f"{what}: times must be strictly increasing")
    return out


def _field_array(value: Any, T: int, k: int, what: str, finite: bool) -> np.ndarray:
    """Check a (T,) or (T, k) float array."""
    a = np.asarray(value, dtype=np.float64)
    want = (T, k) if k else (T,)
    if a.shape != want:
        raise ValueError(f"{what}: expected shape {want}, got {a.shape}")
    if finite and not np.isfinite(a).all():
        raise ValueError(f"{what}: non-finite values (the plan must be finite)")
    return a


def _rows(arrays: Sequence[np.ndarray], idx: np.ndarray, block: int = 4096) -> Iterator[tuple]:
    """Yield per-message tuples of Python values (lists/floats) of the arrays at ``idx``,
    converted block by block (bounded memory)."""
    for s in range(0, idx.shape[0], block):
        sel = idx[s : s + block]
        yield from zip(*[a[sel].tolist() for a in arrays], strict=True)


class _Stream(NamedTuple):
    """One topic to write: its times and a generator of message payloads (internal)."""

    topic: str
    schema: str
    schema_data: bytes
    t_ns: np.ndarray  # (n,) int64
    payloads: Iterator[bytes]


def _json_stream(
    topic: str,
    schema: str,
    schema_data: bytes,
    t_ns: np.ndarray,
    names: Sequence[str],
    arrays: Sequence[np.ndarray],
    idx: np.ndarray,
    extra: Callable[[int], dict] | None = None,
) -> _Stream:
    """A topic whose message i, at ``t_ns[i]``, is ``{names[j]: arrays[j][idx[i]]}`` (+
    ``extra(idx[i])``)."""
    names = list(names)

    def gen() -> Iterator[bytes]:
        for i, row in zip(idx.tolist(), _rows(arrays, idx), strict=True):
            d = dict(zip(names, row, strict=True))
            if extra is not None:
                d.update(extra(i))
            yield _dumps(d)

    return _Stream(topic, schema, schema_data, t_ns, gen())


def _write_mcap(
    path: str,
    streams: Sequence[_Stream],
    metadata: Mapping[str, Mapping[str, str]],
    compression: str,
    chunk_size: int,
) -> None:
    """Write streams interleaved in log_time order (ties: stream order) atomically
    (:mod:`jaxest.mcap_writer`)."""
    from jaxest import mcap_writer

    if compression not in ("zstd", "lz4", "none", ""):
        raise ValueError(f"compression must be 'zstd', 'lz4' or 'none', got {compression!r}")
    for s in streams:
        if s.t_ns.size and ((np.diff(s.t_ns) <= 0).any() or s.t_ns.min() < 0):
            raise ValueError(f"{s.topic}: log_time must be non-negative, strictly increasing")
    times = np.concatenate([s.t_ns for s in streams])
    which = np.concatenate(
        [np.full(s.t_ns.shape[0], j, dtype=np.int64) for j, s in enumerate(streams)]
    )
    order = np.lexsort((which, times))
    schemas: list[tuple[str, str, bytes]] = []
    schema_of: dict[tuple[str, bytes], int] = {}
    channels = []
    for s in streams:
        key = (s.schema, s.schema_data)
        if key not in schema_of:
            schema_of[key] = len(schemas)
            schemas.append((s.schema, "jsonschema", s.schema_data))
        channels.append((schema_of[key], s.topic, "json"))
    gens = [s.payloads for s in streams]
    messages = ((j, tn, next(gens[j]))
                for j, tn in zip(which[order].tolist(), times[order].tolist(), strict=True))
    meta = {name: {str(k): str(v) for k, v in data.items()} for name, data in metadata.items()}
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        mcap_writer.write(f, schemas, channels, messages, meta, compression=compression,
                          chunk_size=chunk_size, library="jaxest.io")
        f.flush()
        os.fsync(f.fileno())


def _mask_or_all(value: Any, T: int, what: str) -> np.ndarray:
    if value is None:
        return np.ones(T, dtype=bool)
    m = np.asarray(value)
    if m.shape != (T,):
        raise ValueError(f"{what}: expected shape {(T,)}, got {m.shape}")
    return m.astype(bool)


def _recorded_stream(spec: _Spec, data: Mapping[str, Any]) -> _Stream | None:
    """A sensor topic as recorded: ``data["t_ns"]`` (n,) and the topic's fields (n, k)."""
    if "t_ns" not in data:
        raise ValueError(f"write_log: sensors[{spec.topic!r}] has no 't_ns'")
    t = np.asarray(data["t_ns"])
    if t.shape[:1] == (0,):
        return None
    times = _times_ns(t, f"{spec.topic} t_ns")
    n = times.shape[0]
    arrays = []
    for name, k in spec.fields:
        if name not in data:
            raise ValueError(f"write_log: sensors[{spec.topic!r}] has no {name!r}")
        arrays.append(_field_array(data[name], n, k, f"{spec.topic} {name}", False))
    schema = _schema_json(spec.schema, spec.fields, nullable=True)
    return _json_stream(
        spec.topic, spec.schema, schema, times, [n for n, _ in spec.fields], arrays, np.arange(n)
    )


def _sensor_stream(
    log_like: Any, spec: _Spec, t_ns: np.ndarray, T: int, group: Any = None
) -> _Stream | None:
    """The /imu, /ft/* (flat ``<prefix><field>`` names) or /truth (``group``) stream, or None."""
    src = group if group is not None else log_like
    prefix = "" if group is not None else spec.prefix
    first = _get(src, prefix + spec.fields[0][0], None)
    if first is None:
        return None
    arrays = [
        _field_array(_get(src, prefix + name), T, k, f"{spec.topic} {name}", False)
        for name, k in spec.fields
    ]
    mask = _mask_or_all(_get(src, prefix + "mask", None), T, f"{spec.topic} mask")
    idx = np.flatnonzero(mask)
    if idx.size == 0:  # e.g. a Log whose topic was absent: write no (empty) channel
        return None
    own_t = _get(log_like, prefix + "t_ns", None) if group is None else _get(group, "t_ns", None)
    times = t_ns if own_t is None else _times_ns(own_t, f"{spec.topic} t_ns")
    if times.shape != (T,):
        raise ValueError(f"{spec.topic} t_ns: expected shape {(T,)}, got {times.shape}")
    schema = _schema_json(spec.schema, spec.fields, nullable=True)
    return _json_stream(
        spec.topic, spec.schema, schema, times[idx], [n for n, _ in spec.fields], arrays, idx
    )


def write_log(
    path: str | os.PathLike,
    log_like: Any,
    *,
    robot: Mapping[str, float] | None = None,
    source: str | None = None,
    scenario: str | None = None,
    metadata: Mapping[str, Mapping[str, str]] | None = None,
    compression: str = "zstd",
    chunk_size: int = 1 << 20,
    sensors: Mapping[str, Mapping[str, Any]] | None = None,
) -> None:
    """Write a LOG_FORMAT.md input log (atomically) from aligned arrays.

    ``log_like`` is a :class:`Log` or any mapping/object with the :class:`Log` field names:

    * ``t_ns`` (T,) int64 ns (or ``t`` (T,) float s, rounded to ns), strictly increasing;
    * every plan field (shapes of :class:`Log`, finite); optional ``switch`` (T,) bool with
      ``switch_shift`` (T, 2), ``switch_yaw`` (T,);
    * ``imu_orientation``, ``imu_angular_velocity``, ``imu_linear_acceleration`` and optional
      ``imu_mask`` (T,) bool (default all True): a ``/imu`` message on each masked step;
    * optional ``ft_right_force``/``ft_right_torque``/``ft_right_mask`` (and ``ft_left_*``);
    * optional ``truth`` (:class:`Truth` or mapping with its fields; ``mask`` optional);
    * optional ``imu_t_ns``/``ft_right_t_ns``/``ft_left_t_ns`` (T,) int ns and ``truth.t_ns``:
      the sample time to write for step k (default the plan time; it should lie in
      [t_ns[k], t_ns[k+1]) to align back onto step k).

    ``sensors`` gives sensor topics as recorded instead: ``{"/imu": {"t_ns": (n,) int ns,
    "orientation": (n, 4), ...}, "/ft/right": {...}}``, each with its own sample times and
    count (several samples per plan step, none before the first); a topic given there replaces
    the aligned ``imu_*``/``ft_*`` arrays of ``log_like``.

    Non-finite sensor values are written as ``null``. Metadata: ``jaxest.robot`` from ``robot``
    (default ``log_like.robot`` or LOLA table F.1, values as decimal strings), ``jaxest.log``
    with ``source`` (default ``log_like.source`` or ``"sim"``) and ``scenario``, plus any
    further ``metadata`` records. Chunks are ``compression``-compressed ("zstd", "lz4",
    "none").

    Raises:
        ValueError: missing field, wrong shape, non-finite plan or non-increasing times. Nothing
            is written then (an existing ``path`` is left as it was).
    """
    t_raw = _get(log_like, "t_ns", None)
    t_ns = _times_ns(t_raw if t_raw is not None else _get(log_like, "t"), "t_ns")
    T = t_ns.shape[0]
    names = [n for n, _ in PLAN_FIELDS]
    arrays = [_field_array(_get(log_like, n), T, k, f"/plan {n}", True) for n, k in PLAN_FIELDS]
    sw = _get(log_like, "switch", None)
    sw = np.zeros(T, bool) if sw is None else _mask_or_all(sw, T, "/plan switch")
    shift = _get(log_like, "switch_shift", None)
    shift = (
        np.zeros((T, 2)) if shift is None else _field_array(shift, T, 2, "/plan switch_shift", True)
    )
    yaw = _get(log_like, "switch_yaw", None)
    yaw = np.zeros(T) if yaw is None else _field_array(yaw, T, 0, "/plan switch_yaw", True)

    def switch(i: int) -> dict:
        if not sw[i]:
            return {"stance_switch": None}
        return {"stance_switch": {"shift": shift[i].tolist(), "yaw": float(yaw[i])}}

    streams = [
        _json_stream(
            "/plan",
            "jaxest.Plan",
            _schema_json("jaxest.Plan", PLAN_FIELDS, False, {"stance_switch": _SWITCH_SCHEMA}),
            t_ns,
            names,
            arrays,
            np.arange(T),
            switch,
        )
    ]
    sensors = dict(sensors or {})
    unknown = set(sensors) - {"/imu", "/ft/right", "/ft/left"}
    if unknown:
        raise ValueError(f"write_log: sensors: unknown topics {sorted(unknown)}")
    for topic in ("/imu", "/ft/right", "/ft/left"):
        if topic in sensors:
            s = _recorded_stream(_SPECS[topic], sensors[topic])
        else:
            s = _sensor_stream(log_like, _SPECS[topic], t_ns, T)
        if s is None and topic == "/imu":
            raise ValueError(
                "write_log: /imu is required (imu_orientation, imu_angular_velocity, "
                "imu_linear_acceleration; imu_mask with at least one True)"
            )
        if s is not None:
            streams.append(s)
    truth = _get(log_like, "truth", None)
    truth = None if truth is None else _sensor_stream(log_like, _SPECS["/truth"], t_ns, T, truth)
    if truth is not None:
        streams.append(truth)

    robot = dict(robot if robot is not None else (_get(log_like, "robot", None) or LOLA_ROBOT))
    robot = {**LOLA_ROBOT, **{k: float(v) for k, v in robot.items()}}
    src = source if source is not None else (_get(log_like, "source", None) or "sim")
    if src not in ("sim", "real"):
        raise ValueError(f"write_log: source must be 'sim' or 'real', got {src!r}")
    scen = scenario if scenario is not None else (_get(log_like, "scenario", None) or "")
    meta = {k: dict(v) for k, v in (metadata or {}).items()}
    meta["jaxest.robot"] = {k: repr(float(v)) for k, v in robot.items()}
    meta["jaxest.log"] = {**meta.get("jaxest.log", {}), "source": src, "scenario": str(scen)}
    _write_mcap(os.fspath(path), streams, meta, compression, chunk_size)


def _schema_name_for(topic: str) -> str:
    """``"/smoothed/state"`` -> ``"jaxest.SmoothedState"``."""
    parts = [p for p in re.split(r"[^0-9A-Za-z]+", topic) if p]
    return "jaxest." + ("".join(p[:1].upper() + p[1:] for p in parts) or "Extra")


def _extra_stream(topic: str, spec: Any, t_ns: np.ndarray) -> _Stream:
    """An extra output topic from ``{field: (T, ...) array}`` or ``(schema_name, {...})``."""
    if isinstance(spec, tuple):
        schema, fields = spec
    else:
        schema, fields = _schema_name_for(topic), spec
    if not isinstance(fields, Mapping) or not fields:
        raise ValueError(f"extra topic {topic!r}: expected a non-empty dict of (T, ...) arrays")
    T = t_ns.shape[0]
    names, arrays, props = [], [], {}
    for name, value in fields.items():
        a = np.asarray(value)
        if a.ndim < 1 or a.shape[0] != T:
            raise ValueError(
                f"extra topic {topic!r} field {name!r}: leading axis {T} expected, "
                f"got shape {a.shape}"
            )
        kind = {"b": "boolean", "i": "integer", "u": "integer", "f": "number"}.get(a.dtype.kind)
        if kind is None:
            raise ValueError(
                f"extra topic {topic!r} field {name!r}: dtype {a.dtype} is not numeric"
            )
        item: dict[str, Any] = {"type": [kind, "null"] if kind == "number" else kind}
        for n in reversed(a.shape[1:]):
            item = {"type": "array", "items": item, "minItems": n, "maxItems": n}
        names.append(str(name))
        arrays.append(a)
        props[str(name)] = item
    data = _dumps(
        {
            "$schema": "https://json-schema.org/draft/2020-12/schema",
            "title": schema,
            "type": "object",
            "properties": props,
            "required": names,
        }
    )
    return _json_stream(topic, schema, data, t_ns, names, arrays, np.arange(T))


def write_estimate(
    path: str | os.PathLike,
    t: Any,
    x_V: Any,
    x_S: Any,
    P_V_diag: Any,
    P_S_diag: Any,
    com_position: Any,
    com_velocity: Any,
    extra_topics: Mapping[str, Any] | None = None,
    metadata: Mapping[str, Mapping[str, str]] | None = None,
    *,
    compression: str = "zstd",
    message_topics: Mapping[str, Any] | None = None,
) -> None:
    """Write the ``jaxest filter`` output (atomically): one ``/estimate`` message a step.

    Args:
        path: output MCAP file.
        t: (T,) plan ``log_time`` of each step; pass the input's integer ns (``Log.t_ns``) so
            the timestamps match exactly (float seconds are accepted and rounded to ns).
        x_V: (T, 6) filtered front-view states (phi, z, y, dphi, dz, dy) [rad, m, m, rad/s,
            m/s, m/s].
        x_S: (T, 6) filtered side-view states (phi, z, x, dphi, dz, dx).
        P_V_diag: (T, 6) covariance diagonal of x_V (squared units of the states).
        P_S_diag: (T, 6) covariance diagonal of x_S.
        com_position: (T, 3) COM in I [m].
        com_velocity: (T, 3) COM velocity in I [m/s].
        extra_topics: optional ``{topic: {field: (T, ...) array}}`` written on the same
            timestamps; each topic gets a jsonschema named ``jaxest.<CamelCaseTopic>`` (e.g.
            ``/smoothed`` -> ``jaxest.Smoothed``) unless given as ``(schema_name, {field: arr})``.
            Non-finite floats are written as ``null``.
        metadata: optional ``{record name: {key: value}}`` metadata records (values as str).
        compression: chunk compression, "zstd" (default), "lz4" or "none".
        message_topics: optional topics of ready-made JSON objects on their own times,
            ``{topic: (schema name, jsonschema bytes, t_ns (n,), iterable of n dicts)}``
            (e.g. :func:`jaxest.foxglove.topics`).

    Raises:
        ValueError: wrong shapes or times; nothing is written then.
    """
    t_ns = _times_ns(t, "write_estimate t")
    T = t_ns.shape[0]
    values = dict(
        x_V=x_V,
        x_S=x_S,
        P_V_diag=P_V_diag,
        P_S_diag=P_S_diag,
        com_position=com_position,
        com_velocity=com_velocity,
    )
    arrays = [_field_array(values[n], T, k, f"/estimate {n}", False) for n, k in ESTIMATE_FIELDS]
    streams = [
        _json_stream(
            "/estimate",
            "jaxest.Estimate",
            _schema_json("jaxest.Estimate", ESTIMATE_FIELDS, True),
            t_ns,
            [n for n, _ in ESTIMATE_FIELDS],
            arrays,
            np.arange(T),
        )
    ]
    for topic, spec in (extra_topics or {}).items():
        if topic == "/estimate" or not isinstance(topic, str) or not topic:
            raise ValueError(f"extra topic name {topic!r} is not allowed")
        streams.append(_extra_stream(topic, spec, t_ns))
    for topic, (schema, schema_data, times, objs) in (message_topics or {}).items():
        times = np.asarray(times, np.int64)
        if times.size:
            streams.append(_Stream(topic, schema, schema_data, times, map(_dumps, objs)))
    _write_mcap(
        os.fspath(path),
        streams,
        {k: dict(v) for k, v in (metadata or {}).items()},
        compression,
        1 << 20,
    )


def read_topics(path: str | os.PathLike, topics: Sequence[str]) -> dict:
    """Read JSON topics of an output file (``/estimate`` and friends) into arrays.

    Returns ``{topic: {"t_ns": (T,) int64, field: (T, ...) float64}}`` for the topics present.
    Raises :class:`jaxest.io.LogFormatError` for a file that is not a readable MCAP file.
    """
    from mcap.reader import make_reader

    rows: dict = {t: [] for t in topics}
    times: dict = {t: [] for t in topics}
    try:
        with open(path, "rb") as fh:
            for _, channel, message in make_reader(fh).iter_messages(topics=list(topics)):
                rows[channel.topic].append(json.loads(message.data))
                times[channel.topic].append(message.log_time)
    except Exception as exc:  # the mcap reader raises many types for a broken file
        raise LogFormatError(str(path),
                             f"cannot read MCAP file ({type(exc).__name__}: {exc})") from exc
    out = {}
    for t in topics:
        if not rows[t]:
            continue
        fields = {k: np.asarray([r[k] for r in rows[t]], dtype=np.float64) for k in rows[t][0]}
        out[t] = {"t_ns": np.asarray(times[t], dtype=np.int64), **fields}
    return out
