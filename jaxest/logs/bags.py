"""ROS bags in: convert a recorded rosbag2 (MCAP or SQLite storage) or ROS 1 bag into a
LOG_FORMAT.md log (``jaxest convert BAG -o LOG.mcap --map MAP.toml``).

A robot's bag names its topics as its software does, times its messages by ``header.stamp``
and gives the ankle wrenches in each sensor's own frame. A **map file** (TOML) states what
LOG_FORMAT.md needs to know about them; :func:`read_map` checks it, :func:`convert` applies
it::

    time = "header"            # "header": header.stamp times a message; "receive": the bag's time
    source = "real"            # jaxest.log source: "real" (the REAL presets) or "sim"
    scenario = "lab walk 3"

    [plan]                     # one of: topic (std_msgs/msg/String, a jaxest.Plan JSON object
    topic = "/jaxest/plan"     #   per message, timed by its receive time) or file (a CSV or
    # file = "plan.csv"        #   Parquet table beside the map, see plan_table)

    [imu]
    topic = "/imu/data"        # sensor_msgs/msg/Imu
    frame = "imu_link"         # the header.frame_id every message must carry (optional)
    rotation = [0, 0, 0, 1]    # quaternion (x, y, z, w) of the sensor frame in the IMU frame
                               #   (the body frame at the COM, appendix E): v_IMU = R v_sensor

    [ft.right]                 # and [ft.left]; both optional (the KON model needs neither)
    topic = "/ft_right"        # geometry_msgs/msg/WrenchStamped (or Wrench, then time = receive)
    frame = "r_ft_sensor"      # required: the header.frame_id the rotation below belongs to
    rotation = [0, 0, 0, 1]    # quaternion of the sensor frame in T: v_T = R v_sensor
    offset = [0, 0, 0]         # [m] the sensor frame's origin relative to K (L), in T
    sign = -1                  # -1: the sensor reads the foot's load (thesis eq. E.10/E.11);
                               # +1: it already gives the foot's force on the robot

A wrench becomes, per LOG_FORMAT.md, the force the foot applies to the robot at K (L) in T:
``F = sign R F_s`` and ``M = sign R M_s + offset x F``. The IMU's angular velocity and specific
force are rotated into the IMU frame (``R w_s``, ``R a_s``) and its orientation becomes
``q_s * conj(q_R)``, which rotates IMU-frame vectors into the gravity-aligned frame.

Bad input is refused with :class:`jaxest.io.LogFormatError` naming the bag, the topic, the first
offending message (index, time) and the field: a missing topic, an unexpected message type, a
``frame_id`` other than the map's, an IMU that publishes no orientation
(``orientation_covariance[0] == -1``), a plan message that is not a ``jaxest.Plan``. A bad map
is a :class:`MapError` naming the map file and key. Nothing is written then; the output is
written atomically (:func:`jaxest.io.write_log`).

The bag's messages are read (and, for the tests, written) by :mod:`jaxest.logs.bag_io`; this
module holds the map and robot files and the conversion of the topics into LOG_FORMAT.md
arrays.

This module imports numpy and, through :mod:`jaxest.logs.bag_io`, ``rosbags`` (and pandas
for a plan table); never JAX.
"""

from __future__ import annotations

import math
import os
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any, NamedTuple, cast

import numpy as np

from jaxest import rotations
from jaxest.logs.bag_io import _BATCH, IMU_TYPE, PLAN_TYPE, WRENCH_TYPES, _Raw, _read_topics
from jaxest.logs.decode import _json_block
from jaxest.logs.errors import LogFormatError
from jaxest.logs.read import Log
from jaxest.logs.topics import _SPECS
from jaxest.logs.write import write_log
from jaxest.schema import LOLA_ROBOT, PLAN_FIELDS

__all__ = ["BagMap", "ConvertReport", "MapError", "convert", "plan_table", "read_map",
           "read_robot"]


