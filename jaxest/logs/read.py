"""Reading a LOG_FORMAT.md input log: :func:`read_log` gives a :class:`Log` of plain numpy
arrays with a leading axis ``T`` (one entry per ``/plan`` message, the filter's steps);
:func:`read_topics` reads the JSON topics of an output file (``/estimate`` and friends).

Contract summary (LOG_FORMAT.md is the authority):

* topics ``/plan`` (``jaxest.Plan``), ``/imu`` (``jaxest.Imu``), ``/ft/right`` and ``/ft/left``
  (``jaxest.Wrench``), ``/truth`` (``jaxest.Truth``); channels ``message_encoding="json"``,
  schemas ``encoding="jsonschema"``. ROS 2 ``cdr`` encodings of ``sensor_msgs/msg/Imu`` on
  ``/imu`` and ``geometry_msgs/msg/WrenchStamped`` on ``/ft/*`` are accepted as well;
* ``log_time`` is the sample time in integer ns, strictly increasing within a channel;
* SI units; a non-finite sensor sample (``NaN``, ``Infinity``, ``-Infinity``, ``null``) is a
  missing sample, not an error; anything else that breaks the contract raises
  :class:`~jaxest.logs.errors.LogFormatError` naming the file, the topic, the first offending
  message (index, ``log_time`` in ns and s) and the field.

Alignment (:mod:`jaxest.logs.align`): a sensor message belongs to the last ``/plan`` step at
or before its ``log_time``. Messages before the first step are dropped (counted in
:attr:`Log.dropped`). Non-finite samples are skipped (counted in :attr:`Log.skipped`) before
alignment, and so are finite samples beyond the plausibility limits
:data:`~jaxest.logs.align.SENSOR_LIMITS` (counted in :attr:`Log.implausible`); of several
finite samples in one step the latest is used and the others are counted in
:attr:`Log.merged`. A step without a usable sample holds NaN and its mask is False.

The file is read in one pass (:mod:`jaxest.logs.mcap_scan`) and its messages decoded in
batches (:mod:`jaxest.logs.decode`), so memory stays bounded by the output arrays plus one
batch.

This module imports numpy and ``mcap``; never JAX.
"""

from __future__ import annotations

import gc
import json
import math
import os
from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

import numpy as np

from jaxest.logs.align import (
    SENSOR_LIMITS,
    _align_sensor,
    _check_plan_limits,
    _plan_block,
    _plan_gap_warnings,
    _step_dt,
)
from jaxest.logs.errors import LogFormatError
from jaxest.logs.mcap_scan import _scan, _Scan
from jaxest.logs.topics import _SENSOR_TOPICS, _SPECS, _Spec
from jaxest.schema import CONTACT_ROBOT_KEYS, IMU_FIELDS, LOLA_ROBOT, PLAN_FIELDS, SWITCH_FIELDS

__all__ = ["Log", "Truth", "read_log", "read_topics"]


class Truth(NamedTuple):
    """``/truth`` aligned to the plan steps (synthetic logs only). Leading axis T.

    States follow LOG_FORMAT.md: ``x_V = (phi_V, z_V, y_V, dphi_V, dz_V, dy_V)`` and
    ``x_S = (phi_S, z_S, x_S, dphi_S, dz_S, dx_S)`` [rad, m, m, rad/s, m/s, m/s].
    """

    x_V: np.ndarray  # (T, 6) true front-view state
    x_S: np.ndarray  # (T, 6) true side-view state
    com_position: np.ndarray  # (T, 3) m, true COM in I
    com_velocity: np.ndarray  # (T, 3) m/s, true COM velocity in I
    external_force: np.ndarray  # (T, 3) N, unplanned force at the COM, in I
    mask: np.ndarray  # (T,) bool, True where the step received a finite /truth message


