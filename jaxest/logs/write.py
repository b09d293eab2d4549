"""Writing LOG_FORMAT.md files: input logs (:func:`write_log`, for the simulator and
``jaxest convert``) and the ``/estimate`` output of ``jaxest filter`` (:func:`write_estimate`).
Every file is written atomically (:func:`jaxest.logs.atomic.atomic_path`): a failure leaves
an existing file as it was.

Messages are JSON (orjson where installed) on ``jsonschema`` channels, SI units, ``log_time``
in integer ns; non-finite sensor values are written as ``null``. The MCAP records are built
by :mod:`jaxest.logs.mcap_writer`, the messages of all topics interleaved in ``log_time``
order and generated a block at a time (bounded memory).

This module imports numpy and (optionally) ``orjson``; never JAX.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import os
import re
from collections.abc import Callable, Iterator, Mapping, Sequence
from types import ModuleType
from typing import Any, NamedTuple

import numpy as np

from jaxest.logs.atomic import atomic_path
from jaxest.logs.topics import _SPECS, _Spec
from jaxest.schema import ESTIMATE_FIELDS, LOLA_ROBOT, PLAN_FIELDS, Fields

_orjson: ModuleType | None
try:  # optional fast JSON; the standard library is the fallback (and writes NaN tokens)
    import orjson as _orjson
except ImportError:  # pragma: no cover - exercised only without orjson
    _orjson = None

__all__ = ["open_estimate", "write_estimate", "write_log"]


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


def _rows(arrays: Sequence[np.ndarray], idx: np.ndarray, block: int = 1024
          ) -> Iterator[tuple[int, tuple]]:
    """Yield ``(i, values)`` for each i of ``idx``: the Python values (lists/floats) of every
    array's row i, converted block by block (bounded memory)."""
    for s in range(0, idx.shape[0], block):
        sel = idx[s : s + block]
        yield from zip(sel.tolist(), zip(*[a[sel].tolist() for a in arrays], strict=True))


def _json_values(a: np.ndarray) -> list[bytes] | None:
    """The JSON text of each row of a (n,) or (n, k) numeric array, as ``orjson`` writes it
    inside an object (non-finite floats as ``null``), from one ``orjson.dumps`` of the whole
    block: no Python object per number. None for other shapes (or without orjson)."""
    if _orjson is None or a.ndim > 2 or a.shape[0] == 0:
        return None
    if a.dtype.isnative and (a.dtype == np.float64 or a.dtype.kind in "biu"):  # as tolist()
        text = _orjson.dumps(np.ascontiguousarray(a), option=_orjson.OPT_SERIALIZE_NUMPY)
    else:  # e.g. float32: its float64 value, as before
        text = _orjson.dumps(a.tolist())
    if a.ndim == 1:  # b"[1.0,2.0]": numbers hold no comma
        return text[1:-1].split(b",")
    if a.shape[1] == 0:
        return [b"[]"] * a.shape[0]
    # b"[[1.0,2.0],[3.0,4.0]]": a row holds no bracket
    return [b"[" + r + b"]" for r in text[2:-2].split(b"],[")]


def _json_objects(names: Sequence[str], arrays: Sequence[np.ndarray], idx: np.ndarray,
                  extra: Callable[[int], dict] | None = None, block: int = 1024
                  ) -> Iterator[bytes]:
    """The JSON bytes of ``{names[j]: arrays[j][i]} | extra(i)`` for each i of ``idx``, in
    order, block by block (bounded memory); byte for byte what :func:`_dumps` writes for that
    dict, built from each field's block of values (:func:`_json_values`) with no Python
    object per number (docs/logs.md, "Writing", has the timings)."""
    keys = [(b"{" if j == 0 else b",") + _dumps(str(n)) + b":" for j, n in enumerate(names)]

    def tail(i: int) -> bytes:  # extra's keys follow the arrays' (dict.update)
        e = extra(i)  # type: ignore[misc]
        return b"," + _dumps(e)[1:] if e else b"}"

    for s in range(0, idx.shape[0], block):
        sel = idx[s : s + block]
        cols = [_json_values(a[sel]) for a in arrays]
        if not names or any(c is None for c in cols):  # the general path, one dict a row
            for i, row in _rows(arrays, sel, block):
                d = dict(zip(names, row, strict=True))
                if extra is not None:
                    d.update(extra(i))
                yield _dumps(d)
            continue
        parts: list[Any] = []
        for k, c in zip(keys, cols, strict=True):
            parts += [itertools.repeat(k), c]
        parts.append(itertools.repeat(b"}") if extra is None else map(tail, sel.tolist()))
        yield from map(b"".join, zip(*parts))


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

    return _Stream(topic, schema, schema_data, t_ns, _json_objects(names, arrays, idx, extra))