class MapError(ValueError):
    """A map (or robot) file is malformed; the message names the file and the key."""


class ImuMap(NamedTuple):
    topic: str
    frame: str | None  # the header.frame_id required of every message (None: not checked)
    rotation: np.ndarray  # (4,) quaternion (x, y, z, w) of the sensor frame in the IMU frame
    time: str  # "header" | "receive"


class WrenchMap(NamedTuple):
    topic: str
    frame: str  # the header.frame_id the transform belongs to
    rotation: np.ndarray  # (4,) quaternion (x, y, z, w) of the sensor frame in T
    offset: np.ndarray  # (3,) m, the sensor frame's origin relative to K (L), in T
    sign: float  # -1 (the sensor reads the foot's load) or +1
    time: str  # "header" | "receive"


class BagMap(NamedTuple):
    """A checked map file (see the module docstring)."""

    path: str
    plan_topic: str | None
    plan_file: str | None  # absolute path of a CSV/Parquet plan table
    imu: ImuMap
    ft: dict[str, WrenchMap]  # "right"/"left" -> map (absent: not converted)
    source: str  # "real" | "sim"
    scenario: str


class ConvertReport(NamedTuple):
    """What :func:`convert` wrote: messages per LOG_FORMAT topic, the time it took."""

    out: str
    messages: dict[str, int]
    seconds: float
    warnings: tuple[str, ...]


# ----------------------------------------------------------------------------------------------
# Map and robot files
# ----------------------------------------------------------------------------------------------
def _toml(path: str | os.PathLike) -> dict:
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise MapError(f"{path}: not valid TOML ({exc})") from None


def _vector(path: str, key: str, value: Any, n: int) -> np.ndarray:
    ok = (isinstance(value, list) and len(value) == n
          and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value))
    a = np.asarray(value, np.float64) if ok else None
    if a is None or not np.isfinite(a).all():
        raise MapError(f"{path}: {key} must be a list of {n} finite numbers, got {value!r}")
    return a


def _unit_quaternion(path: str, key: str, value: Any) -> np.ndarray:
    q = _vector(path, key, value, 4)
    norm = float(np.linalg.norm(q))
    if abs(norm - 1.0) > 1e-6:
        raise MapError(f"{path}: {key} must be a unit quaternion (x, y, z, w), its norm is "
                       f"{norm:.6g}")
    return q / norm


def _only(path: str, where: str, table: Mapping, keys: set[str]) -> None:
    extra = set(table) - keys
    if extra:
        raise MapError(f"{path}: [{where}] has unknown keys {sorted(extra)}; allowed: "
                       f"{sorted(keys)}")


def _time(path: str, key: str, value: Any) -> str:
    if value not in ("header", "receive"):
        raise MapError(f"{path}: {key} must be 'header' or 'receive', got {value!r}")
    return value


def _string(path: str, key: str, value: Any) -> str:
    if not isinstance(value, str) or not value:
        raise MapError(f"{path}: {key} must be a non-empty string, got {value!r}")
    return value


