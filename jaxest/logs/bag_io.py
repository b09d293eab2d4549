"""ROS bags at the byte level: reading the mapped topics of a rosbag2 (MCAP or SQLite
storage) or ROS 1 bag (:func:`_read_topics`, for :func:`jaxest.logs.bags.convert`), and the
inverse, writing a LOG_FORMAT.md log as the bag a robot would record (:func:`write_bag`, for
the tests, the benchmarks and trying a map).

Messages are read with ``rosbags``' reader and decoded per topic in batches of
:data:`_BATCH`: the fixed-layout ``sensor_msgs/msg/Imu`` and ``geometry_msgs`` wrenches by
:mod:`jaxest.logs.cdr` (vectorised, 0.6 us a message), anything else (ROS 1 bags, other
encapsulations) by ``rosbags``' deserialiser; the plan's ``std_msgs/msg/String`` messages
stay UTF-8 text for :mod:`jaxest.logs.decode`. Times are integer ns. Bad input is refused
with :class:`~jaxest.logs.errors.LogFormatError` naming the bag, the topic and the first
offending message.

This module imports numpy and ``rosbags``; never JAX.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from jaxest import rotations
from jaxest.logs import cdr
from jaxest.logs.atomic import atomic_path
from jaxest.logs.decode import _loads_all
from jaxest.logs.errors import LogFormatError

__all__ = ["BAG_FRAMES", "BAG_TOPICS", "IMU_TYPE", "PLAN_TYPE", "WRENCH_TYPES", "write_bag"]

IMU_TYPE = "sensor_msgs/msg/Imu"
WRENCH_TYPES = ("geometry_msgs/msg/WrenchStamped", "geometry_msgs/msg/Wrench")
PLAN_TYPE = "std_msgs/msg/String"
_BATCH = 65536  # raw messages held per topic before they are decoded


# ----------------------------------------------------------------------------------------------
# Reading the bag
# ----------------------------------------------------------------------------------------------
class _Raw(NamedTuple):
    receive_ns: np.ndarray  # (n,) int64
    decoded: cdr.Decoded | None  # sensors
    texts: list[bytes] | None  # the plan's String messages, UTF-8


def _connections(reader: Any, bag: str, topic: str, types: tuple[str, ...]) -> list:
    conns = [c for c in reader.connections if c.topic == topic]
    if not conns:
        have = sorted({c.topic for c in reader.connections})
        raise LogFormatError(bag, f"the map's topic is not in the bag (it has {have})", topic)
    for c in conns:
        if c.msgtype not in types:
            raise LogFormatError(bag, f"unexpected message type {c.msgtype!r}; expected "
                                 + " or ".join(repr(t) for t in types), topic)
    if len({c.msgtype for c in conns}) > 1:
        raise LogFormatError(bag, "several message types on one topic", topic)
    return conns


def _is_cdr(conn: Any) -> bool:
    ext = getattr(conn, "ext", None)
    return getattr(ext, "serialization_format", None) == "cdr"


def _decode(reader: Any, bag: str, topic: str, msgtype: str, cdr_ok: bool, datas: list,
            times: list, start: int) -> cdr.Decoded | list[bytes]:
    if msgtype == PLAN_TYPE:
        out = []
        for i, d in enumerate(datas):
            try:
                out.append(str(reader.deserialize(d, msgtype).data).encode() if not cdr_ok
                           else _cdr_string(d))
            except Exception as exc:
                raise LogFormatError(bag, f"not a valid {msgtype} ({exc})", topic, start + i,
                                     times[i]) from None
        return out
    fast = cdr.decode(msgtype, datas) if cdr_ok else None
    if fast is not None:
        return fast
    try:
        return cdr.decode_slow(msgtype, datas, lambda d: reader.deserialize(d, msgtype))
    except Exception as exc:
        i = getattr(exc, "index", 0)
        raise LogFormatError(bag, f"not a valid {msgtype} ({type(exc).__name__}: {exc})",
                             topic, start + i, times[i]) from None


def _cdr_string(d: bytes | memoryview) -> bytes:
    """The UTF-8 bytes of a CDR ``std_msgs/msg/String``."""
    if bytes(d[:2]) != b"\x00\x01" or len(d) < 9:
        raise ValueError("not little-endian CDR")
    n = int.from_bytes(d[4:8], "little")
    if n < 1 or 8 + n > len(d) or d[8 + n - 1] != 0:
        raise ValueError("bad string length")
    return bytes(d[8:8 + n - 1])


def _concat(parts: list) -> cdr.Decoded | list[bytes]:
    if isinstance(parts[0], list):
        return [t for p in parts for t in p]
    stamped = parts[0].stamp_ns is not None
    return cdr.Decoded(
        np.concatenate([p.stamp_ns for p in parts]) if stamped else None,
        [f for p in parts for f in p.frame_id] if stamped else None,
        {k: np.concatenate([p.fields[k] for p in parts]) for k in parts[0].fields})


def _read_topics(bag: str, wanted: dict[str, tuple[str, ...]], progress=None
                 ) -> dict[str, _Raw]:
    """Every message of the ``wanted`` topics (topic -> accepted types), decoded per topic in
    batches of :data:`_BATCH` (bounded memory); ``progress(done, total)`` after each batch."""
    from rosbags.highlevel import AnyReader

    try:
        reader = AnyReader([Path(bag)])
        reader.open()
    except Exception as exc:  # rosbags raises several types for a missing or broken bag
        raise LogFormatError(bag, f"not a readable ROS bag ({type(exc).__name__}: {exc})"
                             ) from None
    try:
        conns = {t: _connections(reader, bag, t, types) for t, types in wanted.items()}
        by_id = {}
        for t, cs in conns.items():
            for c in cs:
                by_id[id(c)] = t
        msgtype = {t: cs[0].msgtype for t, cs in conns.items()}
        cdr_ok = {t: all(_is_cdr(c) for c in cs) for t, cs in conns.items()}
        pending: dict[str, tuple[list, list]] = {t: ([], []) for t in wanted}
        parts: dict[str, list] = {t: [] for t in wanted}
        times_all: dict[str, list] = {t: [] for t in wanted}
        count = dict.fromkeys(wanted, 0)

        def flush(t: str) -> None:
            datas, times = pending[t]
            if datas:
                parts[t].append(_decode(reader, bag, t, msgtype[t], cdr_ok[t], datas, times,
                                        count[t]))
                times_all[t].append(np.asarray(times, np.int64))
                count[t] += len(datas)
                pending[t] = ([], [])

        every = [c for cs in conns.values() for c in cs]
        total = sum(c.msgcount for c in every)
        for conn, stamp, data in reader.messages(connections=every):
            t = by_id[id(conn)]
            datas, times = pending[t]
            datas.append(data)
            times.append(stamp)
            if len(datas) >= _BATCH:
                flush(t)
                if progress is not None:
                    progress(sum(count.values()), total)
        for t in wanted:
            flush(t)
            if not parts[t]:
                raise LogFormatError(bag, "the topic has no messages", t)
        out = {}
        for t in wanted:
            dec = _concat(parts[t])
            rec = np.concatenate(times_all[t])
            out[t] = _Raw(rec, None if isinstance(dec, list) else dec,
                          dec if isinstance(dec, list) else None)
        return out
    finally:
        reader.close()


# ----------------------------------------------------------------------------------------------
# The inverse: a log as a ROS 2 bag (tests, benchmarks, trying a map)
# ----------------------------------------------------------------------------------------------
#: The bag topics and frames :func:`write_bag` uses, as a robot's software might name them.
BAG_TOPICS = {"/plan": "/jaxest/plan", "/imu": "/imu/data", "/ft/right": "/r_foot/ft",
              "/ft/left": "/l_foot/ft"}
BAG_FRAMES = {"/imu": "imu_link", "/ft/right": "r_ft_sensor", "/ft/left": "l_ft_sensor"}


def _log_messages(path: str) -> dict[str, tuple[np.ndarray, list]]:
    """Every message of the LOG_FORMAT topics of a log as (log_time ns, decoded JSON)."""
    from mcap.reader import make_reader

    out: dict[str, tuple[list, list]] = {}
    with open(path, "rb") as fh:
        for _schema, ch, msg in make_reader(fh).iter_messages(topics=list(BAG_TOPICS)):
            t, objs = out.setdefault(ch.topic, ([], []))
            t.append(msg.log_time)
            objs.append(msg.data)
    return {k: (np.asarray(t, np.int64), v) for k, (t, v) in out.items()}


def _floats(objs: list[dict], name: str, k: int) -> np.ndarray:
    """(n, k) field ``name`` of decoded JSON messages, null as NaN."""
    return np.asarray([[np.nan] * k if o[name] is None else
                       [np.nan if v is None else v for v in o[name]] for o in objs], np.float64)


def _as_ros1(store1: Any, msg: Any) -> Any:
    """A ROS 2 message object as the ROS 1 type of the same name (fields ROS 2 lacks, such
    as ``header.seq``, are 0)."""
    import dataclasses

    cls = store1.types[msg.__msgtype__]
    values = {}
    for f in dataclasses.fields(cls):
        v = getattr(msg, f.name, 0)
        values[f.name] = _as_ros1(store1, v) if hasattr(v, "__msgtype__") else v
    return cls(**values)


def write_bag(log_path: str | os.PathLike, bag_path: str | os.PathLike, *,
              storage: str = "mcap", imu_rotation=(0.0, 0.0, 0.0, 1.0),
              ft_rotation=(0.0, 0.0, 0.0, 1.0), ft_offset=(0.0, 0.0, 0.0),
              latency_ns: int = 250_000, map_path: str | os.PathLike | None = None) -> None:
    """Write the LOG_FORMAT log ``log_path`` as a rosbag2 (``storage`` "mcap" or "sqlite3")
    or a ROS 1 bag (``storage`` "ros1", ``bag_path`` a ``.bag`` file) the way a robot would
    record it: topics :data:`BAG_TOPICS`, the IMU rotated by its
    mounting ``imu_rotation`` (quaternion of the sensor frame in the IMU frame), the wrenches
    as the sensors read them (frame ``ft_rotation`` in T, origin ``ft_offset`` from K/L, the
    foot's load: sign -1), ``header.stamp`` the log's sample time and the receive time
    ``latency_ns`` later; the plan as ``std_msgs/msg/String`` JSON at its log time. With
    ``map_path``, also writes the map file that converts it back (:func:`convert`)."""
    from rosbags.typesys import Stores, get_typestore

    if storage not in ("mcap", "sqlite3", "ros1"):
        raise ValueError(f"storage must be 'mcap', 'sqlite3' or 'ros1', got {storage!r}")
    store = get_typestore(Stores.ROS2_HUMBLE)
    msgs = _log_messages(os.fspath(log_path))
    # (receive times, payloads, topic, type)
    streams: list[tuple[np.ndarray, Sequence[bytes | memoryview], str, str]] = []
    t, objs = msgs["/plan"]
    streams.append((t, [store.serialize_cdr(store.types[PLAN_TYPE](o.decode()), PLAN_TYPE)
                        for o in objs], BAG_TOPICS["/plan"], PLAN_TYPE))
    Rm = rotations.matrix(np.asarray(imu_rotation, np.float64))
    t, objs = msgs["/imu"][0], _loads_all(msgs["/imu"][1])[0]
    fields = {"orientation": rotations.multiply(_floats(objs, "orientation", 4),
                                       np.asarray(imu_rotation, np.float64)),
              "angular_velocity": _floats(objs, "angular_velocity", 3) @ Rm,
              "linear_acceleration": _floats(objs, "linear_acceleration", 3) @ Rm}
    streams.append((t + latency_ns, cdr.encode(IMU_TYPE, fields, t, BAG_FRAMES["/imu"]),
                    BAG_TOPICS["/imu"], IMU_TYPE))
    Rf = rotations.matrix(np.asarray(ft_rotation, np.float64))
    off = np.asarray(ft_offset, np.float64)
    for topic in ("/ft/right", "/ft/left"):
        if topic not in msgs:
            continue
        t, objs = msgs[topic][0], _loads_all(msgs[topic][1])[0]
        force, torque = _floats(objs, "force", 3), _floats(objs, "torque", 3)
        fields = {"force": -force @ Rf, "torque": -(torque - np.cross(off, force)) @ Rf}
        streams.append((t + latency_ns, cdr.encode(WRENCH_TYPES[0], fields, t, BAG_FRAMES[topic]),
                        BAG_TOPICS[topic], WRENCH_TYPES[0]))
    times = np.concatenate([s[0] for s in streams])
    which = np.concatenate([np.full(len(s[0]), j) for j, s in enumerate(streams)])
    order = np.lexsort((which, times))
    writer: Writer1 | Writer
    payload: Callable[[bytes | memoryview, str], memoryview] | None
    if storage == "ros1":
        from rosbags.rosbag1 import Writer as Writer1

        writer = Writer1(Path(bag_path))
        store1 = get_typestore(Stores.ROS1_NOETIC)

        # ROS 1: a Header with its seq
        def payload(data: bytes | memoryview, msgtype: str) -> memoryview:
            return store1.serialize_ros1(_as_ros1(store1, store.deserialize_cdr(data, msgtype)),
                                         msgtype)
    else:
        from rosbags.rosbag2 import StoragePlugin, Writer

        plugin = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}[storage]
        writer = Writer(Path(bag_path), version=9, storage_plugin=plugin)
        payload = None
    with writer as w:
        conns = [w.add_connection(s[2], s[3], typestore=store1 if storage == "ros1" else store)
                 for s in streams]
        pos = [0] * len(streams)
        for j, tn in zip(which[order].tolist(), times[order].tolist()):
            data = streams[j][1][pos[j]]
            w.write(conns[j], tn, data if payload is None else payload(data, streams[j][3]))
            pos[j] += 1
    if map_path is not None:
        q = lambda v: "[" + ", ".join(repr(float(x)) for x in v) + "]"  # noqa: E731
        text = [f'time = "header"\nsource = "sim"\nscenario = "{Path(log_path).stem}"\n',
                f'[plan]\ntopic = "{BAG_TOPICS["/plan"]}"\n',
                f'[imu]\ntopic = "{BAG_TOPICS["/imu"]}"\nframe = "{BAG_FRAMES["/imu"]}"\n'
                f"rotation = {q(imu_rotation)}\n"]
        for topic, side in (("/ft/right", "right"), ("/ft/left", "left")):
            if topic in msgs:
                text.append(f'[ft.{side}]\ntopic = "{BAG_TOPICS[topic]}"\n'
                            f'frame = "{BAG_FRAMES[topic]}"\nrotation = {q(ft_rotation)}\n'
                            f"offset = {q(ft_offset)}\nsign = -1\n")
        with atomic_path(map_path) as tmp, open(tmp, "w") as fh:
            fh.write("\n".join(text))