class _McapFile:
    """A file of streams being written (:func:`_open_mcap`): :meth:`write` adds streams of
    messages later than every message before; the channels are those of the first call's
    streams (a later stream must be on one of them; an empty one is skipped)."""

    def __init__(self, f: Any, compression: str, chunk_size: int) -> None:
        self._f, self._compression, self._chunk_size = f, compression, chunk_size
        self._writer: Any = None
        self._channel: dict[str, int] = {}
        self._last = -1  # the latest log_time written
        self.metadata: dict[str, dict[str, str]] = {}  # written at the end

    def write(self, streams: Sequence[_Stream]) -> None:
        from jaxest.logs import mcap_writer

        for s in streams:
            if s.t_ns.size and ((np.diff(s.t_ns) <= 0).any() or s.t_ns.min() < 0):
                raise ValueError(f"{s.topic}: log_time must be non-negative, strictly increasing")
        if self._writer is None:
            schemas: list[tuple[str, str, bytes]] = []
            schema_of: dict[tuple[str, bytes], int] = {}
            channels: list[tuple[int, str, str]] = []
            for s in streams:
                key = (s.schema, s.schema_data)
                if key not in schema_of:
                    schema_of[key] = len(schemas)
                    schemas.append((s.schema, "jsonschema", s.schema_data))
                self._channel[s.topic] = len(channels)
                channels.append((schema_of[key], s.topic, "json"))
            self._writer = mcap_writer.Writer(self._f, schemas, channels,
                                              compression=self._compression,
                                              chunk_size=self._chunk_size, library="jaxest.io")
        streams = [s for s in streams if s.t_ns.size]
        for s in streams:
            if s.topic not in self._channel:
                raise ValueError(f"{s.topic}: a topic that the file's first block did not have")
            if int(s.t_ns[0]) <= self._last:
                raise ValueError(f"{s.topic}: log_time {int(s.t_ns[0])} is not after the "
                                 f"messages written before ({self._last})")
        ids = np.array([self._channel[s.topic] for s in streams], np.int64)
        for w, t, payloads in _merged(streams):
            self._writer.add(ids[w], t, payloads)
        if streams:
            self._last = max(int(s.t_ns[-1]) for s in streams)

    def finish(self) -> None:
        meta = {name: {str(k): str(v) for k, v in data.items()}
                for name, data in self.metadata.items()}
        if self._writer is None:
            self.write([])
        self._writer.finish(meta)


@contextlib.contextmanager
def _open_mcap(path: str | os.PathLike, compression: str, chunk_size: int
               ) -> Iterator[_McapFile]:
    """An MCAP file written atomically (:mod:`jaxest.logs.mcap_writer`), its streams added a
    block of time at a time: complete, with its summary and metadata, once the block ends
    without an exception; otherwise never there."""
    if compression not in ("zstd", "lz4", "none", ""):
        raise ValueError(f"compression must be 'zstd', 'lz4' or 'none', got {compression!r}")
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        out = _McapFile(f, compression, chunk_size)
        yield out
        out.finish()
        f.flush()
        os.fsync(f.fileno())


def _write_mcap(
    path: str,
    streams: Sequence[_Stream],
    metadata: Mapping[str, Mapping[str, str]],
    compression: str,
    chunk_size: int,
) -> None:
    """Write streams interleaved in log_time order (ties: stream order) atomically (bad
    times: a ValueError, and no file)."""
    with _open_mcap(path, compression, chunk_size) as out:
        out.write(streams)
        out.metadata = {k: dict(v) for k, v in metadata.items()}