def read_map(path: str | os.PathLike) -> BagMap:
    """Read and check a map file (TOML, the module docstring's keys)."""
    p = os.fspath(path)
    d = _toml(p)
    _only(p, "top level", d, {"time", "source", "scenario", "plan", "imu", "ft"})
    time = _time(p, "time", d.get("time", "header"))
    source = d.get("source", "real")
    if source not in ("real", "sim"):
        raise MapError(f"{p}: source must be 'real' or 'sim', got {source!r}")
    plan = d.get("plan")
    if not isinstance(plan, dict) or ("topic" in plan) == ("file" in plan):
        raise MapError(f"{p}: [plan] must give exactly one of topic (a std_msgs/msg/String "
                       "topic of jaxest.Plan JSON) or file (a CSV or Parquet table)")
    _only(p, "plan", plan, {"topic", "file"})
    plan_file = None
    if "file" in plan:
        plan_file = str((Path(p).parent / _string(p, "plan.file", plan["file"])).resolve())
    imu = d.get("imu")
    if not isinstance(imu, dict):
        raise MapError(f"{p}: [imu] is required (topic, optional frame, rotation, time)")
    _only(p, "imu", imu, {"topic", "frame", "rotation", "time"})
    imu_map = ImuMap(
        _string(p, "imu.topic", imu.get("topic")),
        None if imu.get("frame") is None else _string(p, "imu.frame", imu["frame"]),
        _unit_quaternion(p, "imu.rotation", imu.get("rotation", [0, 0, 0, 1])),
        _time(p, "imu.time", imu.get("time", time)))
    ft = d.get("ft", {})
    if not isinstance(ft, dict):
        raise MapError(f"{p}: [ft] must hold tables [ft.right] and/or [ft.left]")
    _only(p, "ft", ft, {"right", "left"})
    wrenches = {}
    for side, w in ft.items():
        key = f"ft.{side}"
        if not isinstance(w, dict):
            raise MapError(f"{p}: [{key}] must be a table")
        _only(p, key, w, {"topic", "frame", "rotation", "offset", "sign", "time"})
        if "frame" not in w:
            raise MapError(f"{p}: [{key}] needs frame: the header.frame_id of the sensor "
                           "frame that rotation and offset describe (\"T\" with the identity "
                           "if the wrench is already in T)")
        sign = w.get("sign", -1)
        if sign not in (-1, 1):
            raise MapError(f"{p}: {key}.sign must be -1 or 1, got {sign!r}")
        wrenches[side] = WrenchMap(
            _string(p, f"{key}.topic", w.get("topic")), _string(p, f"{key}.frame", w["frame"]),
            _unit_quaternion(p, f"{key}.rotation", w.get("rotation", [0, 0, 0, 1])),
            _vector(p, f"{key}.offset", w.get("offset", [0, 0, 0]), 3), float(sign),
            _time(p, f"{key}.time", w.get("time", time)))
    return BagMap(p, None if "topic" not in plan else _string(p, "plan.topic", plan["topic"]),
                  plan_file, imu_map, wrenches, source, str(d.get("scenario", "")))


#: Robot-file keys with their units and whether they must be positive (LOG_FORMAT.md
#: ``jaxest.robot``, thesis table F.1).
ROBOT_KEYS: dict[str, tuple[str, bool]] = {
    "mass": ("kg", True), "theta_V": ("kg m^2", True), "theta_S": ("kg m^2", True),
    "g": ("m/s^2", True), "b1": ("m", True), "b2": ("m", True), "l1": ("m", True),
    "l2": ("m", True), "u": ("m", False), "v": ("m", False), "w": ("m", False),
}


#: Optional robot-file keys: the contact law of table F.2 (:data:`jaxest.io.CONTACT_ROBOT_KEYS`).
CONTACT_KEYS: dict[str, tuple[str, bool]] = {
    "c_cont": ("N/m", True), "d_cont": ("N s/m", True), "mu0": ("-", True)}


def read_robot(path: str | os.PathLike) -> dict[str, float]:
    """Read and check a robot file: TOML with the keys of :data:`ROBOT_KEYS` (SI units: mass
    [kg], theta_V/theta_S the body's inertia about x and y at the COM [kg m^2], g [m/s^2], the
    sole's half-widths b1, b2 and lengths l1 (front), l2 (back) from E/F [m], the force sensor's
    offsets u, v, w from E/F [m]; thesis table F.1, figures B.5/B.6). Every key is required,
    so that a robot is never half LOLA by accident. Optional: the contact law's
    :data:`CONTACT_KEYS` (table F.2's meaning: one planar contact point). Returns the
    ``jaxest.robot`` values."""
    p = os.fspath(path)
    d = _toml(p)
    _only(p, "top level", d, set(ROBOT_KEYS) | set(CONTACT_KEYS))
    missing = [k for k in ROBOT_KEYS if k not in d]
    if missing:
        raise MapError(f"{p}: missing {missing} (every key of table F.1 is required: "
                       + ", ".join(f"{k} [{u}]" for k, (u, _) in ROBOT_KEYS.items()) + ")")
    out = {}
    for k, (unit, positive) in {**ROBOT_KEYS, **CONTACT_KEYS}.items():
        if k not in d:
            continue
        v = d[k]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise MapError(f"{p}: {k} must be a finite number [{unit}], got {v!r}")
        if positive and v <= 0:
            raise MapError(f"{p}: {k} must be positive [{unit}], got {v!r}")
        out[k] = float(v)
    return out


