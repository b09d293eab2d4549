"""A fast MCAP writer for many small messages (the outputs and converted logs of jaxest).

The ``mcap`` package's writer spends about 5 us of Python per message (record objects, a
buffer per field); a 10-minute estimate with its health topics is over a million messages.
This writer builds each chunk's records with one ``struct.pack`` per message and writes the
chunk, its message indexes and the summary (schemas, channels, statistics, chunk and
metadata indexes, summary offsets, footer) of the MCAP specification
(https://mcap.dev/spec) itself, with the chunk, data-section and summary CRCs. The files are
read back by the ``mcap`` package's readers, :func:`jaxest.io.read_log` and, in the tests,
the TypeScript ``@mcap/core`` reader that Foxglove uses.

This module imports the standard library, ``zstandard`` and ``lz4`` only.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Iterable, Mapping, Sequence
from typing import BinaryIO

MAGIC = b"\x89MCAP0\r\n"
HEADER, FOOTER, SCHEMA, CHANNEL, MESSAGE, CHUNK, MESSAGE_INDEX, CHUNK_INDEX = range(1, 9)
STATISTICS, METADATA, METADATA_INDEX, SUMMARY_OFFSET, DATA_END = 0x0B, 0x0C, 0x0D, 0x0E, 0x0F

_MESSAGE = struct.Struct("<BQHIQQ")  # opcode, record length, channel, sequence, log, publish
_U16, _U32, _U64 = struct.Struct("<H"), struct.Struct("<I"), struct.Struct("<Q")


def _string(s: str) -> bytes:
    b = s.encode()
    return _U32.pack(len(b)) + b


def _map(d: Mapping[str, str]) -> bytes:
    body = b"".join(_string(k) + _string(v) for k, v in d.items())
    return _U32.pack(len(body)) + body


def _record(opcode: int, body: bytes) -> bytes:
    return struct.pack("<BQ", opcode, len(body)) + body


def _compressor(compression: str):
    if compression == "zstd":
        import zstandard

        return "zstd", zstandard.ZstdCompressor().compress
    if compression == "lz4":
        import lz4.frame

        return "lz4", lz4.frame.compress
    if compression in ("none", ""):
        return "", None
    raise ValueError(f"compression must be 'zstd', 'lz4' or 'none', got {compression!r}")


class _Out:
    """The file with its position and the running CRC of the data section."""

    def __init__(self, f: BinaryIO) -> None:
        self.f, self.pos, self.crc = f, 0, 0

    def write(self, b: bytes) -> int:
        start = self.pos
        self.f.write(b)
        self.pos += len(b)
        self.crc = zlib.crc32(b, self.crc)
        return start


def write(
    f: BinaryIO,
    schemas: Sequence[tuple[str, str, bytes]],
    channels: Sequence[tuple[int, str, str]],
    messages: Iterable[tuple[int, int, bytes]],
    metadata: Mapping[str, Mapping[str, str]] | None = None,
    *,
    compression: str = "zstd",
    chunk_size: int = 1 << 20,
    library: str = "jaxest",
) -> None:
    """Write an MCAP file to ``f``.

    Args:
        schemas: ``(name, encoding, data)`` per schema; schema ids are 1, 2, ... in order.
        channels: ``(schema index into schemas, topic, message_encoding)``; channel ids are
            0, 1, ... in order.
        messages: ``(channel id, log_time ns, data)`` in log_time order; publish_time is
            log_time, sequence counts per channel from 0.
        metadata: metadata records, ``{name: {key: value}}``.
        compression: chunk compression, "zstd", "lz4" or "none".
        chunk_size: uncompressed bytes of records per chunk (a chunk closes after the
            message that crosses it).
    """
    name, compress = _compressor(compression)
    out = _Out(f)
    out.write(MAGIC)
    out.write(_record(HEADER, _string("") + _string(library)))
    schema_records = [_record(SCHEMA, _U16.pack(i + 1) + _string(n) + _string(enc)
                              + _U32.pack(len(data)) + data)
                      for i, (n, enc, data) in enumerate(schemas)]
    channel_records = [_record(CHANNEL, _U16.pack(cid) + _U16.pack(s + 1) + _string(topic)
                               + _string(enc) + _map({}))
                       for cid, (s, topic, enc) in enumerate(channels)]
    for r in schema_records + channel_records:
        out.write(r)

    n_ch = len(channels)
    seq = [0] * n_ch
    counts = [0] * n_ch
    chunk_indexes: list[bytes] = []
    parts: list[bytes] = []
    size = 0
    index: list[list[tuple[int, int]]] = [[] for _ in range(n_ch)]
    t_first = t_last = None
    start = end = 0

    def flush() -> None:
        nonlocal parts, size, index
        records = b"".join(parts)
        data = compress(records) if compress is not None else records
        body = (_U64.pack(start) + _U64.pack(end) + _U64.pack(len(records))
                + _U32.pack(zlib.crc32(records)) + _string(name) + _U64.pack(len(data)) + data)
        chunk_at = out.write(_record(CHUNK, body))
        chunk_len = out.pos - chunk_at
        offsets = {}
        index_at = out.pos
        for cid, entries in enumerate(index):
            if entries:
                pairs = b"".join(_U64.pack(t) + _U64.pack(o) for t, o in entries)
                offsets[cid] = out.write(_record(MESSAGE_INDEX, _U16.pack(cid)
                                                 + _U32.pack(len(pairs)) + pairs))
        offset_map = b"".join(_U16.pack(c) + _U64.pack(o) for c, o in offsets.items())
        chunk_indexes.append(_record(CHUNK_INDEX, _U64.pack(start) + _U64.pack(end)
                                     + _U64.pack(chunk_at) + _U64.pack(chunk_len)
                                     + _U32.pack(len(offset_map)) + offset_map
                                     + _U64.pack(out.pos - index_at) + _string(name)
                                     + _U64.pack(len(data)) + _U64.pack(len(records))))
        parts, size, index = [], 0, [[] for _ in range(n_ch)]

    pack = _MESSAGE.pack
    for cid, t, data in messages:
        if not parts:
            start = t
        rec = pack(MESSAGE, 22 + len(data), cid, seq[cid], t, t)
        index[cid].append((t, size))
        parts.append(rec)
        parts.append(data)
        size += 31 + len(data)
        seq[cid] += 1
        counts[cid] += 1
        end = t
        t_first = t if t_first is None else t_first
        t_last = t
        if size >= chunk_size:
            flush()
    if parts:
        flush()

    metadata_indexes = []
    for key, values in (metadata or {}).items():
        rec = _record(METADATA, _string(key) + _map({str(k): str(v) for k, v in values.items()}))
        at = out.write(rec)
        metadata_indexes.append(_record(METADATA_INDEX, _U64.pack(at) + _U64.pack(len(rec))
                                        + _string(key)))
    out.write(_record(DATA_END, _U32.pack(out.crc)))

    summary_start = out.pos
    out.crc = 0
    stats_counts = b"".join(_U16.pack(c) + _U64.pack(n) for c, n in enumerate(counts))
    statistics = _record(STATISTICS, _U64.pack(sum(counts)) + _U16.pack(len(schemas))
                         + _U32.pack(n_ch) + _U32.pack(0) + _U32.pack(len(metadata or {}))
                         + _U32.pack(len(chunk_indexes)) + _U64.pack(t_first or 0)
                         + _U64.pack(t_last or 0) + _U32.pack(len(stats_counts)) + stats_counts)
    groups = []
    for opcode, records in ((SCHEMA, schema_records), (CHANNEL, channel_records),
                            (STATISTICS, [statistics]), (CHUNK_INDEX, chunk_indexes),
                            (METADATA_INDEX, metadata_indexes)):
        if records:
            at = out.pos
            for r in records:
                out.write(r)
            groups.append((opcode, at, out.pos - at))
    summary_offset_start = out.pos
    for opcode, at, length in groups:
        out.write(_record(SUMMARY_OFFSET, bytes([opcode]) + _U64.pack(at) + _U64.pack(length)))
    footer_head = struct.pack("<BQ", FOOTER, 20) + _U64.pack(summary_start) + _U64.pack(
        summary_offset_start)
    crc = zlib.crc32(footer_head, out.crc)
    out.write(footer_head + _U32.pack(crc))
    out.write(MAGIC)
