"""Tests of jaxest.io against LOG_FORMAT.md.

Input logs are written here with the raw ``mcap`` writer (and ``mcap_ros2``'s writer for the
ROS 2 encodings), never with jaxest's own writer, so that the reader is checked against the
contract and not against itself. Outputs of jaxest's writers are read back with the raw
``mcap`` reader.
"""

from __future__ import annotations

import json
import os
import pickle
import time

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from jaxest import io as jio
from jaxest.io import LogFormatError
from jaxest.logs import decode, write

T0 = 1_700_000_000_123_456_789  # absolute ns (not representable exactly as float64 seconds)
STEP = 2_000_000  # 500 Hz plan
PLAN_SCHEMA = "jaxest.Plan"


# ----------------------------------------------------------------------------------------------
# Raw log construction (the contract, spelled out by hand)
# ----------------------------------------------------------------------------------------------
def plan_msg(k: int, **over) -> dict:
    """A valid jaxest.Plan message for step k (values depend on k)."""
    x = 0.001 * (k % 1000)  # bounded: long logs stay within io.PLAN_LIMITS
    d = {
        "com_position": [x, 0.1, 0.9],
        "com_velocity": [0.2, 0.0, 0.01 * (k % 1000)],
        "com_acceleration": [0.0, -0.1, 0.0],
        "right_foot_position": [0.0, -0.1, 0.0],
        "right_foot_velocity": [0.0, 0.0, 0.0],
        "left_foot_position": [0.1, 0.1, 0.02],
        "left_foot_velocity": [0.3, 0.0, 0.05],
        "torso_tilt": [0.01, -0.02],
        "torso_tilt_rate": [0.0, 0.1],
        "torso_tilt_acceleration": [0.0, 0.0],
        "torso_yaw": 0.5 + x,
        "foot_tilt_correction": [0.001, 0.002, 0.003, 0.004],
        "foot_tilt_correction_rate": [0.0, 0.0, 0.0, 0.0],
        "foot_height_correction": [0.0, 0.001],
        "stance_switch": None,
    }
    d.update(over)
    return d


def imu_msg(j: int, **over) -> dict:
    d = {
        "orientation": [0.0, 0.0, 0.0, 1.0],
        "angular_velocity": [0.01 * j, 0.0, 0.0],
        "linear_acceleration": [0.0, 0.0, 9.81 + j],
    }
    d.update(over)
    return d


def wrench_msg(j: int, **over) -> dict:
    d = {"force": [1.0, 2.0, 300.0 + j], "torque": [0.1, 0.2, 0.3]}
    d.update(over)
    return d


def truth_msg(k: int) -> dict:
    return {
        "x_V": [0.0, 0.9, 0.1, 0.0, 0.0, float(k)],
        "x_S": [0.0, 0.9, -0.1, 0.0, 0.0, 0.0],
        "com_position": [0.0, 0.0, 0.9],
        "com_velocity": [0.0, 0.0, 0.0],
        "external_force": [0.0, 0.0, 0.0],
        "extra_truth_field": "ignored",
    }


SCHEMAS = {
    "/plan": "jaxest.Plan",
    "/imu": "jaxest.Imu",
    "/ft/right": "jaxest.Wrench",
    "/ft/left": "jaxest.Wrench",
    "/truth": "jaxest.Truth",
}


def write_raw(
    path,
    topics: dict,
    *,
    compression=CompressionType.ZSTD,
    metadata=None,
    schema_names=None,
    schema_encodings=None,
    message_encodings=None,
    chunk_size=1024 * 1024,
    use_chunking=True,
    interleave=True,
    data_crc=False,
):
    """Write ``{topic: [(log_time_ns, dict | bytes), ...]}`` with the raw mcap writer.

    Messages of all topics are interleaved in log_time order (stable per topic), or, with
    ``interleave=False``, written topic after topic exactly in the given order. Dicts are
    encoded with Python's json (NaN/Infinity tokens allowed), bytes are written verbatim.
    """
    schema_names = schema_names or {}
    schema_encodings = schema_encodings or {}
    message_encodings = message_encodings or {}
    if metadata is None:
        metadata = {
            "jaxest.robot": {k: repr(v) for k, v in jio.LOLA_ROBOT.items()},
            "jaxest.log": {"source": "sim", "scenario": "unit test"},
        }
    with open(path, "wb") as f:
        w = Writer(
            f,
            compression=compression,
            chunk_size=chunk_size,
            use_chunking=use_chunking,
            enable_data_crcs=data_crc,
        )
        w.start()
        cids = {}
        for topic in topics:
            name = schema_names.get(topic, SCHEMAS.get(topic, "other.Thing"))
            sid = w.register_schema(name, schema_encodings.get(topic, "jsonschema"), b"{}")
            cids[topic] = w.register_channel(topic, message_encodings.get(topic, "json"), sid)
        for name, data in metadata.items():
            w.add_metadata(name, data)
        events = [
            (t, i, topic, m) for topic, msgs in topics.items() for i, (t, m) in enumerate(msgs)
        ]
        if interleave:
            events.sort(key=lambda e: e[0])
        for t, _i, topic, m in events:
            data = m if isinstance(m, bytes) else json.dumps(m).encode()
            w.add_message(cids[topic], log_time=t, data=data, publish_time=t)
        w.finish()
    return str(path)


def basic_topics(T=10, imu_every=(5, 2), ft=True, truth=False):
    """Plan at 500 Hz from T0; IMU at 200 Hz; FT at 1 kHz; optional truth."""
    topics = {"/plan": [(T0 + k * STEP, plan_msg(k)) for k in range(T)]}
    n_imu = (T * STEP) // 5_000_000
    topics["/imu"] = [(T0 + j * 5_000_000, imu_msg(j)) for j in range(n_imu)]
    if ft:
        topics["/ft/right"] = [(T0 + j * 1_000_000, wrench_msg(j)) for j in range(2 * T)]
        topics["/ft/left"] = [(T0 + j * 1_000_000, wrench_msg(-j)) for j in range(2 * T)]
    if truth:
        topics["/truth"] = [(T0 + k * STEP, truth_msg(k)) for k in range(T)]
    return topics


def check_error(exc: LogFormatError, path, topic=None, index=None, t_ns=None, field=None):
    """The message names file, topic, first offending message (ns and s) and field."""
    msg = str(exc)
    assert str(path) in msg, msg
    if topic is not None:
        assert f"topic '{topic}'" in msg, msg
        assert exc.topic == topic
    if index is not None:
        assert f"message #{index}" in msg, msg
    if t_ns is not None:
        secs = f"{t_ns // 10**9}.{t_ns % 10**9:09d}"  # exact decimal seconds
        assert f"log_time {t_ns} ns ({secs} s)" in msg, msg
        assert exc.log_time_ns == t_ns
    if field is not None:
        assert f"field '{field}'" in msg, msg
        assert exc.field == field