# ----------------------------------------------------------------------------------------------
# Topics -> LOG_FORMAT arrays
# ----------------------------------------------------------------------------------------------
def _sample_times(bag: str, topic: str, raw: _Raw, time: str) -> tuple[np.ndarray, np.ndarray]:
    """The chosen times and the order that sorts them; a repeated time is refused."""
    if time == "header":
        if raw.decoded is None or raw.decoded.stamp_ns is None:
            raise LogFormatError(bag, "its messages have no header.stamp: set time = "
                                 "'receive' for this topic in the map", topic)
        t = raw.decoded.stamp_ns
    else:
        t = raw.receive_ns
    order = np.argsort(t, kind="stable")
    ts = t[order]
    rep = np.flatnonzero(np.diff(ts) <= 0)
    if rep.size:
        i = int(order[rep[0] + 1])
        raise LogFormatError(bag, f"two messages share the {time} time {int(t[i])} ns "
                             "(LOG_FORMAT.md needs strictly increasing sample times)",
                             topic, i, int(t[i]), "header.stamp" if time == "header" else None)
    if (ts < 0).any():
        i = int(order[0])
        raise LogFormatError(bag, "negative time", topic, i, int(t[i]), "header.stamp")
    return ts, order


def _check_frames(bag: str, topic: str, raw: _Raw, frame: str | None, receive: np.ndarray
                  ) -> None:
    assert raw.decoded is not None  # a sensor topic
    frames = raw.decoded.frame_id
    if frame is None or frames is None:
        return
    for i, f in enumerate(frames):
        if f != frame:
            raise LogFormatError(
                bag, f"frame_id {f!r} is not the map's frame {frame!r}: state this sensor's "
                "frame and its transform in the map", topic, i, int(receive[i]),
                "header.frame_id")


def _imu_arrays(bag: str, m: ImuMap, raw: _Raw) -> dict[str, np.ndarray]:
    dec = raw.decoded
    assert dec is not None  # a sensor topic
    _check_frames(bag, m.topic, raw, m.frame, raw.receive_ns)
    none = np.flatnonzero(dec.fields["orientation_covariance"][:, 0] == -1.0)
    if none.size:
        i = int(none[0])
        raise LogFormatError(bag, "the IMU publishes no orientation (orientation_covariance"
                             "[0] = -1); the estimator needs the IMU's own tilt estimate",
                             m.topic, i, int(raw.receive_ns[i]), "orientation")
    t, order = _sample_times(bag, m.topic, raw, m.time)
    R = rotations.matrix(m.rotation)
    conj = rotations.conjugate(m.rotation)
    return {"t_ns": t,
            "orientation": rotations.multiply(dec.fields["orientation"][order], conj),
            "angular_velocity": dec.fields["angular_velocity"][order] @ R.T,
            "linear_acceleration": dec.fields["linear_acceleration"][order] @ R.T}


def _wrench_arrays(bag: str, m: WrenchMap, raw: _Raw) -> dict[str, np.ndarray]:
    dec = raw.decoded
    assert dec is not None  # a sensor topic
    _check_frames(bag, m.topic, raw, m.frame, raw.receive_ns)
    t, order = _sample_times(bag, m.topic, raw, m.time)
    R = m.sign * rotations.matrix(m.rotation)
    force = dec.fields["force"][order] @ R.T
    torque = dec.fields["torque"][order] @ R.T + np.cross(m.offset, force)
    return {"t_ns": t, "force": force, "torque": torque}


