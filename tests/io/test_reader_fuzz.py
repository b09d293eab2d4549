"""Property tests of the log reader: whatever bytes it is given, it returns a :class:`Log` or
raises :class:`LogFormatError`, never another exception.

The inputs are random bytes (with and without the MCAP magic) and mutations of small valid
logs, written here with the raw ``mcap`` writer in every chunk compression: bit flips, byte
overwrites, truncations, deleted or duplicated records (whole chunks included), deleted byte
ranges. The logs are tiny, so an example costs about a millisecond; no JAX is involved.
"""

from __future__ import annotations

import json
import os
import struct
import tempfile

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.writer import CompressionType, Writer

from jaxest import io as jio
from jaxest.io import LogFormatError

T0 = 1_700_000_000_000_000_000
STEP = 2_000_000
MAGIC = b"\x89MCAP0\r\n"
FUZZ = settings(
    max_examples=150,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    derandomize=True,  # the same examples on every run: a failure is reproducible
)


def _plan(k: int) -> dict:
    return {
        "com_position": [0.001 * k, 0.1, 0.9], "com_velocity": [0.2, 0.0, 0.0],
        "com_acceleration": [0.0, 0.0, 0.0], "right_foot_position": [0.0, -0.1, 0.0],
        "right_foot_velocity": [0.0, 0.0, 0.0], "left_foot_position": [0.1, 0.1, 0.0],
        "left_foot_velocity": [0.0, 0.0, 0.0], "torso_tilt": [0.0, 0.0],
        "torso_tilt_rate": [0.0, 0.0], "torso_tilt_acceleration": [0.0, 0.0],
        "torso_yaw": 0.1, "foot_tilt_correction": [0.0, 0.0, 0.0, 0.0],
        "foot_tilt_correction_rate": [0.0, 0.0, 0.0, 0.0], "foot_height_correction": [0.0, 0.0],
        "stance_switch": {"shift": [0.3, 0.0], "yaw": 0.05} if k == 4 else None,
    }


def valid_log(compression: CompressionType, chunked: bool = True) -> bytes:
    """A small valid log (8 plan steps, IMU, both force sensors, truth) as bytes, with chunks
    of about 600 bytes so that it holds several."""
    path = tempfile.mktemp(suffix=".mcap")
    with open(path, "wb") as f:
        w = Writer(f, compression=compression, chunk_size=600, use_chunking=chunked)
        w.start()
        topics = {
            "/plan": ("jaxest.Plan", [(T0 + k * STEP, _plan(k)) for k in range(8)]),
            "/imu": ("jaxest.Imu", [(T0 + j * 5_000_000, {
                "orientation": [0.0, 0.0, 0.0, 1.0], "angular_velocity": [0.01, 0.0, 0.0],
                "linear_acceleration": [0.0, 0.0, 9.81]}) for j in range(4)]),
            "/ft/right": ("jaxest.Wrench", [(T0 + j * STEP, {
                "force": [0.0, 0.0, 300.0], "torque": [0.0, 0.0, 0.0]}) for j in range(8)]),
            "/ft/left": ("jaxest.Wrench", [(T0 + j * STEP, {
                "force": [0.0, 0.0, 300.0], "torque": [0.0, 0.0, 0.0]}) for j in range(8)]),
            "/truth": ("jaxest.Truth", [(T0 + k * STEP, {
                "x_V": [0.0] * 6, "x_S": [0.0] * 6, "com_position": [0.0, 0.0, 0.9],
                "com_velocity": [0.0] * 3, "external_force": [0.0] * 3}) for k in range(8)]),
        }
        cids = {}
        for topic, (schema, _msgs) in topics.items():
            sid = w.register_schema(schema, "jsonschema", b"{}")
            cids[topic] = w.register_channel(topic, "json", sid)
        w.add_metadata("jaxest.robot", {k: repr(v) for k, v in jio.LOLA_ROBOT.items()})
        w.add_metadata("jaxest.log", {"source": "sim", "scenario": "fuzz"})
        events = sorted((t, topic, m) for topic, (_s, msgs) in topics.items() for t, m in msgs)
        for t, topic, m in events:
            w.add_message(cids[topic], log_time=t, data=json.dumps(m).encode(), publish_time=t)
        w.finish()
    with open(path, "rb") as f:
        blob = f.read()
    os.unlink(path)
    return blob