# ----------------------------------------------------------------------------------------------
# Reading valid logs
# ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "compression", [CompressionType.ZSTD, CompressionType.LZ4, CompressionType.NONE]
)
def test_read_all_compressions(tmp_path, compression):
    T = 10
    path = write_raw(tmp_path / "a.mcap", basic_topics(T, truth=True), compression=compression)
    log = jio.read_log(path, require_ft=True, require_truth=True)
    assert isinstance(log, jio.Log)
    assert log.t_ns.dtype == np.int64
    np.testing.assert_array_equal(log.t_ns, T0 + np.arange(T) * STEP)
    np.testing.assert_array_equal(log.t, log.t_ns / 1e9)  # absolute seconds, not shifted
    assert log.t[0] > 1e9
    np.testing.assert_allclose(log.dt, 0.002, rtol=1e-6)
    assert log.com_position.shape == (T, 3) and log.torso_yaw.shape == (T,)
    assert log.torso_tilt.shape == (T, 2) and log.foot_tilt_correction.shape == (T, 4)
    for k in range(T):
        ref = plan_msg(k)
        for name, _ in jio.PLAN_FIELDS:
            np.testing.assert_array_equal(getattr(log, name)[k], ref[name])
    assert log.switch.dtype == bool and not log.switch.any()
    assert log.switch_shift.shape == (T, 2) and not log.switch_shift.any()
    # IMU 200 Hz in 500 Hz: samples at 0, 5, 10, ... ms -> steps 0, 2, 5, 7, ...
    np.testing.assert_array_equal(log.imu_mask, np.tile([1, 0, 1, 0, 0], T // 5).astype(bool))
    np.testing.assert_array_equal(log.imu_linear_acceleration[[0, 2, 5, 7], 2], 9.81 + np.arange(4))
    assert np.isnan(log.imu_angular_velocity[~log.imu_mask]).all()
    # FT 1 kHz: two samples a step, the later one kept
    assert log.ft_right_mask.all() and log.ft_left_mask.all()
    np.testing.assert_array_equal(log.ft_right_force[:, 2], 300.0 + 2 * np.arange(T) + 1)
    np.testing.assert_array_equal(log.ft_left_force[:, 2], 300.0 - 2 * np.arange(T) - 1)
    assert log.merged == {"/imu": 0, "/ft/right": T, "/ft/left": T, "/truth": 0}
    assert log.skipped == {"/imu": 0, "/ft/right": 0, "/ft/left": 0, "/truth": 0}
    assert log.truth is not None and log.truth.mask.all()
    np.testing.assert_array_equal(log.truth.x_V[:, 5], np.arange(T))
    assert log.source == "sim" and log.scenario == "unit test"
    assert log.robot == jio.LOLA_ROBOT and log.robot_missing == ()
    assert log.topics == ("/plan", "/imu", "/ft/right", "/ft/left", "/truth")


@pytest.mark.parametrize("chunked", [True, False])
def test_extra_topics_and_fields_ignored_and_data_crc(tmp_path, chunked):
    topics = basic_topics(10, ft=False)
    topics["/plan"] = [(t, {**m, "debug": [1, 2], "flag": True}) for t, m in topics["/plan"]]
    topics["/camera"] = [(T0 + 1, b"\x00not json at all")]
    path = write_raw(tmp_path / "u.mcap", topics, use_chunking=chunked, data_crc=True)
    log = jio.read_log(path)
    np.testing.assert_array_equal(log.torso_yaw, [plan_msg(k)["torso_yaw"] for k in range(10)])
    assert log.t_ns.shape == (10,)
    assert not log.ft_right_mask.any() and np.isnan(log.ft_right_force).all()
    assert any("/ft/right absent" in w for w in log.warnings)
    assert log.truth is None
    assert "/camera" not in log.topics


def test_alignment_semantics(tmp_path):
    plan_t = [T0 + k * 10_000 for k in range(5)]
    imu = [
        (T0 - 7, imu_msg(100)),  # before the first step: dropped
        (plan_t[0], imu_msg(0)),  # exactly at a plan time: that step
        (plan_t[1] + 9_999, imu_msg(1)),  # just before step 2: belongs to step 1
        (plan_t[3] + 1, imu_msg(30)),  # two samples in step 3: the latest wins
        (plan_t[3] + 5, imu_msg(31)),
        (plan_t[4] + 10**9, imu_msg(4)),  # after the last step: belongs to the last step
    ]
    topics = {"/plan": [(t, plan_msg(k)) for k, t in enumerate(plan_t)], "/imu": imu}
    log = jio.read_log(write_raw(tmp_path / "al.mcap", topics))
    np.testing.assert_array_equal(log.imu_mask, [True, True, False, True, True])
    np.testing.assert_array_equal(
        log.imu_angular_velocity[[0, 1, 3, 4], 0], [0.0, 0.01, 0.31, 0.04]
    )
    assert log.dropped["/imu"] == 1 and log.merged["/imu"] == 1
    assert any("1 messages before the first /plan step dropped" in w for w in log.warnings)
    assert any("1 samples merged" in w for w in log.warnings)


def test_stance_switch(tmp_path):
    topics = basic_topics(10, ft=False)
    t3, m3 = topics["/plan"][3]
    topics["/plan"][3] = (t3, {**m3, "stance_switch": {"shift": [0.3, -0.05], "yaw": 0.1}})
    log = jio.read_log(write_raw(tmp_path / "sw.mcap", topics))
    np.testing.assert_array_equal(np.flatnonzero(log.switch), [3])
    np.testing.assert_array_equal(log.switch_shift[3], [0.3, -0.05])
    assert log.switch_yaw[3] == 0.1 and log.switch_yaw.sum() == 0.1


def test_non_finite_sensor_samples_are_skipped_and_counted(tmp_path):
    T = 10
    topics = basic_topics(T, ft=False)
    raw_imu = [
        b'{"orientation":[0,0,0,1],"angular_velocity":[NaN,0,0],"linear_acceleration":[0,0,9.8]}',
        b'{"orientation":[0,0,0,1],"angular_velocity":[0,0,0],"linear_acceleration":[Infinity,0,9.8]}',
        b'{"orientation":[0,0,0,1],"angular_velocity":[0,-Infinity,0],"linear_acceleration":[0,0,9.8]}',
        b'{"orientation":[0,0,null,1],"angular_velocity":[0,0,0],"linear_acceleration":[0,0,9.8]}',
    ]
    # samples at steps 0, 2, 5, 7 (200 Hz): all four non-finite; one finite sample at step 9
    topics["/imu"] = [(T0 + j * 5_000_000, raw_imu[j]) for j in range(4)]
    topics["/imu"].append((T0 + 9 * STEP, imu_msg(9)))
    # a step with a non-finite sample and a later finite one keeps the finite one
    topics["/ft/right"] = [
        (T0, wrench_msg(0, force=[1.0, None, 2.0])),
        (T0 + 1000, wrench_msg(1)),
        (T0 + STEP, wrench_msg(2, torque=None)),  # whole field null
        (T0 + 2 * STEP, wrench_msg(3, force=[float("nan")] * 3)),  # json's NaN token
        (T0 + 3 * STEP, wrench_msg(4)),
    ]
    log = jio.read_log(write_raw(tmp_path / "nf.mcap", topics))
    assert log.skipped["/imu"] == 4
    np.testing.assert_array_equal(np.flatnonzero(log.imu_mask), [9])
    assert np.isnan(log.imu_angular_velocity[:9]).all()
    assert log.skipped["/ft/right"] == 3
    np.testing.assert_array_equal(log.ft_right_mask[:4], [True, False, False, True])
    np.testing.assert_array_equal(log.ft_right_force[0], [1.0, 2.0, 301.0])
    assert np.isnan(log.ft_right_torque[1]).all() and np.isnan(log.ft_right_force[2]).all()
    assert log.merged["/ft/right"] == 0
    assert any("/imu: 4 non-finite samples skipped" in w for w in log.warnings)


def test_metadata_fallback_reports_missing_keys(tmp_path):
    meta = {"jaxest.robot": {"mass": "70.5", "g": "9.80665"}, "jaxest.log": {"source": "real"}}
    log = jio.read_log(write_raw(tmp_path / "m.mcap", basic_topics(5, ft=False), metadata=meta))
    assert log.robot["mass"] == 70.5 and log.robot["g"] == 9.80665
    assert log.robot["theta_V"] == 10.66 and log.robot["u"] == -0.105
    assert set(log.robot_missing) == set(jio.LOLA_ROBOT) - {"mass", "g"}
    assert any("table F.1" in w and "theta_V" in w for w in log.warnings)
    assert log.source == "real" and log.scenario is None
    log2 = jio.read_log(write_raw(tmp_path / "m2.mcap", basic_topics(5, ft=False), metadata={}))
    assert len(log2.robot_missing) == 11 and log2.source is None


# ----------------------------------------------------------------------------------------------
# ROS 2 encodings
# ----------------------------------------------------------------------------------------------
_HEADER_DEFS = """
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
================================================================================
MSG: geometry_msgs/Vector3
float64 x
float64 y
float64 z"""

IMU_MSGDEF = (
    """std_msgs/Header header
geometry_msgs/Quaternion orientation
float64[9] orientation_covariance
geometry_msgs/Vector3 angular_velocity
float64[9] angular_velocity_covariance
geometry_msgs/Vector3 linear_acceleration
float64[9] linear_acceleration_covariance"""
    + _HEADER_DEFS
    + """
================================================================================
MSG: geometry_msgs/Quaternion
float64 x 0
float64 y 0
float64 z 0
float64 w 1"""
)

WRENCH_STAMPED_MSGDEF = (
    """std_msgs/Header header
geometry_msgs/Wrench wrench"""
    + _HEADER_DEFS
    + """
================================================================================
MSG: geometry_msgs/Wrench
geometry_msgs/Vector3 force
geometry_msgs/Vector3 torque"""
)


def _vec(v):
    return {"x": v[0], "y": v[1], "z": v[2]}


def test_ros2_cdr_imu_and_wrench(tmp_path):
    from mcap_ros2.writer import Writer as Ros2Writer

    path = tmp_path / "ros.mcap"
    T = 10
    with open(path, "wb") as f:
        rw = Ros2Writer(f)
        raw = rw._writer  # the underlying mcap writer, for the JSON /plan channel
        sid = raw.register_schema(PLAN_SCHEMA, "jsonschema", b"{}")
        cid = raw.register_channel("/plan", "json", sid)
        imu_schema = rw.register_msgdef("sensor_msgs/msg/Imu", IMU_MSGDEF)
        wr_schema = rw.register_msgdef("geometry_msgs/msg/WrenchStamped", WRENCH_STAMPED_MSGDEF)
        for k in range(T):
            t = T0 + k * STEP
            raw.add_message(cid, t, json.dumps(plan_msg(k)).encode(), t)
            header = {"stamp": {"sec": 0, "nanosec": 0}, "frame_id": "imu"}
            if k % 2 == 0:
                acc = [0.1, 0.2, float("nan") if k == 4 else 9.81]
                rw.write_message(
                    "/imu",
                    imu_schema,
                    {
                        "header": header,
                        "orientation": {"x": 0.1, "y": 0.2, "z": 0.3, "w": 0.9},
                        "angular_velocity": _vec([k, 0.5, -0.5]),
                        "linear_acceleration": _vec(acc),
                    },
                    log_time=t,
                )
            for topic, sign in (("/ft/right", 1.0), ("/ft/left", -1.0)):
                rw.write_message(
                    topic,
                    wr_schema,
                    {
                        "header": header,
                        "wrench": {
                            "force": _vec([sign, 2.0, 300.0 + k]),
                            "torque": _vec([0.1, 0.2, k]),
                        },
                    },
                    log_time=t + 1000,
                )
        rw.finish()
    log = jio.read_log(path, require_ft=True)
    np.testing.assert_array_equal(log.imu_mask, [k % 2 == 0 and k != 4 for k in range(T)])
    np.testing.assert_array_equal(log.imu_orientation[0], [0.1, 0.2, 0.3, 0.9])  # x, y, z, w
    np.testing.assert_array_equal(log.imu_angular_velocity[2], [2.0, 0.5, -0.5])
    np.testing.assert_array_equal(log.imu_linear_acceleration[0], [0.1, 0.2, 9.81])
    assert log.skipped["/imu"] == 1
    assert log.ft_right_mask.all() and log.ft_left_mask.all()
    np.testing.assert_array_equal(log.ft_right_force[:, 2], 300.0 + np.arange(T))
    np.testing.assert_array_equal(log.ft_left_force[:, 0], -1.0)
    np.testing.assert_array_equal(log.ft_right_torque[:, 2], np.arange(T))


# ----------------------------------------------------------------------------------------------
# Bad input
# ----------------------------------------------------------------------------------------------
def _with(topics, topic, index, message):
    topics[topic][index] = (topics[topic][index][0], message)
    return topics


def test_missing_required_topics(tmp_path):
    topics = basic_topics(5)
    del topics["/plan"]
    p = write_raw(tmp_path / "np.mcap", topics)
    with pytest.raises(LogFormatError, match="required topic is missing") as ei:
        jio.read_log(p)
    check_error(ei.value, p, "/plan")

    topics = basic_topics(5)
    del topics["/imu"]
    p = write_raw(tmp_path / "ni.mcap", topics)
    with pytest.raises(LogFormatError, match="required topic is missing") as ei:
        jio.read_log(p)
    check_error(ei.value, p, "/imu")

    topics = basic_topics(5)
    del topics["/ft/left"]
    p = write_raw(tmp_path / "nf.mcap", topics)
    assert not jio.read_log(p).ft_left_mask.any()  # fine without KMS
    with pytest.raises(LogFormatError, match="required topic is missing") as ei:
        jio.read_log(p, require_ft=True)
    check_error(ei.value, p, "/ft/left")
    with pytest.raises(LogFormatError, match="required topic is missing") as ei:
        jio.read_log(p, require_truth=True)
    check_error(ei.value, p, "/truth")


def test_empty_plan(tmp_path):
    topics = basic_topics(5)
    topics["/plan"] = []
    p = write_raw(tmp_path / "e.mcap", topics)
    with pytest.raises(LogFormatError, match="empty") as ei:
        jio.read_log(p)
    check_error(ei.value, p, "/plan")


@pytest.mark.parametrize(
    "kind, kwargs, topic, needle",
    [
        ("schema name", dict(schema_names={"/imu": "foxglove.Imu"}), "/imu", "wrong schema"),
        ("schema encoding", dict(schema_encodings={"/plan": "protobuf"}), "/plan", "wrong schema"),
        (
            "message encoding",
            dict(message_encodings={"/ft/right": "cbor"}),
            "/ft/right",
            "wrong message encoding",
        ),
        (
            "cdr on a json-only topic",
            dict(message_encodings={"/plan": "cdr"}),
            "/plan",
            "wrong message encoding",
        ),
        (
            "ros name on json",
            dict(schema_names={"/imu": "sensor_msgs/msg/Imu"}),
            "/imu",
            "wrong schema",
        ),
    ],
)
def test_wrong_schema_or_encoding(tmp_path, kind, kwargs, topic, needle):
    p = write_raw(tmp_path / "s.mcap", basic_topics(5), **kwargs)
    with pytest.raises(LogFormatError, match=needle) as ei:
        jio.read_log(p)
    t_first = T0  # every topic's first message is at T0
    check_error(ei.value, p, topic, 0, t_first)


PLAN_BAD = [
    # (case, message, field, needle)
    ("invalid json", b'{"com_position": [0, 0', None, "not valid JSON"),
    ("not an object", b"[1, 2, 3]", None, "not a JSON object"),
    (
        "missing field",
        {k: v for k, v in plan_msg(3).items() if k != "com_velocity"},
        "com_velocity",
        "missing field",
    ),
    (
        "missing stance_switch",
        {k: v for k, v in plan_msg(3).items() if k != "stance_switch"},
        "stance_switch",
        "missing field",
    ),
    ("wrong length", plan_msg(3, torso_tilt=[0.1, 0.2, 0.3]), "torso_tilt", "got 3 elements"),
    ("vector for a scalar", plan_msg(3, torso_yaw=[0.1]), "torso_yaw", "expected a number"),
    (
        "scalar for a vector",
        plan_msg(3, com_position=0.5),
        "com_position",
        "expected an array of 3 numbers",
    ),
    ("nested", plan_msg(3, com_position=[[0.1], [0.2], [0.3]]), "com_position", "not a number"),
    (
        "string",
        plan_msg(3, left_foot_position=[0.1, "0.2", 0.3]),
        "left_foot_position",
        "element 1 is not a number",
    ),
    ("boolean", plan_msg(3, torso_yaw=True), "torso_yaw", "expected a number, got boolean"),
    (
        "boolean element",
        plan_msg(3, foot_height_correction=[0.0, False]),
        "foot_height_correction",
        "not a number",
    ),
    ("NaN in plan", b'{"com_position": [NaN, 0, 0]}', "com_position", "non-finite"),
    (
        "Infinity in plan",
        json.dumps(plan_msg(3, torso_yaw=float("inf"))).encode(),
        "torso_yaw",
        "non-finite",
    ),
    (
        "null in plan",
        plan_msg(3, com_acceleration=[0.0, None, 0.0]),
        "com_acceleration",
        "non-finite",
    ),
    (
        "bad switch",
        plan_msg(3, stance_switch={"shift": [0.1, 0.2, 0.3], "yaw": 0.0}),
        "stance_switch.shift",
        "got 3 elements",
    ),
    (
        "switch without yaw",
        plan_msg(3, stance_switch={"shift": [0.1, 0.2]}),
        "stance_switch.yaw",
        "missing field",
    ),
    (
        "switch not an object",
        plan_msg(3, stance_switch=[0.1, 0.2]),
        "stance_switch",
        "expected an object or null",
    ),
]


@pytest.mark.parametrize("case, message, field, needle", PLAN_BAD, ids=[c[0] for c in PLAN_BAD])
def test_bad_plan_message(tmp_path, case, message, field, needle):
    topics = _with(basic_topics(10), "/plan", 3, message)
    if case == "NaN in plan":  # keep the other fields valid: only the NaN is wrong
        topics["/plan"][3] = (
            topics["/plan"][3][0],
            json.dumps(plan_msg(3, com_position=[float("nan"), 0.0, 0.0])).encode(),
        )
    p = write_raw(tmp_path / "bad.mcap", topics)
    with pytest.raises(LogFormatError, match=needle) as ei:
        jio.read_log(p)
    check_error(ei.value, p, "/plan", 3, T0 + 3 * STEP, field)


SENSOR_BAD = [
    ("/imu", b"not json", None, "not valid JSON"),
    ("/imu", imu_msg(1, angular_velocity=[0.0, 0.0]), "angular_velocity", "got 2 elements"),
    ("/imu", imu_msg(1, orientation="abc"), "orientation", "expected an array of 4 numbers"),
    (
        "/imu",
        {"orientation": [0, 0, 0, 1], "angular_velocity": [0, 0, 0]},
        "linear_acceleration",
        "missing field",
    ),
    ("/ft/right", wrench_msg(1, force=[1.0, "x", 3.0]), "force", "not a number"),
    ("/ft/left", wrench_msg(1, torque=[True, 0.0, 0.0]), "torque", "not a number"),
    ("/truth", {"x_V": [0.0] * 6}, "x_S", "missing field"),
]


@pytest.mark.parametrize("topic, message, field, needle", SENSOR_BAD)
def test_bad_sensor_message(tmp_path, topic, message, field, needle):
    topics = _with(basic_topics(10, truth=True), topic, 1, message)
    p = write_raw(tmp_path / "bads.mcap", topics)
    with pytest.raises(LogFormatError, match=needle) as ei:
        jio.read_log(p)
    check_error(ei.value, p, topic, 1, topics[topic][1][0], field)


def test_force_sensors_left_unread(tmp_path):
    """``read_ft=False`` (the contact model's runs) neither decodes nor checks /ft/right and
    /ft/left: a broken wrench message no longer refuses the log, their masks are all False
    as for absent topics, with no warning, and everything else is what a full read gives."""
    topics = _with(basic_topics(10, truth=True), "/ft/right", 1,
                   wrench_msg(1, force=[1.0, "x", 3.0]))
    bad = write_raw(tmp_path / "bad_ft.mcap", topics)
    with pytest.raises(LogFormatError, match="not a number"):
        jio.read_log(bad)
    log = jio.read_log(bad, read_ft=False)
    assert not log.ft_right_mask.any() and not log.ft_left_mask.any()
    assert np.isnan(log.ft_right_force).all() and not log.warnings
    assert "/ft/right" in log.topics and "/ft/left" in log.topics  # present in the file
    good = write_raw(tmp_path / "good.mcap", basic_topics(10, truth=True))
    full, lean = jio.read_log(good), jio.read_log(good, read_ft=False)
    assert full.ft_right_mask.all()
    for name in ("t_ns", "imu_mask", "imu_angular_velocity", "com_position", "switch"):
        np.testing.assert_array_equal(getattr(lean, name), getattr(full, name))
    np.testing.assert_array_equal(lean.truth.x_V, full.truth.x_V)
    with pytest.raises(ValueError, match="read_ft"):
        jio.read_log(good, require_ft=True, read_ft=False)


def test_each_estimator_reads_the_force_sensors_it_uses(tmp_path):
    """``pipeline.read_log_for``: the default estimator reads /ft/* for its sensed stance,
    ``thesis`` leaves them unread, KMS requires them; where they serve the stance only, a
    broken wrench message does not refuse the log: it is read without them, with a warning
    that names the message and says the plan's stance stands."""
    from jaxest import pipeline
    from jaxest.biped import estimator as E

    robust, thesis = E.EstimatorConfig(), E.EstimatorConfig.thesis()
    kms = E.EstimatorConfig.thesis(model="KMS")
    good = write_raw(tmp_path / "good.mcap", basic_topics(10, truth=True))
    assert pipeline.read_log_for(good, robust).ft_right_mask.all()
    assert pipeline.read_log_for(good, kms).ft_left_mask.all()
    assert not pipeline.read_log_for(good, thesis).ft_right_mask.any()
    topics = _with(basic_topics(10, truth=True), "/ft/right", 1,
                   wrench_msg(1, force=[1.0, "x", 3.0]))
    bad = write_raw(tmp_path / "bad_ft.mcap", topics)
    log = pipeline.read_log_for(bad, robust, require_truth=True)
    assert not log.ft_right_mask.any() and not log.ft_left_mask.any()
    (note,) = log.warnings
    assert "/ft/right" in note and "not a number" in note and "plan's stance" in note
    assert not pipeline.read_log_for(bad, thesis).warnings
    with pytest.raises(LogFormatError, match="not a number"):
        pipeline.read_log_for(bad, kms)


@pytest.mark.parametrize("what", ["duplicated", "decreasing"])
def test_non_increasing_log_time(tmp_path, what):
    topics = basic_topics(10)
    t = topics["/ft/right"]
    bad_t = t[4][0] if what == "duplicated" else t[4][0] - 10
    t[5] = (bad_t, t[5][1])
    p = tmp_path / "t.mcap"
    write_raw(p, topics, interleave=False)  # the file holds the messages in the given order
    with pytest.raises(LogFormatError, match=f"not strictly increasing.*{what}") as ei:
        jio.read_log(p)
    check_error(ei.value, p, "/ft/right", 5, bad_t, "log_time")


def test_plan_duplicate_time(tmp_path):
    topics = basic_topics(10)
    topics["/plan"][7] = (topics["/plan"][6][0], plan_msg(7))
    p = write_raw(tmp_path / "pd.mcap", topics)
    with pytest.raises(LogFormatError, match="duplicated") as ei:
        jio.read_log(p)
    check_error(ei.value, p, "/plan", 7, topics["/plan"][6][0], "log_time")


def test_error_found_after_many_batches(tmp_path):
    """The first offending message is found beyond the first decode batch and chunk."""
    T = 9000
    topics = {
        "/plan": [(T0 + k * STEP, plan_msg(k)) for k in range(T)],
        "/imu": [(T0 + j * 5_000_000, imu_msg(j)) for j in range(T * 2 // 5)],
    }
    topics["/plan"][8500] = (topics["/plan"][8500][0], plan_msg(8500, torso_yaw="x"))
    topics["/plan"][8700] = (topics["/plan"][8700][0], plan_msg(8700, torso_yaw=None))
    p = write_raw(tmp_path / "late.mcap", topics, chunk_size=64 * 1024)
    with pytest.raises(LogFormatError, match="expected a number, got string") as ei:
        jio.read_log(p)
    check_error(ei.value, p, "/plan", 8500, T0 + 8500 * STEP, "torso_yaw")


def test_not_mcap_empty_truncated_corrupted(tmp_path):
    text = tmp_path / "notes.mcap"
    text.write_text("hello, this is not an MCAP file\n" * 10)
    with pytest.raises(LogFormatError, match="not an MCAP file") as ei:
        jio.read_log(text)
    assert str(text) in str(ei.value)

    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    with pytest.raises(LogFormatError, match="not an MCAP file"):
        jio.read_log(empty)

    good = write_raw(tmp_path / "good.mcap", basic_topics(200), chunk_size=4096)
    blob = open(good, "rb").read()
    for cut in (len(blob) // 2, len(blob) - 3, 20):
        bad = tmp_path / f"cut{cut}.mcap"
        bad.write_bytes(blob[:cut])
        with pytest.raises(LogFormatError, match="truncated") as ei:
            jio.read_log(bad)
        assert str(bad) in str(ei.value)

    # flip bytes inside the compressed data of the first chunk
    i = blob.index(b"zstd") + 40
    corrupted = tmp_path / "flip.mcap"
    corrupted.write_bytes(blob[:i] + bytes(b ^ 0x5A for b in blob[i : i + 64]) + blob[i + 64 :])
    with pytest.raises(LogFormatError, match="corrupted") as ei:
        jio.read_log(corrupted)
    assert str(corrupted) in str(ei.value)

    # uncompressed chunk: a flipped byte is caught by the chunk CRC
    plain = write_raw(tmp_path / "plain.mcap", basic_topics(50), compression=CompressionType.NONE)
    pb = bytearray(open(plain, "rb").read())
    j = pb.index(b"com_velocity") + 20
    pb[j] ^= 0x01
    crc_bad = tmp_path / "crc.mcap"
    crc_bad.write_bytes(bytes(pb))
    with pytest.raises(LogFormatError, match="CRC") as ei:
        jio.read_log(crc_bad)
    assert str(crc_bad) in str(ei.value)

    # a flipped byte outside any chunk (metadata) is caught by the data-section CRC
    meta_crc = write_raw(tmp_path / "dcrc.mcap", basic_topics(20), data_crc=True)
    mb = bytearray(open(meta_crc, "rb").read())
    k = mb.index(b"unit test")
    mb[k] ^= 0x20
    dcrc_bad = tmp_path / "dcrc_bad.mcap"
    dcrc_bad.write_bytes(bytes(mb))
    with pytest.raises(LogFormatError, match="data section CRC") as ei:
        jio.read_log(dcrc_bad)
    assert str(dcrc_bad) in str(ei.value)

    with pytest.raises(FileNotFoundError):
        jio.read_log(tmp_path / "nope.mcap")


def test_bad_metadata(tmp_path):
    meta = {"jaxest.robot": {"mass": "heavy"}, "jaxest.log": {"source": "sim", "scenario": ""}}
    p = write_raw(tmp_path / "md.mcap", basic_topics(5), metadata=meta)
    with pytest.raises(LogFormatError, match="not a finite decimal number") as ei:
        jio.read_log(p)
    assert "jaxest.robot" in str(ei.value) and "field 'mass'" in str(ei.value)
    meta = {"jaxest.log": {"source": "simulation", "scenario": ""}}
    p = write_raw(tmp_path / "md2.mcap", basic_topics(5), metadata=meta)
    with pytest.raises(LogFormatError, match="'sim' or 'real'"):
        jio.read_log(p)


def test_error_is_value_error_and_pickles(tmp_path):
    err = LogFormatError("f.mcap", "why", "/imu", 3, 1_000_000_001, "force")
    assert isinstance(err, ValueError)
    assert str(err) == (
        "f.mcap: topic '/imu', message #3 at log_time 1000000001 ns (1.000000001 s), "
        "field 'force': why"
    )
    back = pickle.loads(pickle.dumps(err))
    assert str(back) == str(err) and back.field == "force"


# ----------------------------------------------------------------------------------------------
# Absurd values, logs without a usable sample, dropouts and plan gaps
# ----------------------------------------------------------------------------------------------
def test_implausible_samples_are_skipped_counted_and_named(tmp_path):
    T = 20  # IMU samples at steps 0, 2, 5, 7, 10, 12, 15, 17
    topics = basic_topics(T)
    imu = topics["/imu"]
    imu[1] = (imu[1][0], imu_msg(1, linear_acceleration=[0.0, 0.0, 156.9]))  # 16 g, saturated
    imu[2] = (imu[2][0], imu_msg(2, angular_velocity=[34.9, 0.0, 0.0]))  # 2000 deg/s
    imu[3] = (imu[3][0], imu_msg(3, orientation=[0.0, 0.0, 0.0, 0.0]))  # zeroed quaternion
    imu[4] = (imu[4][0], imu_msg(4, orientation=[0.0, 0.0, 0.0, 1.05]))  # within 0.1: kept
    ftr = topics["/ft/right"]
    ftr[8] = (ftr[8][0], wrench_msg(8, force=[0.0, 0.0, 2.5e6]))  # meganewtons
    p = write_raw(tmp_path / "absurd.mcap", topics)
    log = jio.read_log(p)
    np.testing.assert_array_equal(np.flatnonzero(log.imu_mask), [0, 10, 12, 15, 17])
    assert log.implausible["/imu"] == 3 and log.skipped["/imu"] == 0
    assert log.implausible["/ft/right"] == 1 and log.implausible["/ft/left"] == 0
    assert log.ft_right_force[4, 2] == 300.0 + 9  # step 4's other (later) sample is kept
    t1 = imu[1][0]
    want = (f"/imu: 3 implausible samples skipped (beyond the limits "
            f"{jio.SENSOR_LIMITS['/imu']}; the first at log_time {t1} ns "
            f"({t1 // 10**9}.{t1 % 10**9:09d} s), field 'linear_acceleration': value "
            "[0.0, 0.0, 156.9])")
    assert want in log.warnings, log.warnings
    assert any(w.startswith("/ft/right: 1 implausible samples skipped") and "2500000.0" in w
               for w in log.warnings)
    # the limits can be replaced (here: turned off)
    loose = jio.read_log(p, limits={})
    assert loose.imu_mask.sum() == 8 and loose.implausible["/imu"] == 0
    assert loose.imu_linear_acceleration[2, 2] == 156.9


@pytest.mark.parametrize("field, value", [
    ("com_position", [0.0, 0.1, 900.0]),  # millimetres where metres belong
    ("com_acceleration", [0.0, 1e200, 0.0]),
    ("torso_tilt", [0.0, 12.0]),
])
def test_implausible_plan_value_is_refused(tmp_path, field, value):
    topics = basic_topics(10)
    t6 = topics["/plan"][6][0]
    topics["/plan"][6] = (t6, plan_msg(6, **{field: value}))
    p = write_raw(tmp_path / "plan_absurd.mcap", topics)
    with pytest.raises(LogFormatError, match=r"implausible value .*PLAN_LIMITS") as ei:
        jio.read_log(p)
    check_error(ei.value, p, "/plan", 6, t6, field)


@pytest.mark.parametrize("how", ["non-finite", "implausible", "before the plan"])
def test_required_topic_without_a_usable_sample_is_refused(tmp_path, how):
    topics = basic_topics(10)
    if how == "non-finite":
        topics["/imu"] = [(t, imu_msg(0, angular_velocity=[None, 0, 0])) for t, _ in topics["/imu"]]
    elif how == "implausible":
        topics["/imu"] = [(t, imu_msg(0, linear_acceleration=[0, 0, 1e3]))
                          for t, _ in topics["/imu"]]
    else:
        topics["/imu"] = [(T0 - 10**6 * (j + 1), imu_msg(j)) for j in range(3)][::-1]
    p = write_raw(tmp_path / "nouse.mcap", topics)
    with pytest.raises(LogFormatError, match="required topic has no usable sample") as ei:
        jio.read_log(p)
    check_error(ei.value, p, "/imu")


def test_force_sensors_without_a_usable_sample_are_refused_for_kms_only(tmp_path):
    topics = basic_topics(10)
    topics["/ft/left"] = [(t, wrench_msg(0, force=[float("nan")] * 3))
                          for t, _ in topics["/ft/left"]]
    p = write_raw(tmp_path / "ftnan.mcap", topics)
    log = jio.read_log(p)  # the contact model does not need them: accepted, with a warning
    assert not log.ft_left_mask.any() and log.skipped["/ft/left"] == 20
    assert "/ft/left: no usable sample in the whole log" in log.warnings
    with pytest.raises(LogFormatError, match="no usable sample") as ei:
        jio.read_log(p, require_ft=True)
    check_error(ei.value, p, "/ft/left")


def test_dropouts_and_plan_gaps_are_reported(tmp_path):
    T = 400  # 0.8 s of plan
    topics = basic_topics(T, ft=False)
    imu = [(t, imu_msg(j % 10)) for j, (t, _m) in enumerate(topics["/imu"])]
    start, stop = T0 + 100_000_000, T0 + 350_000_000  # no IMU sample for 0.25 s
    topics["/imu"] = [(t, m) for t, m in imu if not start < t < stop]
    plan = topics["/plan"]
    # the plan (not the IMU) pauses for 2 s after step 300
    topics["/plan"] = plan[:300] + [(t + 2 * 10**9, m) for t, m in plan[300:]]
    topics["/imu"] = [(t + (2 * 10**9 if t > plan[299][0] else 0), m) for t, m in topics["/imu"]]
    log = jio.read_log(write_raw(tmp_path / "gaps.mcap", topics))
    assert log.t_ns.shape == (T,) and log.dt[300] == pytest.approx(2.002)
    t_gap = plan[300][0] + 2 * 10**9
    assert (f"/plan: 1 gap(s) longer than 10 x the median step (0.002000 s); the longest "
            f"2.002 s before step 300 at log_time {t_gap} ns "
            f"({t_gap // 10**9}.{t_gap % 10**9:09d} s) (the filter predicts across it in one "
            "step)") in log.warnings
    # two IMU dropouts: the 0.255 s one, and the plan's pause (no IMU sample across it either)
    drop = [w for w in log.warnings if w.startswith("/imu: 2 dropout(s) longer than 0.1 s")]
    assert len(drop) == 1 and "the longest 2.005 s" in drop[0], log.warnings


# ----------------------------------------------------------------------------------------------
# Writing
# ----------------------------------------------------------------------------------------------
def _arrays(T=50, seed=0):
    rng = np.random.default_rng(seed)
    d = {"t_ns": T0 + np.arange(T, dtype=np.int64) * STEP}
    for n, k in jio.PLAN_FIELDS:
        d[n] = rng.standard_normal((T, k) if k else T)
    d["switch"] = np.zeros(T, bool)
    d["switch"][[10, 30]] = True
    d["switch_shift"] = np.zeros((T, 2))
    d["switch_shift"][10] = [0.3, -0.1]
    d["switch_yaw"] = np.zeros(T)
    d["switch_yaw"][30] = 0.25
    for n, k in jio.IMU_FIELDS:
        d["imu_" + n] = rng.standard_normal((T, k))
    d["imu_orientation"] /= np.linalg.norm(d["imu_orientation"], axis=1, keepdims=True)
    d["imu_mask"] = np.tile([True, False, True, False, False], T // 5)
    d["imu_linear_acceleration"][2, 1] = np.nan  # written as a missing sample
    for side in ("right", "left"):
        for n, k in jio.WRENCH_FIELDS:
            d[f"ft_{side}_{n}"] = rng.standard_normal((T, k))
    d["truth"] = jio.Truth(
        *[rng.standard_normal((T, k)) for _, k in jio.TRUTH_FIELDS], mask=np.ones(T, bool)
    )
    return d


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_write_log_round_trip(tmp_path, compression):
    d = _arrays()
    p = tmp_path / "rt.mcap"
    robot = {**jio.LOLA_ROBOT, "mass": 55.5}
    jio.write_log(p, d, robot=robot, source="sim", scenario="walk", compression=compression)
    log = jio.read_log(p, require_ft=True, require_truth=True)
    np.testing.assert_array_equal(log.t_ns, d["t_ns"])
    for n, _ in jio.PLAN_FIELDS:
        np.testing.assert_array_equal(getattr(log, n), d[n])
    for n in ("switch", "switch_shift", "switch_yaw"):
        np.testing.assert_array_equal(getattr(log, n), d[n])
    m = d["imu_mask"].copy()
    m[2] = False
    np.testing.assert_array_equal(log.imu_mask, m)
    assert log.skipped["/imu"] == 1
    np.testing.assert_array_equal(log.imu_orientation[m], d["imu_orientation"][m])
    np.testing.assert_array_equal(log.ft_left_torque, d["ft_left_torque"])
    np.testing.assert_array_equal(log.truth.x_S, d["truth"].x_S)
    assert log.robot["mass"] == 55.5 and log.robot_missing == ()
    assert (log.source, log.scenario) == ("sim", "walk")

    # the file itself follows the contract (read with the raw mcap reader)
    with open(p, "rb") as f:
        r = make_reader(f)
        summary = r.get_summary()
        chans = {c.topic: c for c in summary.channels.values()}
        assert set(chans) == {"/plan", "/imu", "/ft/right", "/ft/left", "/truth"}
        for topic, c in chans.items():
            s = summary.schemas[c.schema_id]
            assert (c.message_encoding, s.encoding, s.name) == (
                "json",
                "jsonschema",
                SCHEMAS[topic],
            )
            assert json.loads(s.data)["type"] == "object"
        want = {"zstd": "zstd", "lz4": "lz4", "none": ""}[compression]
        assert {ci.compression for ci in summary.chunk_indexes} == {want}
        meta = {m.name: m.metadata for m in r.iter_metadata()}
        assert meta["jaxest.robot"]["mass"] == "55.5" and meta["jaxest.log"]["source"] == "sim"
        plan = [json.loads(m.data) for _, c, m in r.iter_messages(topics=["/plan"])]
    assert plan[0]["stance_switch"] is None
    assert plan[10]["stance_switch"] == {"shift": [0.3, -0.1], "yaw": 0.0}
    assert len(plan) == 50


def test_write_log_from_a_read_log(tmp_path):
    """A Log read from a file (FT absent, a stance switch, NaN sensor steps) writes back."""
    topics = basic_topics(20, ft=False, truth=True)
    t3, m3 = topics["/plan"][3]
    topics["/plan"][3] = (t3, {**m3, "stance_switch": {"shift": [0.3, -0.05], "yaw": 0.1}})
    log = jio.read_log(write_raw(tmp_path / "in.mcap", topics))
    jio.write_log(tmp_path / "out.mcap", log)
    again = jio.read_log(tmp_path / "out.mcap")
    for name in log._fields:
        a, b = getattr(log, name), getattr(again, name)
        if isinstance(a, np.ndarray):
            np.testing.assert_array_equal(a, b, err_msg=name)
    np.testing.assert_array_equal(again.truth.x_V, log.truth.x_V)
    assert again.topics == ("/plan", "/imu", "/truth")
    assert (again.robot, again.source, again.scenario) == (log.robot, "sim", "unit test")


def test_without_orjson(tmp_path, monkeypatch):
    """The standard-library JSON path reads and writes the same (NaN tokens included)."""
    monkeypatch.setattr(decode, "_orjson", None)  # the reader's JSON
    monkeypatch.setattr(write, "_orjson", None)  # the writer's
    d = _arrays()
    jio.write_log(tmp_path / "w.mcap", d)
    log = jio.read_log(tmp_path / "w.mcap")
    np.testing.assert_array_equal(log.com_velocity, d["com_velocity"])
    assert log.skipped["/imu"] == 1 and not log.imu_mask[2]
    topics = basic_topics(10, ft=False)
    topics["/imu"][1] = (topics["/imu"][1][0], imu_msg(1, angular_velocity=[0.0, None, 0.0]))
    topics["/imu"][2] = (topics["/imu"][2][0], b"{oops")
    with pytest.raises(LogFormatError, match="not valid JSON") as ei:
        jio.read_log(write_raw(tmp_path / "r.mcap", topics))
    check_error(ei.value, tmp_path / "r.mcap", "/imu", 2, topics["/imu"][2][0])


def test_write_log_rejects_bad_arrays(tmp_path):
    d = _arrays()
    d["com_position"] = d["com_position"].copy()
    d["com_position"][5, 0] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        jio.write_log(tmp_path / "x.mcap", d)
    d = _arrays()
    d["torso_tilt"] = d["torso_tilt"][:, :1]
    with pytest.raises(ValueError, match="torso_tilt"):
        jio.write_log(tmp_path / "x.mcap", d)
    assert os.listdir(tmp_path) == []


def test_write_estimate(tmp_path):
    T = 20
    rng = np.random.default_rng(3)
    t_ns = T0 + np.arange(T, dtype=np.int64) * STEP + 7  # odd ns: must survive exactly
    est = {n: rng.standard_normal((T, k)) for n, k in jio.ESTIMATE_FIELDS}
    est["P_V_diag"][4, 1] = np.nan  # a diverged value is written, as null
    extra = {
        "/smoothed": {"x_V": rng.standard_normal((T, 6)), "x_S": rng.standard_normal((T, 6))},
        "/contact/right": ("jaxest.Contact", {"force": np.ones((T, 2)), "on": np.ones(T, bool)}),
    }
    p = tmp_path / "est.mcap"
    jio.write_estimate(
        p,
        t_ns,
        est["x_V"],
        est["x_S"],
        est["P_V_diag"],
        est["P_S_diag"],
        est["com_position"],
        est["com_velocity"],
        extra_topics=extra,
        metadata={"jaxest.run": {"seed": "3"}},
    )
    with open(p, "rb") as f:
        r = make_reader(f)
        got: dict = {}
        for s, c, m in r.iter_messages():
            got.setdefault(c.topic, []).append(
                (s.name, s.encoding, c.message_encoding, m.log_time, json.loads(m.data))
            )
        meta = {m.name: m.metadata for m in r.iter_metadata()}
    assert set(got) == {"/estimate", "/smoothed", "/contact/right"}
    est_msgs = got["/estimate"]
    assert [m[3] for m in est_msgs] == t_ns.tolist()
    assert {m[:3] for m in est_msgs} == {("jaxest.Estimate", "jsonschema", "json")}
    for k, (_, _, _, _, d) in enumerate(est_msgs):
        assert set(d) == {n for n, _ in jio.ESTIMATE_FIELDS}
        for n, _ in jio.ESTIMATE_FIELDS:
            if n == "P_V_diag" and k == 4:
                assert d[n][1] is None
                continue
            np.testing.assert_array_equal(d[n], est[n][k])
    assert got["/smoothed"][0][0] == "jaxest.Smoothed"
    np.testing.assert_array_equal(
        [m[4]["x_S"] for m in got["/smoothed"]], extra["/smoothed"]["x_S"]
    )
    assert got["/contact/right"][0][0] == "jaxest.Contact"
    assert got["/contact/right"][3][4] == {"force": [1.0, 1.0], "on": True}
    assert meta == {"jaxest.run": {"seed": "3"}}


def test_write_estimate_float_times_and_shape_errors(tmp_path):
    T = 4
    z6, z3 = np.zeros((T, 6)), np.zeros((T, 3))
    p = tmp_path / "e.mcap"
    jio.write_estimate(p, np.arange(T) * 0.002 + 1.0, z6, z6, z6, z6, z3, z3)
    with open(p, "rb") as f:
        times = [m.log_time for _, _, m in make_reader(f).iter_messages()]
    assert times == [1_000_000_000, 1_002_000_000, 1_004_000_000, 1_006_000_000]
    with pytest.raises(ValueError, match="x_S"):
        jio.write_estimate(p, np.arange(T), z6, z3, z6, z6, z3, z3)
    with pytest.raises(ValueError, match="strictly increasing"):
        jio.write_estimate(p, np.zeros(T, np.int64), z6, z6, z6, z6, z3, z3)


# ----------------------------------------------------------------------------------------------
# Atomicity
# ----------------------------------------------------------------------------------------------
def test_atomic_path_helper(tmp_path):
    target = tmp_path / "out.bin"
    target.write_bytes(b"old")
    with pytest.raises(RuntimeError):
        with jio.atomic_path(target) as tmp:
            assert os.path.dirname(tmp) == str(tmp_path)
            with open(tmp, "wb") as f:
                f.write(b"half")
            raise RuntimeError("boom")
    assert target.read_bytes() == b"old"
    assert os.listdir(tmp_path) == ["out.bin"]
    with jio.atomic_path(target) as tmp:
        with open(tmp, "wb") as f:
            f.write(b"new")
    assert target.read_bytes() == b"new" and os.listdir(tmp_path) == ["out.bin"]


def test_failed_write_leaves_existing_output_untouched(tmp_path, monkeypatch):
    T = 3000  # three blocks of messages
    z6, z3 = np.zeros((T, 6)), np.zeros((T, 3))
    p = tmp_path / "est.mcap"
    jio.write_estimate(p, T0 + np.arange(T) * STEP, z6, z6, z6, z6, z3, z3)
    before = p.read_bytes()

    calls = {"n": 0}
    real = write._json_values

    def failing(a):  # one call per field and block of messages
        calls["n"] += 1
        if calls["n"] > 8:  # fail in the middle of the message stream
            raise OSError("disk full (simulated)")
        return real(a)

    monkeypatch.setattr(write, "_json_values", failing)
    with pytest.raises(OSError, match="disk full"):
        jio.write_estimate(p, T0 + np.arange(T) * STEP, z6 + 1, z6, z6, z6, z3, z3)
    assert calls["n"] > 8
    assert p.read_bytes() == before
    assert os.listdir(tmp_path) == ["est.mcap"]

    d = _arrays()
    log_path = tmp_path / "log.mcap"
    with pytest.raises(OSError):
        calls["n"] = 5
        jio.write_log(log_path, d)
    assert os.listdir(tmp_path) == ["est.mcap"]


# ----------------------------------------------------------------------------------------------
# Performance (small version of the 10-minute benchmark described in the report)
# ----------------------------------------------------------------------------------------------
def test_load_speed_one_minute_log(tmp_path):
    """60 s at 500 Hz plan + 200 Hz IMU + 2 x 1 kHz FT = 162 000 messages."""
    n_ms = 60_000
    plan_b = [json.dumps(plan_msg(k)).encode() for k in range(n_ms // 2)]
    imu_b = json.dumps(imu_msg(1)).encode()
    wr_b = json.dumps(wrench_msg(1)).encode()
    p = tmp_path / "minute.mcap"
    with open(p, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start()
        ids = {}
        for topic in ("/plan", "/imu", "/ft/right", "/ft/left"):
            ids[topic] = w.register_channel(
                topic, "json", w.register_schema(SCHEMAS[topic], "jsonschema", b"{}")
            )
        for ms in range(n_ms):
            t = T0 + ms * 1_000_000
            if ms % 2 == 0:
                w.add_message(ids["/plan"], t, plan_b[ms // 2], t)
            if ms % 5 == 0:
                w.add_message(ids["/imu"], t, imu_b, t)
            w.add_message(ids["/ft/right"], t, wr_b, t)
            w.add_message(ids["/ft/left"], t, wr_b, t)
        w.finish()
    start = time.perf_counter()
    log = jio.read_log(p, require_ft=True)
    elapsed = time.perf_counter() - start
    assert log.t_ns.shape == (n_ms // 2,)
    assert log.imu_mask.sum() == n_ms // 5 and log.ft_right_mask.all()
    assert elapsed < 10.0, f"1-minute log took {elapsed:.2f} s"