class Log(NamedTuple):
    """An input log aligned to the filter's steps (one step per ``/plan`` message).

    All arrays are numpy, float64 unless noted, with leading axis T = number of plan steps,
    SI units, plan quantities in the planning frame T. Sensor arrays hold NaN on steps whose
    mask is False (no usable sample in that step).
    """

    path: str  # the file that was read
    t_ns: np.ndarray  # (T,) int64, plan log_time in ns, exactly as in the file (absolute)
    t: np.ndarray  # (T,) s, t_ns / 1e9 (absolute, not shifted to zero)
    dt: np.ndarray  # (T,) s, dt[k] = t[k] - t[k-1]; dt[0] = dt[1] (0.0 when T == 1)
    # --- /plan (jaxest.Plan), names as in LOG_FORMAT.md ---
    com_position: np.ndarray  # (T, 3) m, planned COM r_COM
    com_velocity: np.ndarray  # (T, 3) m/s
    com_acceleration: np.ndarray  # (T, 3) m/s^2
    right_foot_position: np.ndarray  # (T, 3) m, node point E
    right_foot_velocity: np.ndarray  # (T, 3) m/s
    left_foot_position: np.ndarray  # (T, 3) m, node point F
    left_foot_velocity: np.ndarray  # (T, 3) m/s
    torso_tilt: np.ndarray  # (T, 2) rad, (beta_V, beta_S)
    torso_tilt_rate: np.ndarray  # (T, 2) rad/s
    torso_tilt_acceleration: np.ndarray  # (T, 2) rad/s^2
    torso_yaw: np.ndarray  # (T,) rad, phi_z of the IMU frame relative to I
    foot_tilt_correction: np.ndarray  # (T, 4) rad, (alpha_rV, alpha_lV, alpha_rS, alpha_lS)
    foot_tilt_correction_rate: np.ndarray  # (T, 4) rad/s
    foot_height_correction: np.ndarray  # (T, 2) m, (dr_E3, dr_F3)
    switch: np.ndarray  # (T,) bool, stance_switch non-null on that step
    switch_shift: np.ndarray  # (T, 2) m, Delta r_T (dx, dy) in I before the switch; 0 if none
    switch_yaw: np.ndarray  # (T,) rad, dphi_z of the switch; 0 if none
    # --- /imu (jaxest.Imu or sensor_msgs/msg/Imu) ---
    imu_orientation: np.ndarray  # (T, 4) quaternion (x, y, z, w)
    imu_angular_velocity: np.ndarray  # (T, 3) rad/s, IMU frame
    imu_linear_acceleration: np.ndarray  # (T, 3) m/s^2, specific force, IMU frame
    imu_mask: np.ndarray  # (T,) bool, True where the step received a finite IMU sample
    # --- /ft/right, /ft/left (jaxest.Wrench or geometry_msgs/msg/WrenchStamped), in T ---
    ft_right_force: np.ndarray  # (T, 3) N at point K
    ft_right_torque: np.ndarray  # (T, 3) N m about K
    ft_right_mask: np.ndarray  # (T,) bool (all False when the topic is absent)
    ft_left_force: np.ndarray  # (T, 3) N at point L
    ft_left_torque: np.ndarray  # (T, 3) N m about L
    ft_left_mask: np.ndarray  # (T,) bool (all False when the topic is absent)
    # --- /truth ---
    truth: Truth | None  # None when the log has no /truth
    # --- metadata and bookkeeping ---
    robot: dict[str, float]  # jaxest.robot as floats, LOLA table F.1 for missing keys
    robot_missing: tuple[str, ...]  # keys of jaxest.robot that fell back to table F.1
    source: str | None  # jaxest.log "source": "sim" | "real" (None when not given)
    scenario: str | None  # jaxest.log "scenario" (None when not given)
    metadata: dict[str, dict[str, str]]  # every metadata record, by name
    topics: tuple[str, ...]  # contract topics present in the log
    skipped: dict[str, int]  # per sensor topic: non-finite samples skipped
    merged: dict[str, int]  # per sensor topic: finite samples superseded in the same step
    dropped: dict[str, int]  # per sensor topic: samples before the first plan step
    implausible: dict[str, int]  # per sensor topic: finite samples beyond SENSOR_LIMITS, skipped
    warnings: tuple[str, ...]  # human-readable notes on all of the above

    def plan(self) -> dict[str, np.ndarray]:
        """The plan as the estimator and the gait generator hold it: a dict of the
        ``/plan`` fields and the switch arrays (:func:`jaxest.schema.plan_shapes`)."""
        return {name: getattr(self, name) for name in _PLAN_NAMES}

    def imu(self) -> dict[str, np.ndarray]:
        """The IMU samples as a dict of :data:`IMU_FIELDS` (NaN where ``imu_mask`` is False)."""
        return {name: getattr(self, f"imu_{name}") for name, _ in IMU_FIELDS}


_PLAN_NAMES = tuple(name for name, _ in (*PLAN_FIELDS, *SWITCH_FIELDS))