VALID = {
    "zstd": valid_log(CompressionType.ZSTD),
    "lz4": valid_log(CompressionType.LZ4),
    "none": valid_log(CompressionType.NONE),
    "unchunked": valid_log(CompressionType.NONE, chunked=False),
}


def records(blob: bytes) -> list[tuple[int, int]]:
    """(start, end) byte ranges of the top-level records after the magic (test-side framing,
    independent of the reader's)."""
    out, pos = [], 8
    while pos + 9 <= len(blob) - 8:
        _op, length = struct.unpack_from("<BQ", blob, pos)
        out.append((pos, pos + 9 + length))
        pos += 9 + length
    return out


_DIR = tempfile.mkdtemp(prefix="jaxest-fuzz-")


def read_bytes(blob: bytes):
    """read_log on ``blob``: the Log, or the LogFormatError (anything else propagates)."""
    path = os.path.join(_DIR, "fuzz.mcap")
    with open(path, "wb") as f:
        f.write(blob)
    try:
        log = jio.read_log(path)
    except LogFormatError as exc:
        assert path in str(exc)  # the message names the file
        return exc
    # a mutation the format cannot detect (e.g. inside a number): the result is still sane
    T = log.t_ns.shape[0]
    assert T >= 1 and np.all(np.diff(log.t_ns) > 0)
    assert log.imu_mask.shape == (T,) and np.isfinite(log.com_position).all()
    return log


def test_the_valid_logs_read():
    for blob in VALID.values():
        log = read_bytes(blob)
        assert isinstance(log, jio.Log) and log.t_ns.shape == (8,) and log.switch[4]


@FUZZ
@given(st.binary(max_size=2000), st.booleans())
def test_random_bytes(data, with_magic):
    read_bytes(MAGIC + data if with_magic else data)


@FUZZ
@given(
    st.sampled_from(sorted(VALID)),
    st.lists(st.tuples(st.integers(0, 10**9), st.integers(0, 7)), min_size=1, max_size=8),
)
def test_bit_flips(which, flips):
    b = bytearray(VALID[which])
    for pos, bit in flips:
        b[pos % len(b)] ^= 1 << bit
    read_bytes(bytes(b))


@FUZZ
@given(st.sampled_from(sorted(VALID)), st.integers(0, 10**9), st.binary(min_size=1, max_size=16))
def test_overwritten_bytes(which, pos, junk):
    b = VALID[which]
    i = pos % len(b)
    read_bytes(b[:i] + junk + b[i + len(junk):])


@FUZZ
@given(st.sampled_from(sorted(VALID)), st.integers(0, 10**9))
def test_truncations(which, cut):
    b = VALID[which]
    read_bytes(b[: cut % len(b)])


@FUZZ
@given(st.sampled_from(sorted(VALID)), st.integers(0, 10**9), st.sampled_from(["delete", "twice"]))
def test_deleted_or_duplicated_records(which, pick, how):
    b = VALID[which]
    recs = records(b)
    s, e = recs[pick % len(recs)]
    read_bytes(b[:s] + (b[s:e] * 2 if how == "twice" else b"") + b[e:])


@FUZZ
@given(st.sampled_from(sorted(VALID)), st.integers(0, 10**9), st.integers(1, 400))
def test_deleted_byte_ranges(which, pos, n):
    b = VALID[which]
    i = pos % len(b)
    read_bytes(b[:i] + b[i + n:])


@pytest.mark.parametrize("field_bytes", [b"\xff" * 8, b"\x00\x00\x00\x00\x00\x00\x00\x40"])
def test_huge_uncompressed_size_field_is_refused(field_bytes):
    """A chunk whose 'uncompressed size' field claims exabytes is refused (the decompressors
    size their buffer by the compressed frame, not by the field)."""
    for which in ("zstd", "lz4"):
        b = bytearray(VALID[which])
        s, _e = next(r for r in records(bytes(b)) if b[r[0]] == 0x06)  # the first chunk
        b[s + 9 + 16 : s + 9 + 24] = field_bytes  # start, end, then the uncompressed size
        err = read_bytes(bytes(b))
        assert isinstance(err, LogFormatError) and "chunk" in str(err)