def _merged(streams: Sequence[_Stream], per_stream: int = 4096
            ) -> Iterator[tuple[np.ndarray, np.ndarray, list[bytes]]]:
    """The streams' messages merged in log_time order (ties: stream order), as blocks of
    ``(stream index, log_time, payload)`` of at most ``per_stream`` messages of each stream
    (bounded memory: no merged index of the whole file). A block ends at the earliest time
    by which some stream has given ``per_stream`` messages, and holds every message of every
    stream up to that time, so the blocks in sequence are the one global merge."""
    pos = [0] * len(streams)
    while True:
        left = [j for j, s in enumerate(streams) if pos[j] < s.t_ns.shape[0]]
        if not left:
            return
        end = min(int(streams[j].t_ns[min(pos[j] + per_stream, streams[j].t_ns.shape[0]) - 1])
                  for j in left)
        cut = {j: int(np.searchsorted(streams[j].t_ns, end, "right")) for j in left}
        times = np.concatenate([streams[j].t_ns[pos[j]:cut[j]] for j in left])
        which = np.concatenate([np.full(cut[j] - pos[j], j, np.int64) for j in left])
        order = np.lexsort((which, times))
        w = which[order]
        payloads = np.empty(order.shape[0], object)
        for j in left:  # each stream's next payloads, where they fall
            mine = np.flatnonzero(w == j)
            payloads[mine] = list(itertools.islice(streams[j].payloads, mine.shape[0]))
            pos[j] = cut[j]
        yield w, times[order], payloads.tolist()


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


def _extra_stream(topic: str, spec: Any, t_ns: np.ndarray, rows: np.ndarray) -> _Stream:
    """An extra output topic from ``{field: (T, ...) array}`` or ``(schema_name, {...})``;
    ``rows`` is ``np.arange(T)``, shared by the topics."""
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
    return _json_stream(topic, schema, data, t_ns, names, arrays, rows)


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
    streams = _estimate_streams(t, x_V, x_S, P_V_diag, P_S_diag, com_position, com_velocity,
                                extra_topics, message_topics)
    _write_mcap(os.fspath(path), streams, {k: dict(v) for k, v in (metadata or {}).items()},
                compression, 1 << 20)


def _estimate_streams(t: Any, x_V: Any, x_S: Any, P_V_diag: Any, P_S_diag: Any,
                      com_position: Any, com_velocity: Any,
                      extra_topics: Mapping[str, Any] | None,
                      message_topics: Mapping[str, Any] | None) -> list[_Stream]:
    """The streams of :func:`write_estimate` (its arguments, checked)."""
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
    rows = np.arange(T)
    streams = [
        _json_stream(
            "/estimate",
            "jaxest.Estimate",
            _schema_json("jaxest.Estimate", ESTIMATE_FIELDS, True),
            t_ns,
            [n for n, _ in ESTIMATE_FIELDS],
            arrays,
            rows,
        )
    ]
    for topic, spec in (extra_topics or {}).items():
        if topic == "/estimate" or not isinstance(topic, str) or not topic:
            raise ValueError(f"extra topic name {topic!r} is not allowed")
        streams.append(_extra_stream(topic, spec, t_ns, rows))
    for topic, (schema, schema_data, times, objs) in (message_topics or {}).items():
        times = np.asarray(times, np.int64)
        if times.size:
            streams.append(_Stream(topic, schema, schema_data, times, map(_dumps, objs)))
    return streams


class EstimateFile(NamedTuple):
    """An estimate file being written a block of steps at a time (:func:`open_estimate`)."""

    file: _McapFile

    def add(self, t: Any, x_V: Any, x_S: Any, P_V_diag: Any, P_S_diag: Any,
            com_position: Any, com_velocity: Any, extra_topics: Mapping[str, Any] | None = None,
            message_topics: Mapping[str, Any] | None = None) -> None:
        """The next steps, later than those added before: :func:`write_estimate`'s arguments
        for them (every block the same topics and fields as the first; a message topic may
        have no message in a block)."""
        self.file.write(_estimate_streams(t, x_V, x_S, P_V_diag, P_S_diag, com_position,
                                          com_velocity, extra_topics, message_topics))

    def set_metadata(self, metadata: Mapping[str, Mapping[str, str]]) -> None:
        """The metadata records ``{name: {key: value}}`` written when the file closes."""
        self.file.metadata = {k: dict(v) for k, v in metadata.items()}


@contextlib.contextmanager
def open_estimate(path: str | os.PathLike, *, compression: str = "zstd"
                  ) -> Iterator[EstimateFile]:
    """:func:`write_estimate` a block of steps at a time, for a filter that writes as it
    goes: ``with open_estimate(p) as out: out.add(...); ...; out.set_metadata(...)``. The
    file is the one :func:`write_estimate` writes of the same steps, byte for byte (the
    chunks close where the bytes say, whatever the blocks); it appears, complete, when the
    block ends without an exception, and never otherwise."""
    with _open_mcap(os.fspath(path), compression, 1 << 20) as out:
        yield EstimateFile(out)