def _robot(path: str, meta: Mapping[str, str] | None) -> tuple[dict[str, float], tuple[str, ...]]:
    """``jaxest.robot`` -> floats, LOLA table F.1 for missing keys, the optional contact keys
    where given; raises on a bad value."""
    meta = meta or {}

    def value(key: str, positive: bool) -> float:
        try:
            val = float(meta[key])
        except (TypeError, ValueError):
            val = math.nan
        if not math.isfinite(val) or (positive and val <= 0):
            kind = "positive finite" if positive else "finite"
            raise LogFormatError(path, f"metadata record 'jaxest.robot': value {meta[key]!r} "
                                 f"is not a {kind} decimal number", field=key)
        return val

    robot = {key: value(key, False) if key in meta else default
             for key, default in LOLA_ROBOT.items()}
    missing = tuple(key for key in LOLA_ROBOT if key not in meta)
    robot.update({key: value(key, True) for key in CONTACT_ROBOT_KEYS if key in meta})
    return robot, missing


def _log_meta(path: str, meta: Mapping[str, str] | None) -> tuple[str | None, str | None]:
    """``jaxest.log`` -> (source 'sim'|'real'|None, scenario|None)."""
    meta = meta or {}
    source = meta.get("source")
    if source is not None:
        source = source.strip().lower()
        if source not in ("sim", "real"):
            raise LogFormatError(
                path,
                f"metadata record 'jaxest.log': expected 'sim' or 'real', got {meta['source']!r}",
                field="source",
            )
    return source, meta.get("scenario")


def _scan_without_gc(path: str, skip: frozenset[str] = frozenset()) -> _Scan:
    """:func:`~jaxest.logs.mcap_scan._scan` with the cyclic GC off: the millions of
    short-lived JSON containers of a long log would cost it ~40 %."""
    gc_was_on = gc.isenabled()
    gc.disable()
    try:
        return _scan(path, skip)
    finally:
        if gc_was_on:
            gc.enable()


def _present_topics(path: str, scan: _Scan, required: Sequence[str]) -> list[str]:
    """The contract topics that have messages, in contract order; a ``required`` topic
    without messages is refused."""
    present = []
    for topic in _SPECS:
        cids = [c for c, ch in scan.channels.items() if ch.topic == topic]
        n = sum(scan.counts[c] for c in cids)
        if n:
            present.append(topic)
        elif topic in required:
            why = "has no messages" if cids else "is missing"
            if topic == "/plan" and cids:
                why = "is empty (no messages): the filter needs at least one step"
            raise LogFormatError(path, f"required topic {why}", topic)
    return present


def _absent(spec: _Spec, T: int) -> dict[str, np.ndarray]:
    """The Log arrays of an absent (or unread) sensor topic: NaN samples, an all-False mask,
    as read-only broadcast views of one row (no memory per step)."""
    out: dict[str, np.ndarray] = {
        spec.prefix + name: np.broadcast_to(np.full((1, k), np.nan), (T, k))
        for name, k in spec.fields
    }
    out[spec.prefix + "mask"] = np.broadcast_to(np.zeros(1, dtype=bool), (T,))
    return out


class _Meta(NamedTuple):
    """The metadata records a Log takes its robot and its source from (internal)."""

    robot: dict[str, float]
    robot_missing: tuple[str, ...]
    source: str | None
    scenario: str | None
    warnings: list[str]


def _metadata(path: str, metadata: Mapping[str, Mapping[str, str]]) -> _Meta:
    """``jaxest.robot`` and ``jaxest.log``, checked, with notes on what they lack."""
    warnings = []
    robot, missing = _robot(path, metadata.get("jaxest.robot"))
    if missing:
        which = (
            "record absent"
            if "jaxest.robot" not in metadata
            else f"lacks keys {list(missing)}"
        )
        warnings.append(f"jaxest.robot metadata {which}: LOLA values of thesis table F.1 used")
    source, scenario = _log_meta(path, metadata.get("jaxest.log"))
    if source is None or scenario is None:
        lacking = [k for k, v in (("source", source), ("scenario", scenario)) if v is None]
        warnings.append(f"jaxest.log metadata lacks {lacking}")
    return _Meta(robot, missing, source, scenario, warnings)


