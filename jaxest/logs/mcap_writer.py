"""A fast MCAP writer for many small messages (the outputs and converted logs of jaxest).

The ``mcap`` package's writer spends about 5 us of Python per message (record objects, a
buffer per field); a 10-minute estimate with its health topics is over a million messages.
This writer packs the message headers of a block of messages as one numpy array and writes the
chunk, its message indexes and the summary (schemas, channels, statistics, chunk and
metadata indexes, summary offsets, footer) of the MCAP specification
(https://mcap.dev/spec) itself, with the chunk, data-section and summary CRCs. The files are
read back by the ``mcap`` package's readers, :func:`jaxest.io.read_log` and, in the tests,
the TypeScript ``@mcap/core`` reader that Foxglove uses.

This module imports the standard library, numpy, ``zstandard`` and ``lz4`` only.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Iterable, Iterator, Mapping, Sequence
from typing import BinaryIO, NamedTuple

import numpy as np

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

        # level 1, not the library's 3: on jaxest's JSON chunks it is both faster (a
        # 10-minute estimate's 390 MB of records: 0.7 s instead of 1.6) and smaller
        # (116 MB instead of 131; the log itself 131 instead of 136), and reads faster
        return "zstd", zstandard.ZstdCompressor(level=1).compress
    if compression == "lz4":
        import lz4.frame

        return "lz4", lz4.frame.compress
    if compression in ("none", ""):
        return "", None
    raise ValueError(f"compression must be 'zstd', 'lz4' or 'none', got {compression!r}")


_HEADER = np.dtype([("opcode", "u1"), ("length", "<u8"), ("channel", "<u2"),
                    ("sequence", "<u4"), ("log_time", "<u8"), ("publish_time", "<u8")])
assert _HEADER.itemsize == _MESSAGE.size  # packed, as the specification lays it out


class _Block(NamedTuple):
    """Consecutive messages of one chunk: channel ids, log times, sequence numbers, payload
    lengths and record offsets in the chunk, each (n,), and the n payloads."""

    cid: np.ndarray
    t: np.ndarray
    number: np.ndarray
    lengths: np.ndarray
    offset: np.ndarray
    payloads: Sequence[bytes]

    def records(self) -> list[bytes]:
        """The message records: one header array for the block, then its payloads."""
        n = len(self.payloads)
        head = np.empty(n, _HEADER)
        head["opcode"] = MESSAGE
        head["length"] = 22 + self.lengths
        head["channel"] = self.cid
        head["sequence"] = self.number
        head["log_time"] = self.t
        head["publish_time"] = self.t
        raw = head.tobytes()
        w = _MESSAGE.size
        parts: list[bytes] = [b""] * (2 * n)
        parts[0::2] = [raw[i:i + w] for i in range(0, n * w, w)]
        parts[1::2] = self.payloads
        return parts


def _numbered(cids, times, payloads: Sequence[bytes], seq: np.ndarray) -> _Block | None:
    """A block of messages with their sequence numbers (``seq``: each channel's next one,
    advanced here; the offsets are :func:`_cut`'s); None when it is empty."""
    n = len(payloads)
    if n == 0:
        return None
    cid, t = np.asarray(cids, np.int64), np.asarray(times, np.int64)
    if cid.shape != (n,) or t.shape != (n,):
        raise ValueError(f"a block of {n} messages needs ({n},) channel ids and times")
    number = np.empty(n, np.int64)
    for c in np.unique(cid).tolist():
        mine = cid == c
        k = int(np.count_nonzero(mine))
        number[mine] = seq[c] + np.arange(k)
        seq[c] += k
    lengths = np.fromiter(map(len, payloads), np.int64, n)
    return _Block(cid, t, number, lengths, np.zeros(n, np.int64), payloads)


def _cut(block: _Block, size: int, chunk_size: int) -> Iterator[tuple[_Block, int]]:
    """The block cut where chunks close (after the message that crosses ``chunk_size``),
    starting in a chunk of ``size`` bytes: ``(piece with its record offsets in its chunk,
    that chunk's size after it)``; a size >= chunk_size closes the chunk."""
    rec = _MESSAGE.size + block.lengths
    n, s = rec.shape[0], 0
    while s < n:
        ends = size + np.cumsum(rec[s:])
        e = s + min(int(np.searchsorted(ends, chunk_size, "left")) + 1, n - s)
        piece = _Block(block.cid[s:e], block.t[s:e], block.number[s:e], block.lengths[s:e],
                       ends[:e - s] - rec[s:e], block.payloads[s:e])
        size = int(ends[e - s - 1])
        yield piece, size
        if size >= chunk_size:
            size = 0
        s = e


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


class Writer:
    """An MCAP file written block by block: :meth:`add` blocks of messages in log_time order,
    then :meth:`finish` (the metadata, the summary, the footer). :func:`write` is the same in
    one call; a block given to :meth:`add` may be of any size (the chunks close where the
    bytes say, not where the blocks end), so the file does not depend on how the messages
    were cut into blocks."""

    def __init__(self, f: BinaryIO, schemas: Sequence[tuple[str, str, bytes]],
                 channels: Sequence[tuple[int, str, str]], *, compression: str = "zstd",
                 chunk_size: int = 1 << 20, library: str = "jaxest") -> None:
        self._name, self._compress = _compressor(compression)
        self._out = out = _Out(f)
        self._chunk_size = chunk_size
        out.write(MAGIC)
        out.write(_record(HEADER, _string("") + _string(library)))
        self._schemas = [_record(SCHEMA, _U16.pack(i + 1) + _string(n) + _string(enc)
                                 + _U32.pack(len(data)) + data)
                         for i, (n, enc, data) in enumerate(schemas)]
        self._channels = [_record(CHANNEL, _U16.pack(cid) + _U16.pack(s + 1) + _string(topic)
                                  + _string(enc) + _map({}))
                          for cid, (s, topic, enc) in enumerate(channels)]
        for r in self._schemas + self._channels:
            out.write(r)
        self._seq = np.zeros(len(channels), np.int64)  # each channel's next sequence number
        self._chunk_indexes: list[bytes] = []
        self._chunk: list[_Block] = []  # the current chunk's messages, block by block
        self._size = 0  # its records' bytes
        self._t_first: int | None = None
        self._t_last: int | None = None

    def add(self, cids: np.ndarray, times: np.ndarray, payloads: Sequence[bytes]) -> None:
        """Messages ``(channel ids (n,), log_times [ns] (n,), n payloads)``, in log_time order
        and after every message added before; publish_time is log_time, sequence counts per
        channel from 0."""
        block = _numbered(cids, times, payloads, self._seq)
        if block is None:
            return
        self._t_first = int(block.t[0]) if self._t_first is None else self._t_first
        self._t_last = int(block.t[-1])
        for piece, self._size in _cut(block, self._size, self._chunk_size):
            self._chunk.append(piece)
            if self._size >= self._chunk_size:
                self._flush()

    def _flush(self) -> None:
        out, blocks = self._out, self._chunk
        self._chunk, self._size = [], 0
        records = b"".join(part for blk in blocks for part in blk.records())
        start, end = int(blocks[0].t[0]), int(blocks[-1].t[-1])
        data = self._compress(records) if self._compress is not None else records
        body = (_U64.pack(start) + _U64.pack(end) + _U64.pack(len(records))
                + _U32.pack(zlib.crc32(records)) + _string(self._name) + _U64.pack(len(data))
                + data)
        chunk_at = out.write(_record(CHUNK, body))
        chunk_len = out.pos - chunk_at
        offsets = {}
        index_at = out.pos
        cid = np.concatenate([blk.cid for blk in blocks])
        pairs_all = np.stack([np.concatenate([blk.t for blk in blocks]),
                              np.concatenate([blk.offset for blk in blocks])], -1).astype("<u8")
        for c in range(self._seq.shape[0]):
            pairs = pairs_all[cid == c].tobytes()  # (log_time, offset) in log_time order
            if pairs:
                offsets[c] = out.write(_record(MESSAGE_INDEX, _U16.pack(c)
                                               + _U32.pack(len(pairs)) + pairs))
        offset_map = b"".join(_U16.pack(c) + _U64.pack(o) for c, o in offsets.items())
        self._chunk_indexes.append(_record(
            CHUNK_INDEX, _U64.pack(start) + _U64.pack(end) + _U64.pack(chunk_at)
            + _U64.pack(chunk_len) + _U32.pack(len(offset_map)) + offset_map
            + _U64.pack(out.pos - index_at) + _string(self._name) + _U64.pack(len(data))
            + _U64.pack(len(records))))

    def finish(self, metadata: Mapping[str, Mapping[str, str]] | None = None) -> None:
        """The last chunk, the metadata records ``{name: {key: value}}``, the summary and the
        footer."""
        out = self._out
        if self._chunk:
            self._flush()
        counts = self._seq.tolist()
        metadata_indexes = []
        for key, values in (metadata or {}).items():
            rec = _record(METADATA, _string(key)
                          + _map({str(k): str(v) for k, v in values.items()}))
            at = out.write(rec)
            metadata_indexes.append(_record(METADATA_INDEX, _U64.pack(at) + _U64.pack(len(rec))
                                            + _string(key)))
        out.write(_record(DATA_END, _U32.pack(out.crc)))

        summary_start = out.pos
        out.crc = 0
        stats_counts = b"".join(_U16.pack(c) + _U64.pack(n) for c, n in enumerate(counts))
        statistics = _record(STATISTICS, _U64.pack(sum(counts)) + _U16.pack(len(self._schemas))
                             + _U32.pack(len(counts)) + _U32.pack(0)
                             + _U32.pack(len(metadata or {}))
                             + _U32.pack(len(self._chunk_indexes))
                             + _U64.pack(self._t_first or 0) + _U64.pack(self._t_last or 0)
                             + _U32.pack(len(stats_counts)) + stats_counts)
        groups = []
        for opcode, records in ((SCHEMA, self._schemas), (CHANNEL, self._channels),
                                (STATISTICS, [statistics]), (CHUNK_INDEX, self._chunk_indexes),
                                (METADATA_INDEX, metadata_indexes)):
            if records:
                at = out.pos
                for r in records:
                    out.write(r)
                groups.append((opcode, at, out.pos - at))
        summary_offset_start = out.pos
        for opcode, at, length in groups:
            out.write(_record(SUMMARY_OFFSET, bytes([opcode]) + _U64.pack(at)
                              + _U64.pack(length)))
        footer_head = struct.pack("<BQ", FOOTER, 20) + _U64.pack(summary_start) + _U64.pack(
            summary_offset_start)
        crc = zlib.crc32(footer_head, out.crc)
        out.write(footer_head + _U32.pack(crc))
        out.write(MAGIC)


def write(
    f: BinaryIO,
    schemas: Sequence[tuple[str, str, bytes]],
    channels: Sequence[tuple[int, str, str]],
    messages: Iterable[tuple[np.ndarray, np.ndarray, Sequence[bytes]]],
    metadata: Mapping[str, Mapping[str, str]] | None = None,
    *,
    compression: str = "zstd",
    chunk_size: int = 1 << 20,
    library: str = "jaxest",
) -> None:
    """Write an MCAP file to ``f`` (a :class:`Writer` in one call).

    Args:
        schemas: ``(name, encoding, data)`` per schema; schema ids are 1, 2, ... in order.
        channels: ``(schema index into schemas, topic, message_encoding)``; channel ids are
            0, 1, ... in order.
        messages: blocks of messages in log_time order, each ``(channel ids (n,), log_times
            [ns] (n,), n payloads)``; publish_time is log_time, sequence counts per channel
            from 0. Blocks of thousands of messages keep the Python work per message to a
            few list operations (the headers are packed as one numpy array a block).
        metadata: metadata records, ``{name: {key: value}}``.
        compression: chunk compression, "zstd", "lz4" or "none".
        chunk_size: uncompressed bytes of records per chunk (a chunk closes after the
            message that crosses it).
    """
    w = Writer(f, schemas, channels, compression=compression, chunk_size=chunk_size,
               library=library)
    for cids, times, payloads in messages:
        w.add(cids, times, payloads)
    w.finish(metadata)
