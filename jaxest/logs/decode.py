"""Decoding a batch of one channel's messages into a column block (:class:`_Block`).

A contract channel's encoding and schema are checked once (:func:`_make_decoder`), then its
messages are decoded a batch at a time (``jaxest.logs.mcap_scan._BATCH`` per channel):

* JSON (``jaxest.Plan``, ``jaxest.Imu``, ``jaxest.Wrench``, ``jaxest.Truth``): orjson decodes
  the batch, and a vectorised conversion (:func:`_columns_fast`) fills one float64 column
  per field; anything that is not plain and valid (null, non-finite, a wrong type or length,
  a JSON boolean among numbers) takes the checked path (:func:`_columns_checked`), which
  reads non-finite sensor values as missing samples and raises
  :class:`~jaxest.logs.errors.LogFormatError` at the first message that breaks the contract,
  naming its index, ``log_time`` and field;
* ROS 2 ``cdr`` (``sensor_msgs/msg/Imu``, ``geometry_msgs/msg/WrenchStamped`` or ``Wrench``):
  :mod:`jaxest.logs.cdr`'s fixed layouts, ``mcap_ros2``'s decoder for anything else.

A block holds ``t_ns`` (n,) int64, ``cols`` {field: (n,) or (n, k) float64 in the contract's
SI units}, ``valid`` (n,) bool (every field finite) and, for ``/plan``, the stance switches.

This module imports numpy and (optionally) ``orjson`` and ``mcap_ros2``; never JAX.
"""

from __future__ import annotations

import json
import math
from array import array
from collections.abc import Callable, Sequence
from itertools import chain
from operator import itemgetter
from types import ModuleType
from typing import Any, NamedTuple

import numpy as np

from jaxest.logs.errors import LogFormatError, _short
from jaxest.logs.topics import _SPECS, _Spec

_orjson: ModuleType | None
try:  # optional fast JSON; the standard library is the fallback (and reads NaN/Infinity tokens)
    import orjson as _orjson
except ImportError:  # pragma: no cover - exercised only without orjson
    _orjson = None


class _Block(NamedTuple):
    """A decoded batch of one channel's messages (internal)."""

    t_ns: np.ndarray  # (n,) int64
    cols: dict[str, np.ndarray]  # field -> (n,) or (n, k) float64
    valid: np.ndarray  # (n,) bool, all fields finite
    switch: np.ndarray | None  # plan only: (n,) bool
    shift: np.ndarray | None  # plan only: (n, 2)
    yaw: np.ndarray | None  # plan only: (n,)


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
    Wrench), mapped field for field onto the JSON fields: vectorised (:mod:`jaxest.logs.cdr`), and
    message by message with ``decode`` where a message falls outside its fixed layouts."""
    from jaxest.logs import cdr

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
