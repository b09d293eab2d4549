"""Aligning the decoded topics to the filter's steps (one step per ``/plan`` message), with
the plausibility checks and the notes on dropouts and plan gaps.

A sensor message belongs to the last ``/plan`` step at or before its ``log_time``
(``np.searchsorted(t_plan, t_sensor, side="right") - 1``). Messages before the first step
are dropped; non-finite samples, and finite ones beyond :data:`SENSOR_LIMITS`, are skipped
before alignment; of several usable samples in one step the latest is kept and the others
are counted as merged. A step without a usable sample holds NaN and its mask is False. The
plan itself must stay within :data:`PLAN_LIMITS` (it is not a sensor: a step cannot be
skipped). Times are integer ns; arrays have the leading axis T (steps) or n (messages).

This module imports numpy only.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, NamedTuple, cast

import numpy as np

from jaxest.logs.decode import _Block
from jaxest.logs.errors import LogFormatError, _short, _where
from jaxest.logs.mcap_scan import _first_time_violation, _Scan

#: Plausibility limits of sensor samples, SI units, per topic and field. For a vector field the
#: limit is the largest plausible absolute value of a component; for ``orientation`` it is the
#: largest plausible deviation of the quaternion's norm from 1. A finite sample beyond a limit
#: (an IMU saturating, a wrench of meganewtons, a zeroed quaternion) is skipped like a
#: non-finite one and counted in :attr:`Log.implausible`. The values sit below the ranges of
#: the common sensors (gyroscopes of +-1000 or +-2000 deg/s = 17.5 or 34.9 rad/s,
#: accelerometers of +-8 or +-16 g = 78 or 157 m/s^2), so that their saturation is caught, and
#: far above what a walking biped's torso and ankles see (LOLA, 61 kg: below 3 rad/s, 2 g,
#: 1.5 kN and 300 N m). ``read_log(limits=...)`` replaces them ({} turns the check off).
SENSOR_LIMITS: dict[str, dict[str, float]] = {
    "/imu": {"orientation": 0.1, "angular_velocity": 15.0, "linear_acceleration": 60.0},
    "/ft/right": {"force": 2.0e4, "torque": 2.0e3},
    "/ft/left": {"force": 2.0e4, "torque": 2.0e3},
}
#: Plausibility limits of ``/plan`` values: the largest absolute value of any component, SI
#: units (positions in the stance-foot frame T [m], velocities [m/s], accelerations [m/s^2],
#: angles [rad], rates [rad/s], angular accelerations [rad/s^2]). They are two orders of
#: magnitude above anything a walking biped plans (the sample logs stay below 0.9 m, 2.4 m/s,
#: 1.7 m/s^2, 0.01 rad), so only corrupt values or wrong units (mm for m) exceed them. The
#: plan is not a sensor, so a step cannot be skipped: a log that exceeds them is refused.
PLAN_LIMITS: dict[str, float] = {
    "com_position": 100.0, "com_velocity": 100.0, "com_acceleration": 1000.0,
    "right_foot_position": 100.0, "right_foot_velocity": 100.0,
    "left_foot_position": 100.0, "left_foot_velocity": 100.0,
    "torso_tilt": 10.0, "torso_tilt_rate": 100.0, "torso_tilt_acceleration": 1.0e4,
    "foot_tilt_correction": 10.0, "foot_tilt_correction_rate": 100.0,
    "foot_height_correction": 10.0, "switch_shift": 100.0,
}
#: [s] A gap longer than this between usable samples of a sensor topic is a dropout, and a gap
#: between ``/plan`` messages longer than ``PLAN_GAP_FACTOR`` times the median step is a plan
#: gap; both are reported in :attr:`Log.warnings`. (The filter pipeline also stops re-using a
#: held IMU sample once it is older than this, see :func:`jaxest.pipeline.steps_from_log`.)
DROPOUT_S = 0.1
PLAN_GAP_FACTOR = 10.0


def _topic_blocks(scan: _Scan, topic: str) -> _Block:
    """Concatenate (and release from ``scan``) the blocks of every channel on ``topic``;
    several channels on one topic are merged in time (stable). The topic must have messages."""
    cids = [c for c, ch in scan.channels.items() if ch.topic == topic]
    parts = [b for c in cids for b in scan.blocks.pop(c, [])]
    cat = _cat_blocks(parts)
    del parts
    if len(cids) > 1:
        order = np.argsort(cat.t_ns, kind="stable")
        cat = _Block(
            cat.t_ns[order],
            {k: v[order] for k, v in cat.cols.items()},
            cat.valid[order],
            *(None if a is None else a[order] for a in (cat.switch, cat.shift, cat.yaw)),
        )
    return cat


def _cat_blocks(parts: list[_Block]) -> _Block:
    """Concatenate blocks along the message axis, releasing each field of the parts as soon as
    it is copied (peak memory: the parts plus one field)."""
    if len(parts) == 1:
        return parts[0]

    def cat(xs: list) -> np.ndarray | None:
        return None if xs[0] is None else np.concatenate(xs)

    cols = {k: np.concatenate([p.cols.pop(k) for p in parts]) for k in list(parts[0].cols)}
    return _Block(
        cast(np.ndarray, cat([p.t_ns for p in parts])),  # t_ns and valid are never None
        cols,
        cast(np.ndarray, cat([p.valid for p in parts])),
        cat([p.switch for p in parts]),
        cat([p.shift for p in parts]),
        cat([p.yaw for p in parts]),
    )


class _Aligned(NamedTuple):
    cols: dict[str, np.ndarray]  # field -> (T, ...) with NaN where mask is False
    mask: np.ndarray  # (T,) bool
    dropped: int  # samples before the first plan step
    skipped: int  # non-finite samples (at or after the first step)
    merged: int  # finite samples superseded by a later one in the same step


def _align(t_plan: np.ndarray, block: _Block) -> _Aligned:
    """Put each sample on the last plan step at or before it; keep the latest finite one."""
    T = t_plan.shape[0]
    idx = np.searchsorted(t_plan, block.t_ns, side="right") - 1
    keep = idx >= 0
    use = keep & block.valid
    iu = idx[use]
    last = np.ones(iu.shape[0], dtype=bool)
    last[:-1] = iu[1:] != iu[:-1]  # t sorted -> iu non-decreasing: last of each run
    steps = iu[last]
    mask = np.zeros(T, dtype=bool)
    mask[steps] = True
    cols = {}
    for name, v in block.cols.items():
        out = np.full((T,) + v.shape[1:], np.nan)
        out[steps] = v[use][last]
        cols[name] = out
    return _Aligned(
        cols,
        mask,
        int((~keep).sum()),
        int((keep & ~block.valid).sum()),
        int(iu.shape[0] - steps.shape[0]),
    )


def _beyond_limits(block: _Block, limits: Mapping[str, float]) -> tuple[np.ndarray, str | None]:
    """(n,) bool: finite samples beyond the plausibility ``limits`` (see
    :data:`SENSOR_LIMITS`), and a description of the first one (time, field, value)."""
    n = block.t_ns.shape[0]
    bad = np.zeros(n, dtype=bool)
    first: tuple[int, str, Any] | None = None
    for name, limit in limits.items():
        v = block.cols.get(name)
        if v is None:
            continue
        with np.errstate(invalid="ignore", over="ignore"):
            if name == "orientation":
                x = np.linalg.norm(v, axis=-1)
                b = np.abs(x - 1.0) > limit
            else:
                x = np.max(np.abs(v), axis=-1) if v.ndim > 1 else np.abs(v)
                b = x > limit
        b &= block.valid
        if b.any():
            i = int(np.argmax(b))
            if first is None or i < first[0]:
                what = "norm" if name == "orientation" else "value"
                first = (i, name, f"{what} {_short(v[i].tolist())}")
            bad |= b
    if first is None:
        return bad, None
    i, name, value = first
    return bad, f"{_where(int(block.t_ns[i]))}, field {name!r}: {value}"


def _dropout_warnings(topic: str, usable_ns: np.ndarray, t_plan: np.ndarray) -> list[str]:
    """Gaps longer than :data:`DROPOUT_S` without a usable sample within the plan's time
    span (the start and the end of the log count too)."""
    if usable_ns.size == 0:
        return [f"{topic}: no usable sample in the whole log"]
    edges = np.concatenate([[t_plan[0]], usable_ns, [t_plan[-1]]])
    edges = np.clip(edges, t_plan[0], t_plan[-1])
    gaps = np.diff(edges)
    long = np.flatnonzero(gaps > DROPOUT_S * 1e9)
    if long.size == 0:
        return []
    j = int(long[np.argmax(gaps[long])])
    return [
        f"{topic}: {long.size} dropout(s) longer than {DROPOUT_S:g} s without a usable sample; "
        f"the longest {gaps[j] / 1e9:.3f} s from {_where(int(edges[j]))}"
    ]


def _plan_gap_warnings(t_ns: np.ndarray) -> list[str]:
    """/plan intervals longer than :data:`PLAN_GAP_FACTOR` times the median step."""
    d = np.diff(t_ns)
    med = float(np.median(d))
    long = np.flatnonzero(d > PLAN_GAP_FACTOR * med)
    if long.size == 0:
        return []
    j = int(long[np.argmax(d[long])])
    return [
        f"/plan: {long.size} gap(s) longer than {PLAN_GAP_FACTOR:g} x the median step "
        f"({med / 1e9:.6f} s); the longest {d[j] / 1e9:.3f} s before step {j + 1} at "
        f"{_where(int(t_ns[j + 1]))} (the filter predicts across it in one step)"
    ]

def _plan_block(path: str, scan: _Scan) -> _Block:
    """The ``/plan`` messages of every channel as one block, in time order; two channels
    with a message at the same log_time are refused (one step per time)."""
    plan = _topic_blocks(scan, "/plan")
    if sum(1 for ch in scan.channels.values() if ch.topic == "/plan") > 1:
        dup = _first_time_violation(plan.t_ns, None)
        if dup is not None:
            raise LogFormatError(
                path,
                "log_time duplicated across /plan channels",
                "/plan",
                dup,
                int(plan.t_ns[dup]),
                "log_time",
            )
    return plan


def _step_dt(t_ns: np.ndarray) -> np.ndarray:
    """(T,) s: ``dt[k] = t[k] - t[k-1]``; ``dt[0] = dt[1]`` (0.0 when T == 1)."""
    T = t_ns.shape[0]
    dt = np.empty(T)
    if T > 1:
        dt[1:] = np.diff(t_ns) / 1e9
        dt[0] = dt[1]
    else:
        dt[0] = 0.0
    return dt


def _check_plan_limits(path: str, plan: Mapping[str, np.ndarray], t_ns: np.ndarray) -> None:
    """Refuse the first plan value beyond :data:`PLAN_LIMITS` (``plan``: the Log's plan
    arrays, ``switch_shift`` included)."""
    for name, limit in PLAN_LIMITS.items():
        v = plan[name]
        over = (np.max(np.abs(v), axis=-1) if v.ndim > 1 else np.abs(v)) > limit
        if over.any():
            i = int(np.argmax(over))
            raise LogFormatError(
                path,
                f"implausible value {_short(v[i].tolist())}: beyond the limit |x| <= {limit:g} "
                "(SI units, PLAN_LIMITS)",
                "/plan",
                i,
                int(t_ns[i]),
                "stance_switch.shift" if name == "switch_shift" else name,
            )


class _Sensor(NamedTuple):
    """A sensor topic aligned to the steps, with its counts and notes (internal)."""

    aligned: _Aligned
    skipped: int  # non-finite samples skipped (the implausible ones not counted)
    implausible: int  # finite samples beyond the limits, skipped
    warnings: list[str]


def _align_sensor(
    path: str,
    scan: _Scan,
    topic: str,
    t_ns: np.ndarray,
    limits: Mapping[str, Mapping[str, float]],
    required: bool,
) -> _Sensor:
    """Take ``topic``'s blocks from ``scan``, skip the implausible samples (``limits``, see
    :data:`SENSOR_LIMITS`) and align the rest to the steps ``t_ns``; a ``required`` topic
    must keep at least one usable sample."""
    block = _topic_blocks(scan, topic)
    warnings = []
    bad, first_bad = _beyond_limits(block, limits.get(topic, {}))
    n_bad = int((bad & (block.t_ns >= t_ns[0])).sum())
    if n_bad:
        block = block._replace(valid=block.valid & ~bad)
        warnings.append(
            f"{topic}: {n_bad} implausible samples skipped (beyond the limits "
            f"{dict(limits[topic])}; the first at {first_bad})"
        )
    al = _align(t_ns, block)
    skipped = al.skipped - n_bad
    if al.dropped:
        warnings.append(f"{topic}: {al.dropped} messages before the first /plan step dropped")
    if skipped:
        warnings.append(f"{topic}: {skipped} non-finite samples skipped")
    if al.merged:
        warnings.append(
            f"{topic}: {al.merged} samples merged (several in one plan step: the latest kept)"
        )
    usable = block.t_ns[block.valid & (block.t_ns >= t_ns[0])]
    del block
    if usable.size == 0 and required:
        raise LogFormatError(
            path,
            "required topic has no usable sample: every message is non-finite, implausible "
            "(SENSOR_LIMITS) or before the first /plan step",
            topic,
        )
    if topic != "/truth":
        warnings.extend(_dropout_warnings(topic, usable, t_ns))
    return _Sensor(al, skipped, n_bad, warnings)
