"""jaxest.logs.mcap_writer and the JSON messages of jaxest.logs.write: blocks of messages that
cross chunk boundaries, their sequence numbers and message indexes, read back by the mcap
package; the block JSON encoder byte for byte against one dump per message."""

import io as pyio
import json

import numpy as np
import pytest
import zstandard
from mcap.reader import make_reader
from mcap.records import Chunk, MessageIndex, Statistics
from mcap.stream_reader import StreamReader

from jaxest.logs import mcap_writer
from jaxest.logs import write as W


def _messages(n: int, n_ch: int, seed: int):
    rng = np.random.default_rng(seed)
    cid = rng.integers(0, n_ch, n)
    t = np.cumsum(rng.integers(1, 1000, n)).astype(np.int64)
    t[5] = t[4]  # equal log_times of two messages are allowed across channels
    payloads = [bytes(rng.integers(0, 256, rng.integers(0, 300)).astype(np.uint8))
                for _ in range(n)]
    return cid, t, payloads


@pytest.mark.parametrize("compression", ["zstd", "none"])
def test_blocks_across_chunks_read_back(compression):
    """Blocks of 1 to 1500 messages on 3 channels, chunks of 4 kB that close inside blocks:
    every message comes back with its channel, sequence number, time and payload; each chunk
    closes after the message that crosses chunk_size; message indexes and statistics are
    right."""
    n, n_ch, chunk_size = 4000, 3, 4096
    cid, t, payloads = _messages(n, n_ch, 0)
    cuts = [0, 1, 2, 9, 1509, 1510, 3000, n]
    blocks = [(cid[a:b], t[a:b], payloads[a:b]) for a, b in zip(cuts, cuts[1:])]
    blocks.insert(3, (cid[:0], t[:0], []))  # an empty block changes nothing
    f = pyio.BytesIO()
    mcap_writer.write(f, [("s", "jsonschema", b"{}")], [(0, f"/c{c}", "json") for c in range(n_ch)],
                      blocks, {"m": {"k": "v"}}, compression=compression, chunk_size=chunk_size)

    f.seek(0)
    got = [(c.id, m.sequence, m.log_time, m.publish_time, m.data)
           for _s, c, m in make_reader(f, validate_crcs=True).iter_messages(log_time_order=False)]
    seq = np.zeros(n_ch, int)
    want = []
    for c, tt, p in zip(cid.tolist(), t.tolist(), payloads):
        want.append((c, int(seq[c]), tt, tt, p))
        seq[c] += 1
    assert got == want

    f.seek(0)
    records = list(StreamReader(f, emit_chunks=True, validate_crcs=True).records)
    chunks = [r for r in records if isinstance(r, Chunk)]
    assert len(chunks) > 20
    at = 0
    for j, ch in enumerate(chunks):
        raw = ch.data if compression == "none" else zstandard.ZstdDecompressor().decompress(
            ch.data, max_output_size=ch.uncompressed_size)
        sizes, pos = [], 0
        while pos < len(raw):  # the records: all messages
            op, length = raw[pos], int.from_bytes(raw[pos + 1:pos + 9], "little")
            assert op == mcap_writer.MESSAGE
            sizes.append(9 + length)
            pos += 9 + length
        assert (ch.message_start_time, ch.message_end_time) == (t[at], t[at + len(sizes) - 1])
        last = j == len(chunks) - 1
        assert sum(sizes[:-1]) < chunk_size and (last or sum(sizes) >= chunk_size)
        at += len(sizes)
    assert at == n
    indexes = [r for r in records if isinstance(r, MessageIndex)]
    assert sum(len(r.records) for r in indexes) == n
    stats = next(r for r in records if isinstance(r, Statistics))
    assert stats.message_count == n
    assert stats.channel_message_counts == {c: int(np.sum(cid == c)) for c in range(n_ch)}
    assert (stats.message_start_time, stats.message_end_time) == (t[0], t[-1])


