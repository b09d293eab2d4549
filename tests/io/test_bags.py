"""ROS bags in (jaxest.bags, jaxest.cdr): a bag recorded the way a robot records it (its own
topic names, header stamps, the IMU rotated by its mounting, the wrenches in their sensor
frames and signs) converts back to the sample log it was made from, and bad bags and maps are
refused with located errors, writing nothing."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from jaxest import bags, io
from jaxest.logs import cdr

ROOT = Path(__file__).resolve().parents[2]
WALK = ROOT / "data" / "walk.mcap"
Q_IMU = np.array([0.1, -0.2, 0.3, 0.9]) / np.linalg.norm([0.1, -0.2, 0.3, 0.9])
Q_FT = np.array([0.0, np.sin(np.pi / 4), 0.0, np.cos(np.pi / 4)])  # sensor x along T's -z
OFFSET = np.array([0.01, -0.02, 0.03])
STORE = get_typestore(Stores.ROS2_HUMBLE)


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    """Both storages of the walk, with their map files."""
    d = tmp_path_factory.mktemp("bags")
    for storage in ("mcap", "sqlite3", "ros1"):
        bags.write_bag(WALK, d / (f"walk_{storage}" + (".bag" if storage == "ros1" else "")),
                       storage=storage, imu_rotation=Q_IMU, ft_rotation=Q_FT, ft_offset=OFFSET,
                       map_path=d / f"map_{storage}.toml")
    return d


def _same_log(a: io.Log, b: io.Log, tol: float = 1e-12) -> None:
    for name in a._fields:
        x, y = getattr(a, name), getattr(b, name)
        if not isinstance(x, np.ndarray):
            continue
        assert x.shape == y.shape, name
        if x.dtype.kind == "f":
            assert np.array_equal(np.isnan(x), np.isnan(y)), name
            assert np.allclose(x, y, rtol=0, atol=tol, equal_nan=True), name
        else:
            assert np.array_equal(x, y), name


def _edit_map(src: Path, dst: Path, old: str, new: str) -> Path:
    text = src.read_text()
    assert old in text
    dst.write_text(text.replace(old, new, 1))
    return dst


# ---- the fast CDR path ---------------------------------------------------------------------
def _imu_msg(i, frame, rng):
    t = STORE.types
    return t["sensor_msgs/msg/Imu"](
        t["std_msgs/msg/Header"](t["builtin_interfaces/msg/Time"](i, 1000 * i + 7), frame),
        t["geometry_msgs/msg/Quaternion"](*rng.normal(size=4)), rng.normal(size=9),
        t["geometry_msgs/msg/Vector3"](*rng.normal(size=3)), rng.normal(size=9),
        t["geometry_msgs/msg/Vector3"](*rng.normal(size=3)), rng.normal(size=9))


def test_the_vectorised_cdr_decoder_equals_rosbags_deserialiser():
    rng = np.random.default_rng(0)
    # frame ids of several lengths, two with the same message length but not the same layout
    datas = [STORE.serialize_cdr(_imu_msg(i, ["imu", "", "imu_link2", "a"][i % 4], rng),
                                 "sensor_msgs/msg/Imu") for i in range(200)]
    fast = cdr.decode("sensor_msgs/msg/Imu", datas)
    slow = cdr.decode_slow("sensor_msgs/msg/Imu", datas,
                           lambda d: STORE.deserialize_cdr(d, "sensor_msgs/msg/Imu"))
    assert fast is not None
    assert np.array_equal(fast.stamp_ns, slow.stamp_ns) and fast.frame_id == slow.frame_id
    for k in slow.fields:
        assert np.array_equal(fast.fields[k], slow.fields[k]), k
    w = cdr.decode("geometry_msgs/msg/WrenchStamped", cdr.encode(
        "geometry_msgs/msg/WrenchStamped", {"force": np.ones((3, 3)), "torque": np.eye(3)},
        np.array([1, 2, 3_000_000_001]), "ft"))
    assert w.frame_id == ["ft"] * 3 and w.stamp_ns.tolist() == [1, 2, 3_000_000_001]
    assert np.array_equal(w.fields["torque"], np.eye(3))
    # the encoder writes what rosbags writes, byte for byte
    t = STORE.types
    msg = t["geometry_msgs/msg/WrenchStamped"](
        t["std_msgs/msg/Header"](t["builtin_interfaces/msg/Time"](4, 5), "r_ft"),
        t["geometry_msgs/msg/Wrench"](t["geometry_msgs/msg/Vector3"](1.0, 2.0, 3.0),
                                      t["geometry_msgs/msg/Vector3"](4.0, 5.0, 6.0)))
    ref = bytes(STORE.serialize_cdr(msg, "geometry_msgs/msg/WrenchStamped"))
    mine = cdr.encode("geometry_msgs/msg/WrenchStamped",
                      {"force": [[1.0, 2.0, 3.0]], "torque": [[4.0, 5.0, 6.0]]},
                      np.array([4_000_000_005]), "r_ft")[0]
    assert mine == ref
    # outside the fast path: None, so the caller falls back (never a wrong decode)
    assert cdr.decode("geometry_msgs/msg/WrenchStamped", [ref[:-1]]) is None
    assert cdr.decode("geometry_msgs/msg/WrenchStamped", [b"\x00\x00" + ref[2:]]) is None


# ---- conversion ----------------------------------------------------------------------------
@pytest.mark.parametrize("storage", ["mcap", "sqlite3", "ros1"])
def test_a_recorded_bag_converts_back_to_its_log(made, tmp_path, storage):
    bag = made / (f"walk_{storage}" + (".bag" if storage == "ros1" else ""))
    rep = bags.convert(bag, tmp_path / "c.mcap", made / f"map_{storage}.toml")
    assert rep.messages == {"/plan": 3000, "/imu": 1200, "/ft/right": 3000, "/ft/left": 3000}
    _same_log(io.read_log(WALK), io.read_log(tmp_path / "c.mcap"))


def test_the_converted_bags_give_the_sample_logs_estimate(made, tmp_path):
    """With the force-sensor model (KMS), so that the wrenches' frames and signs count; the
    thesis's explicit Euler keeps the compilation short (the default estimator runs on a
    converted bag in the README's quick-start, test_cli_as_typed.py)."""
    from jaxest import pipeline
    from jaxest.biped import estimator as E
    from jaxest.core.theta import with_settings

    thesis = E.EstimatorConfig.thesis()
    config = dataclasses.replace(thesis, model="KMS", theta=with_settings(thesis.theta, 0.0))
    kw = dict(estimator=config, chunk=256, compilation_cache=False)
    ref = pipeline.filter_log(WALK, **kw).estimate
    for storage in ("sqlite3", "mcap"):
        bags.convert(made / f"walk_{storage}", tmp_path / "c.mcap", made / "map_mcap.toml")
        got = pipeline.filter_log(tmp_path / "c.mcap", tmp_path / "e.mcap", **kw).estimate
        np.testing.assert_allclose(got.mean, ref.mean, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(got.P_diag, ref.P_diag, rtol=1e-9, atol=1e-15)
        np.testing.assert_allclose(got.com_position, ref.com_position, rtol=1e-9, atol=1e-12)
    from jaxest import tables

    df = tables.load_estimate(tmp_path / "e.mcap")
    assert df.shape[0] == 3000 and df.index.name == "t" and df.index[1] == pytest.approx(0.002)
    np.testing.assert_array_equal(df["dz_S"].to_numpy(), got.mean[:, 10])
    np.testing.assert_array_equal(df["P_x_S"].to_numpy(), got.P_diag[:, 8])
    np.testing.assert_array_equal(df["vcom_z"].to_numpy(), got.com_velocity[:, 2])
    assert {"nis", "health_flags"} <= set(df.columns) and "force_x" not in df.columns


def test_a_plan_table_beside_the_bag_replaces_the_plan_topic(made, tmp_path):
    log = io.read_log(WALK)
    bags.plan_table(log).to_csv(tmp_path / "plan.csv", index=False, float_format="%.17g")
    m = _edit_map(made / "map_mcap.toml", tmp_path / "map.toml", 'topic = "/jaxest/plan"',
                  'file = "plan.csv"')
    bags.convert(made / "walk_mcap", tmp_path / "c.mcap", m)
    _same_log(log, io.read_log(tmp_path / "c.mcap"))


def test_receive_time_instead_of_header_stamp(made, tmp_path):
    m = _edit_map(made / "map_mcap.toml", tmp_path / "map.toml", 'time = "header"',
                  'time = "receive"')
    bags.convert(made / "walk_mcap", tmp_path / "c.mcap", m)
    from jaxest.pipeline import read_topics

    got = read_topics(tmp_path / "c.mcap", ["/imu"])["/imu"]["t_ns"]
    want = read_topics(WALK, ["/imu"])["/imu"]["t_ns"] + 250_000  # write_bag's latency
    assert np.array_equal(got, want)


def test_a_robot_file_goes_into_the_log(made, tmp_path):
    from jaxest import pipeline
    from jaxest.biped import estimator as E

    robot = tmp_path / "robot.toml"
    values = {**io.LOLA_ROBOT, "mass": 42.5, "theta_S": 3.25, "l1": 0.2, "c_cont": 4.5e5}
    robot.write_text("".join(f"{k} = {v!r}\n" for k, v in values.items()))
    rep = bags.convert(made / "walk_mcap", tmp_path / "c.mcap", made / "map_mcap.toml", robot)
    assert rep.warnings == ()
    lg = io.read_log(tmp_path / "c.mcap")
    assert lg.robot == values and lg.robot_missing == ()
    biped = pipeline.params_from_log(lg, "SIM", E.EstimatorConfig.thesis()).biped
    assert float(biped.robot.m) == 42.5 and float(biped.robot.l1) == 0.2
    assert float(biped.contact.c_cont) == 4.5e5 and float(biped.contact.d_cont) == 2.4e3
    robust = pipeline.params_from_log(lg, "SIM", E.EstimatorConfig()).biped  # a law per corner
    assert float(robust.contact.c_cont) == 4.5e5 and float(robust.contact.d_cont) == 2.4e3
    centre = pipeline.params_from_log(  # the sole's centre line, two pads a point
        lg, "SIM", E.EstimatorConfig(sole="centre", pads_per_point=2.0)).biped
    assert float(centre.contact.c_cont) == 9.0e5 and float(centre.contact.d_cont) == 4.8e3
    robot.write_text("".join(f"{k} = {v!r}\n" for k, v in values.items() if k != "g"))
    with pytest.raises(bags.MapError, match=r"robot.toml: missing \['g'\]"):
        bags.read_robot(robot)
    robot.write_text("".join(f"{k} = {v!r}\n" for k, v in {**values, "mass": -1.0}.items()))
    with pytest.raises(bags.MapError, match=r"mass must be positive \[kg\]"):
        bags.read_robot(robot)
    robot.write_text("".join(f"{k} = {v!r}\n" for k, v in {**values, "k_cont": 1.0}.items()))
    with pytest.raises(bags.MapError, match=r"unknown keys \['k_cont'\]"):
        bags.read_robot(robot)


# ---- refusals ------------------------------------------------------------------------------
def _refused(made, tmp_path, old, new, bag=None, map_name="map_mcap.toml", **match):
    m = _edit_map(made / map_name, tmp_path / "map.toml", old, new)
    out = tmp_path / "out.mcap"
    out.write_bytes(b"an older output")
    bag = bag or made / "walk_mcap"
    with pytest.raises(io.LogFormatError) as info:
        bags.convert(bag, out, m)
    err = info.value
    assert err.path == str(bag)
    for key, value in match.items():
        assert getattr(err, key) == value, (key, str(err))
    assert out.read_bytes() == b"an older output"  # nothing written over it
    assert not [p.name for p in tmp_path.iterdir() if p.name.endswith(".tmp")]  # no temp file
    return str(err)


def test_a_wrench_in_another_frame_is_refused(made, tmp_path):
    text = _refused(made, tmp_path, 'frame = "r_ft_sensor"', 'frame = "r_sole"',
                    topic="/r_foot/ft", index=0, field="header.frame_id",
                    log_time_ns=1_700_000_000_001_250_000)
    assert "'r_ft_sensor' is not the map's frame 'r_sole'" in text


def test_a_missing_topic_is_refused(made, tmp_path):
    text = _refused(made, tmp_path, 'topic = "/imu/data"', 'topic = "/imu/raw"',
                    topic="/imu/raw")
    assert "not in the bag" in text and "/imu/data" in text


def test_a_topic_of_an_unexpected_type_is_refused(made, tmp_path):
    (tmp_path / "base.toml").write_text(
        '[plan]\ntopic = "/jaxest/plan"\n[imu]\ntopic = "/imu/data"\n')
    text = _refused(tmp_path, tmp_path, 'topic = "/imu/data"', 'topic = "/l_foot/ft"',
                    topic="/l_foot/ft", bag=made / "walk_mcap", map_name="base.toml")
    assert "unexpected message type 'geometry_msgs/msg/WrenchStamped'" in text


def test_an_imu_without_orientation_is_refused(made, tmp_path):
    from rosbags.highlevel import AnyReader
    from rosbags.rosbag2 import StoragePlugin, Writer

    bag = tmp_path / "noq"
    with AnyReader([made / "walk_mcap"]) as r, \
            Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conns = {}
        for c in r.connections:
            conns[c.topic] = w.add_connection(c.topic, c.msgtype, typestore=STORE)
        for c, t, data in r.messages():
            if c.topic == "/imu/data" and t > 1_700_000_001_000_000_000:
                msg = r.deserialize(data, c.msgtype)
                cov = msg.orientation_covariance.copy()
                cov[0] = -1.0
                msg.orientation_covariance = cov
                data = STORE.serialize_cdr(msg, c.msgtype)
            w.write(conns[c.topic], t, data)
    with pytest.raises(io.LogFormatError, match="publishes no orientation") as info:
        bags.convert(bag, tmp_path / "c.mcap", made / "map_mcap.toml")
    assert info.value.topic == "/imu/data" and info.value.field == "orientation"
    assert info.value.index == 200  # the first message after 1 s (200 Hz)
    assert not (tmp_path / "c.mcap").exists()


def test_a_bad_plan_message_is_located(made, tmp_path):
    from rosbags.highlevel import AnyReader
    from rosbags.rosbag2 import StoragePlugin, Writer

    bag = tmp_path / "badplan"
    with AnyReader([made / "walk_mcap"]) as r, \
            Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conns = {c.topic: w.add_connection(c.topic, c.msgtype, typestore=STORE)
                 for c in r.connections}
        n = 0
        for c, t, data in r.messages():
            if c.topic == "/jaxest/plan":
                if n == 17:
                    msg = r.deserialize(data, c.msgtype)
                    data = STORE.serialize_cdr(type(msg)(msg.data.replace(
                        '"torso_yaw":', '"torso_yaw":[1,2],"x":', 1)), c.msgtype)
                n += 1
            w.write(conns[c.topic], t, data)
    with pytest.raises(io.LogFormatError) as info:
        bags.convert(bag, tmp_path / "c.mcap", made / "map_mcap.toml")
    e = info.value
    assert (e.topic, e.index, e.field) == ("/jaxest/plan", 17, "torso_yaw")
    assert e.log_time_ns == 1_700_000_000_034_000_000


@pytest.mark.parametrize("old,new,message", [
    ("sign = -1", "sign = 2", "ft.right.sign must be -1 or 1"),
    ("rotation = [0.10", "rotation = [0.20", "imu.rotation must be a unit quaternion"),
    ('frame = "r_ft_sensor"\n', "", "[ft.right] needs frame"),
    ('time = "header"', 'time = "stamp"', "time must be 'header' or 'receive'"),
    ("[plan]", "[plan]\nfile = 'x.csv'", "[plan] must give exactly one of topic"),
    ('scenario = "walk"', 'scenario = "walk"\nimu_topic = "/x"', "unknown keys ['imu_topic']"),
])
def test_a_bad_map_is_refused_naming_the_key(made, tmp_path, old, new, message):
    m = _edit_map(made / "map_mcap.toml", tmp_path / "map.toml", old, new)
    with pytest.raises(bags.MapError) as info:
        bags.read_map(m)
    assert str(info.value).startswith(str(m)) and message in str(info.value)


def test_the_bag_map_layout_is_the_documented_one(made):
    m = bags.read_map(made / "map_mcap.toml")
    assert m.imu.topic == "/imu/data" and m.imu.frame == "imu_link" and m.imu.time == "header"
    np.testing.assert_allclose(m.imu.rotation, Q_IMU)
    right = m.ft["right"]
    assert (right.topic, right.frame, right.sign) == ("/r_foot/ft", "r_ft_sensor", -1.0)
    np.testing.assert_allclose(right.offset, OFFSET)
    assert m.source == "sim" and m.scenario == "walk" and m.plan_topic == "/jaxest/plan"