def _plan_from_texts(bag: str, topic: str, raw: _Raw) -> dict[str, np.ndarray]:
    """The plan's arrays from its ``jaxest.Plan`` JSON messages, decoded and checked by the
    log reader's own decoder a block at a time (a decoded plan message is about 2 kB of
    Python objects); its errors name the bag's topic."""
    t = raw.receive_ns
    if (np.diff(t) <= 0).any():
        i = int(np.flatnonzero(np.diff(t) <= 0)[0]) + 1
        raise LogFormatError(bag, "two plan messages share a receive time (one filter "
                             "step per message needs strictly increasing times)", topic, i,
                             int(t[i]))
    blocks = []
    assert raw.texts is not None  # the plan topic
    for s in range(0, len(raw.texts), _BATCH):
        try:
            blocks.append(_json_block(bag, _SPECS["/plan"], t[s:s + _BATCH],
                                      raw.texts[s:s + _BATCH], s, suspect=True))
        except LogFormatError as e:
            raise LogFormatError(bag, e.reason, topic, e.index, e.log_time_ns,
                                 e.field) from None
    out = {"t_ns": t}
    for name, _k in PLAN_FIELDS:
        out[name] = np.concatenate([b.cols[name] for b in blocks])
    out["switch"] = np.concatenate([b.switch for b in blocks])
    out["switch_shift"] = np.concatenate([b.shift for b in blocks])
    out["switch_yaw"] = np.concatenate([b.yaw for b in blocks])
    return out


def plan_table(log: Log):
    """The plan of ``log`` as a pandas DataFrame in the plan-file layout ``[plan] file`` reads:
    ``t_ns`` (int ns), one column per scalar and ``<field>_<i>`` per vector component of
    ``jaxest.Plan`` (``com_position_0`` ... ``com_position_2``), ``stance_switch`` (bool),
    ``switch_shift_0``, ``switch_shift_1`` [m] and ``switch_yaw`` [rad] (0 where no switch)."""
    import pandas as pd

    cols: dict[str, Any] = {"t_ns": np.asarray(log.t_ns, np.int64)}
    for name, k in PLAN_FIELDS:
        a = np.asarray(getattr(log, name))
        if k == 0:
            cols[name] = a
        else:
            for i in range(k):
                cols[f"{name}_{i}"] = a[:, i]
    cols["stance_switch"] = np.asarray(log.switch, bool)
    cols["switch_shift_0"] = log.switch_shift[:, 0]
    cols["switch_shift_1"] = log.switch_shift[:, 1]
    cols["switch_yaw"] = log.switch_yaw
    return pd.DataFrame(cols)