def test_message_indexes_point_at_their_messages():
    cid, t, payloads = _messages(600, 2, 1)
    f = pyio.BytesIO()
    mcap_writer.write(f, [("s", "jsonschema", b"{}")], [(0, "/a", "json"), (0, "/b", "json")],
                      [(cid, t, payloads)], compression="none", chunk_size=2048)
    f.seek(0)
    records = list(StreamReader(f, emit_chunks=True).records)
    k = 0
    chunk = None
    for r in records:
        if isinstance(r, Chunk):
            chunk = r.data
        elif isinstance(r, MessageIndex):
            assert chunk is not None
            for log_time, offset in r.records:
                assert chunk[offset] == mcap_writer.MESSAGE
                c = int.from_bytes(chunk[offset + 9:offset + 11], "little")
                assert c == r.channel_id
                assert int.from_bytes(chunk[offset + 15:offset + 23], "little") == log_time
                k += 1
    assert k == 600


def _fields(T: int, seed: int):
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(T, 6))
    a[::7, 2] = np.nan
    a[::11, 0] = np.inf
    a[3] = -0.0
    return (["x_V", "flag", "it", "none", "small", "big", "f32", "u8"],
            [a, rng.random(T) < 0.5, rng.integers(-5, 5, T), np.zeros((T, 0)),
             rng.normal(size=T) * 1e-300, np.full((T, 3), 1e22),
             rng.normal(size=(T, 2)).astype(np.float32), rng.integers(0, 255, (T, 2), np.uint8)])


def _switch(i: int) -> dict:
    return {"stance_switch": None} if i % 3 else {"stance_switch": {"shift": [1.0, 2.0],
                                                                    "yaw": 0.5}}


@pytest.mark.parametrize("extra", [None, _switch, lambda i: {}])
def test_json_objects_are_one_dump_per_message(extra):
    """The block encoder writes, byte for byte, what one JSON dump of each message's dict
    writes: NaN and inf as null, -0.0, booleans, integers, float32 as its float64 value,
    empty rows, extra keys after the arrays'."""
    names, arrays = _fields(3000, 2)
    idx = np.sort(np.random.default_rng(3).choice(3000, 2100, replace=False))
    got = list(W._json_objects(names, arrays, idx, extra))
    want = []
    for i in idx.tolist():
        d = {n: a[i].tolist() for n, a in zip(names, arrays)}
        d.update(extra(i) if extra else {})
        want.append(W._dumps(d))
    assert got == want
    k = int(np.flatnonzero(idx % 7 == 0)[0])  # a row with NaN in x_V[2]
    assert json.loads(got[k])["x_V"][2] is None and json.loads(got[k])["none"] == []


def test_json_objects_without_orjson(monkeypatch):
    """Without orjson, the standard library's dumps of each message's dict (NaN tokens)."""
    monkeypatch.setattr(W, "_orjson", None)
    names, arrays = _fields(50, 4)
    got = list(W._json_objects(names, arrays, np.arange(50), _switch))
    assert got[7] == json.dumps({**{n: a[7].tolist() for n, a in zip(names, arrays)},
                                 **_switch(7)}, separators=(",", ":")).encode()


@pytest.mark.parametrize("per_stream", [1, 3, 4096])
def test_merged_blocks_are_the_global_merge(per_stream):
    """The streams merged block by block (``write._merged``) give the messages of one global
    sort by (log_time, stream): ties across streams in stream order, every payload with its
    stream, however the blocks fall; no block holds more than ``per_stream`` of a stream."""
    rng = np.random.default_rng(3)
    streams = []
    for j, n in enumerate((40, 0, 13, 40)):
        t = np.cumsum(rng.integers(1, 4, n)).astype(np.int64)  # many equal times across
        streams.append(W._Stream(f"/s{j}", "s", b"{}", t, iter([b"%d:%d" % (j, i)
                                                                  for i in range(n)])))
    times = np.concatenate([s.t_ns for s in streams])
    which = np.concatenate([np.full(s.t_ns.shape[0], j) for j, s in enumerate(streams)])
    order = np.lexsort((which, times))
    blocks = list(W._merged(streams, per_stream))
    assert all(np.bincount(w, minlength=4).max() <= per_stream for w, _t, _p in blocks)
    w = np.concatenate([b[0] for b in blocks])
    t = np.concatenate([b[1] for b in blocks])
    payloads = [p for b in blocks for p in b[2]]
    np.testing.assert_array_equal(w, which[order])
    np.testing.assert_array_equal(t, times[order])
    rank = np.concatenate([np.arange(s.t_ns.shape[0]) for s in streams])[order]
    assert payloads == [b"%d:%d" % (j, i) for j, i in zip(w.tolist(), rank.tolist())]