def read_log(
    path: str | os.PathLike,
    require_ft: bool = False,
    require_truth: bool = False,
    limits: Mapping[str, Mapping[str, float]] | None = None,
    read_ft: bool = True,
) -> Log:
    """Read a LOG_FORMAT.md input log and align it to the plan steps.

    Args:
        path: the MCAP file.
        require_ft: refuse a log without ``/ft/right`` and ``/ft/left`` (the KMS model needs
            them); otherwise missing FT topics give all-False masks and a warning.
        require_truth: refuse a log without ``/truth`` (evaluation, tuning).
        limits: plausibility limits of sensor samples, ``{topic: {field: limit}}`` (default
            :data:`SENSOR_LIMITS`; ``{}`` accepts every finite value). Samples beyond them are
            skipped and counted in :attr:`Log.implausible`.
        read_ft: False leaves ``/ft/right`` and ``/ft/left`` undecoded (counted in
            :attr:`Log.topics` where present; their samples NaN and masks all False, as for
            an absent topic, with no warning and no check of their messages): for the contact
            model (KON), which does not use them. They were 1.2 of the 1.6 million messages
            of a 10-minute log with wrenches at 1 kHz.

    A required topic (``/plan``, ``/imu``, and the ones ``require_*`` names) must have at least
    one usable sample. Plan gaps and sensor dropouts (:data:`DROPOUT_S`) are not errors; they
    are reported in :attr:`Log.warnings`.

    Returns:
        A :class:`Log` (see its field comments for shapes and units).

    Raises:
        LogFormatError: the file breaks the contract (message: file, topic, message index and
            log_time in ns and s, field, reason).
        FileNotFoundError: no such file.
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise FileNotFoundError(path)
    if require_ft and not read_ft:
        raise ValueError("require_ft=True needs read_ft=True")
    unread = frozenset() if read_ft else frozenset(("/ft/right", "/ft/left"))
    scan = _scan_without_gc(path, unread)
    warnings: list[str] = []

    required = ["/plan", "/imu"] + (["/ft/right", "/ft/left"] if require_ft else [])
    required += ["/truth"] if require_truth else []
    present = _present_topics(path, scan, required)

    plan = _plan_block(path, scan)
    t_ns = plan.t_ns
    T = t_ns.shape[0]
    dt = _step_dt(t_ns)
    out: dict[str, Any] = dict(plan.cols)
    out.update(switch=plan.switch, switch_shift=plan.shift, switch_yaw=plan.yaw)
    _check_plan_limits(path, out, t_ns)
    del plan
    if T > 2:
        warnings.extend(_plan_gap_warnings(t_ns))
    limits = SENSOR_LIMITS if limits is None else limits
    skipped, merged, dropped, implausible = {}, {}, {}, {}
    truth = None
    for topic in _SENSOR_TOPICS:
        spec = _SPECS[topic]
        if topic in unread or topic not in present:
            if topic == "/truth":
                continue
            out.update(_absent(spec, T))
            skipped[topic] = merged[topic] = dropped[topic] = implausible[topic] = 0
            if topic not in unread:
                warnings.append(f"{topic} absent: its mask is all False")
            continue
        sensor = _align_sensor(path, scan, topic, t_ns, limits, topic in required)
        al = sensor.aligned
        skipped[topic], merged[topic], dropped[topic] = sensor.skipped, al.merged, al.dropped
        implausible[topic] = sensor.implausible
        warnings.extend(sensor.warnings)
        if topic == "/truth":
            truth = Truth(**al.cols, mask=al.mask)
        else:
            out.update({spec.prefix + name: v for name, v in al.cols.items()})
            out[spec.prefix + "mask"] = al.mask

    meta = _metadata(path, scan.metadata)
    warnings.extend(meta.warnings)
    return Log(
        path=path,
        t_ns=t_ns,
        t=t_ns / 1e9,
        dt=dt,
        **out,
        truth=truth,
        robot=meta.robot,
        robot_missing=meta.robot_missing,
        source=meta.source,
        scenario=meta.scenario,
        metadata=scan.metadata,
        topics=tuple(present),
        skipped=skipped,
        merged=merged,
        dropped=dropped,
        implausible=implausible,
        warnings=tuple(warnings),
    )


def read_topics(path: str | os.PathLike, topics: Sequence[str]) -> dict:
    """Read JSON topics of an output file (``/estimate`` and friends) into arrays.

    Returns ``{topic: {"t_ns": (T,) int64, field: (T, ...) float64}}`` for the topics present.
    Raises :class:`jaxest.io.LogFormatError` for a file that is not a readable MCAP file.
    """
    from mcap.reader import make_reader

    rows: dict = {t: [] for t in topics}
    times: dict = {t: [] for t in topics}
    try:
        with open(path, "rb") as fh:
            for _, channel, message in make_reader(fh).iter_messages(topics=list(topics)):
                rows[channel.topic].append(json.loads(message.data))
                times[channel.topic].append(message.log_time)
    except Exception as exc:  # the mcap reader raises many types for a broken file
        raise LogFormatError(str(path),
                             f"cannot read MCAP file ({type(exc).__name__}: {exc})") from exc
    out = {}
    for t in topics:
        if not rows[t]:
            continue
        fields = {k: np.asarray([r[k] for r in rows[t]], dtype=np.float64) for k in rows[t][0]}
        out[t] = {"t_ns": np.asarray(times[t], dtype=np.int64), **fields}
    return out
