"""MCAP framing for the reader: one pass over a file (:func:`_scan`), records framed with
:mod:`struct`, chunks decompressed and CRC-checked, contract messages decoded batch by batch.

The ``mcap`` package parses the schema, channel and metadata records; its per-message readers
cost 3-6 us a message, more than the JSON decode, so messages are framed here and gathered per
channel into batches of :data:`_BATCH` that :mod:`jaxest.logs.decode` turns into column
blocks. Memory stays bounded by the decoded blocks plus one batch a channel. Within a channel
``log_time`` (integer ns) must be strictly increasing; the first message that breaks this is
refused with :class:`~jaxest.logs.errors.LogFormatError` naming its index and time, and so
are a file that is not MCAP, a truncated one and a CRC mismatch.

This module imports numpy, ``mcap`` (and ``zstandard``/``lz4`` for compressed chunks); never
JAX.
"""

from __future__ import annotations

import functools
import io as _stdio
import os
import struct
import zlib
from collections.abc import Callable, Iterator
from typing import Any, NamedTuple

import numpy as np

from jaxest.logs.decode import _make_decoder
from jaxest.logs.errors import LogFormatError
from jaxest.logs.topics import _SPECS

_BATCH = 8192  # messages decoded at once per channel (bounds memory, amortises numpy calls)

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


class _State(NamedTuple):
    """The state of one pass over a file, filled as the records come (internal)."""

    path: str
    channels: dict[int, Any]  # channel id -> mcap.records.Channel
    schemas: dict[int, Any]  # schema id -> mcap.records.Schema
    pend: dict[int, list]  # contract channels: [times, datas, may hold JSON booleans]
    blocks: dict[int, list]  # contract channels: the decoded _Blocks
    counts: dict[int, int]  # channel id -> messages seen (decoded or not)
    last_t: dict[int, int]  # contract channel id -> log_time of its last decoded message
    decoders: dict[int, Callable]  # contract channel id -> its batch decoder
    metadata: dict[str, dict[str, str]]
    skip: frozenset[str] = frozenset()  # contract topics only counted, not decoded


def _scan(path: str, skip: frozenset[str] = frozenset()) -> _Scan:
    """One pass over the file: frame records, decode contract topics batch by batch. The
    topics in ``skip`` are counted like any other channel's, not decoded or checked."""
    from mcap.exceptions import McapError

    st = _State(path, {}, {}, {}, {}, {}, {}, {}, {}, frozenset(skip))
    in_summary = False
    size = os.path.getsize(path)
    with open(path, "rb") as f:
        try:
            for op, body in _iter_top_records(path, f, size):
                if op == _OP_DATA_END:
                    in_summary = True
                else:
                    _on_record(st, op, body, in_summary)
        except LogFormatError:
            raise
        except (struct.error, UnicodeDecodeError, EOFError, McapError) as exc:
            # cut or garbled records, as found by struct or by the mcap package's parsers
            raise LogFormatError(
                path, f"truncated or corrupted MCAP file ({type(exc).__name__}: {exc})"
            ) from exc
    for cid in st.pend:
        _flush(st, cid)
        if cid not in st.decoders:  # a contract channel without messages: still check its schema
            _make_decoder(path, st.channels[cid], st.schemas, None, None)
    return _Scan(st.channels, st.schemas, st.blocks, st.counts, st.metadata)


def _on_record(st: _State, op: int, body: bytes, in_summary: bool) -> None:
    """Take in one top-level record. After the DataEnd record (``in_summary``), the summary
    section's copies of schemas and channels are skipped; metadata counts wherever it is."""
    if op == _OP_CHUNK:
        _on_chunk(st, body)
    elif op == _OP_METADATA:
        from mcap.records import Metadata

        md = _parse_with_mcap(Metadata, body)
        st.metadata[md.name] = dict(md.metadata)
    elif in_summary:
        return
    elif op == _OP_MESSAGE:
        if len(body) < 22:
            raise LogFormatError(st.path, "corrupted MCAP file: message record too short")
        cid, _seq, lt, _pt = _MSG.unpack_from(body, 0)
        _on_message(st, cid, lt, body[22:])
    elif op == _OP_SCHEMA:
        from mcap.records import Schema

        sc = _parse_with_mcap(Schema, body)
        st.schemas.setdefault(sc.id, sc)
    elif op == _OP_CHANNEL:
        from mcap.records import Channel

        _on_channel(st, _parse_with_mcap(Channel, body))


def _on_chunk(st: _State, body: bytes) -> None:
    """Take in a Chunk record's messages, then decode every batch that is full."""
    _scan_chunk(
        st.path,
        _decompress(st.path, body),
        st.pend,
        functools.partial(_on_message, st),
        functools.partial(_on_channel, st),
        st.schemas,
    )
    for cid, acc in st.pend.items():
        if len(acc[0]) >= _BATCH:
            _flush(st, cid)


def _on_channel(st: _State, ch: Any) -> None:
    """Register a Channel record (the first one of an id counts); a contract topic's channel
    gets a pending batch."""
    if ch.id in st.channels:
        return
    st.channels[ch.id] = ch
    st.counts[ch.id] = 0
    if ch.topic in _SPECS and ch.topic not in st.skip:
        st.pend[ch.id] = [[], [], False]
        st.blocks[ch.id] = []


def _on_message(st: _State, cid: int, log_time: int, data: bytes) -> None:
    """Count a message; hold a contract channel's for its batch (decoded when full)."""
    if cid not in st.channels:
        raise LogFormatError(
            st.path, f"corrupted MCAP file: message on channel id {cid} with no Channel record"
        )
    acc = st.pend.get(cid)
    if acc is None:
        st.counts[cid] += 1
        return
    acc[0].append(log_time)
    acc[1].append(data)
    acc[2] = acc[2] or b"true" in data or b"false" in data
    if len(acc[0]) >= _BATCH:
        _flush(st, cid)


def _flush(st: _State, cid: int) -> None:
    """Decode channel ``cid``'s pending batch into a block; refuse a log_time that is out of
    int64 or not after its predecessor (the messages before it are decoded first, so that
    an error in one of them is the one reported)."""
    path = st.path
    times, datas, suspect = st.pend[cid]
    if not times:
        return
    st.pend[cid] = [[], [], False]
    ch = st.channels[cid]
    t = np.asarray(times, dtype=np.int64) if max(times) < 2**63 else None
    if t is None:
        raise LogFormatError(path, "log_time does not fit in int64", ch.topic, st.counts[cid])
    start = st.counts[cid]
    if cid not in st.decoders:
        st.decoders[cid] = _make_decoder(path, ch, st.schemas, start, int(t[0]))
    bad = _first_time_violation(t, st.last_t.get(cid))
    stop = len(t) if bad is None else bad
    if stop:
        st.blocks[cid].append(st.decoders[cid](t[:stop], datas[:stop], start, suspect))
    if bad is not None:
        prev = int(t[bad - 1]) if bad else st.last_t[cid]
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
    st.last_t[cid] = int(t[-1])
    st.counts[cid] = start + len(t)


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