def _plan_from_file(path: str) -> dict[str, np.ndarray]:
    import pandas as pd

    try:
        df = (pd.read_parquet(path) if path.endswith((".parquet", ".pq"))
              else pd.read_csv(path))
    except (OSError, ValueError, ImportError) as exc:
        raise LogFormatError(path, f"plan table cannot be read ({exc})") from None
    need = ["t_ns"] + [n if k == 0 else f"{n}_{i}" for n, k in PLAN_FIELDS
                       for i in range(max(k, 1))]
    missing = [c for c in need if c not in df.columns]
    if missing:
        raise LogFormatError(path, f"plan table lacks columns {missing} (see "
                             "jaxest.bags.plan_table for the layout)")
    t = df["t_ns"].to_numpy()
    if t.dtype.kind not in "iu":
        raise LogFormatError(path, "column t_ns must hold integer nanoseconds", field="t_ns")
    out: dict[str, np.ndarray] = {"t_ns": t.astype(np.int64)}
    for name, k in PLAN_FIELDS:
        cols = [name] if k == 0 else [f"{name}_{i}" for i in range(k)]
        a = df[cols].to_numpy(np.float64)
        bad = np.flatnonzero(~np.isfinite(a).all(axis=1))
        if bad.size:
            i = int(bad[0])
            raise LogFormatError(path, "non-finite plan value (row %d)" % i, "/plan", i,
                                 int(t[i]), name)
        out[name] = a[:, 0] if k == 0 else a
    sw = (df["stance_switch"].to_numpy().astype(bool) if "stance_switch" in df.columns
          else np.zeros(len(df), bool))
    out["switch"] = sw
    out["switch_shift"] = (np.where(sw[:, None], df[["switch_shift_0", "switch_shift_1"]]
                                    .to_numpy(np.float64), 0.0) if sw.any()
                           else np.zeros((len(df), 2)))
    out["switch_yaw"] = (np.where(sw, df["switch_yaw"].to_numpy(np.float64), 0.0) if sw.any()
                         else np.zeros(len(df)))
    return out


def convert(bag: str | os.PathLike, out: str | os.PathLike, bag_map: BagMap | str | os.PathLike,
            robot: Mapping[str, float] | str | os.PathLike | None = None, *,
            progress=None) -> ConvertReport:
    """Convert ``bag`` by ``bag_map`` (a :class:`BagMap` or a map file's path) into the
    LOG_FORMAT.md log ``out`` (written atomically).

    ``robot``: the ``jaxest.robot`` values or a robot file's path (:func:`read_robot`); None
    writes LOLA's (table F.1) and says so in the report's warnings. ``progress(done, total)``:
    called with the messages read so far, while the bag is read.
    """
    import time as _time

    t0 = _time.perf_counter()
    if not isinstance(bag_map, BagMap):
        bag_map = read_map(bag_map)
    if robot is not None and not isinstance(robot, Mapping):
        robot = read_robot(robot)
    bag = os.fspath(bag)
    wanted: dict[str, tuple[str, ...]] = {bag_map.imu.topic: (IMU_TYPE,)}
    for w in bag_map.ft.values():
        wanted[w.topic] = WRENCH_TYPES
    if bag_map.plan_topic is not None:
        wanted[bag_map.plan_topic] = (PLAN_TYPE,)
    if len(wanted) < 1 + len(bag_map.ft) + (bag_map.plan_topic is not None):
        raise MapError(f"{bag_map.path}: one bag topic is mapped twice")
    raw = _read_topics(bag, wanted, progress)
    plan = (_plan_from_texts(bag, bag_map.plan_topic, raw.pop(bag_map.plan_topic))
            if bag_map.plan_topic is not None
            else _plan_from_file(cast(str, bag_map.plan_file)))  # read_map: topic or file
    sensors = {"/imu": _imu_arrays(bag, bag_map.imu, raw[bag_map.imu.topic])}
    for side, w in bag_map.ft.items():
        sensors[f"/ft/{side}"] = _wrench_arrays(bag, w, raw[w.topic])
    warnings = []
    if robot is None:
        warnings.append("no robot file: the log carries LOLA's parameters (thesis table F.1)")
    meta = {"jaxest.convert": {"bag": os.path.basename(os.path.abspath(bag)),
                               "map": os.path.basename(bag_map.path)}}
    try:
        write_log(out, plan, robot=dict(robot) if robot is not None else LOLA_ROBOT,
                  source=bag_map.source, scenario=bag_map.scenario, metadata=meta,
                  sensors=sensors)
    except ValueError as exc:
        raise LogFormatError(bag, f"cannot be written as a log: {exc}") from None
    counts = {"/plan": int(plan["t_ns"].shape[0]),
              **{k: int(v["t_ns"].shape[0]) for k, v in sensors.items()}}
    return ConvertReport(os.fspath(out), counts, _time.perf_counter() - t0, tuple(warnings))
