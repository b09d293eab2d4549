"""Foxglove-native outputs: the estimate as frames and a pose that Foxglove's 3-D panel draws.

``jaxest filter`` writes, beside ``/estimate``, at :data:`RATE_HZ` (every k-th step):

* ``/foxglove/tf`` (``foxglove.FrameTransforms``): the frames ``world`` -> ``I`` -> ``T`` ->
  ``imu``, ``right_foot``, ``left_foot``;
* ``/foxglove/com`` (``foxglove.PoseInFrame``): the COM (eq. 3.42) and the upper body's
  orientation, in ``world``.

The frames (LOG_FORMAT.md, "Frames"):

* ``world``: the inertial frame I of the first step. At every stance switch I turns about
  its own origin by the switch's ``yaw`` (so that it stays aligned with the new T), and
  everything the estimate gives in I turns with it; accumulating the yaws gives I's
  orientation in ``world``, so that a curve stays a curve in the 3-D view;
* ``T`` in ``I``: the estimated offsets, origin ``(x_S, y_V, (z_V + z_S) / 2)`` (it moves
  to the new stance foot at a switch, by the switch's shift), tilted by the two planes'
  inclinations (:func:`jaxest.rotations.tilt`);
* ``imu`` in ``T``: at the planned COM ``r_COM``, turned by the planned ``torso_yaw`` and
  tilted by the planned torso inclinations ``(beta_V, beta_S)``;
* ``right_foot``, ``left_foot`` in ``T``: the node points E and F, tilted by the force
  controller's corrections ``(alpha_rV, alpha_rS)``, ``(alpha_lV, alpha_lS)``.

The schemas written are jaxest's own jsonschema descriptions of Foxglove's message layouts
(``{"sec", "nsec"}`` timestamps, ``{"x", "y", "z"}`` vectors, ``{"x", "y", "z", "w"}``
quaternions); ``tests/io/test_foxglove.py`` checks the messages against Foxglove's published
schemas (``@foxglove/schemas``) and reads the file with ``@mcap/core`` where Node.js is
installed.

This module imports numpy only.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from typing import Any, NamedTuple

import numpy as np

from jaxest import rotations

RATE_HZ = 50.0
"""Rate of the Foxglove topics [Hz] (a 3-D view needs no more; 0 turns them off)."""

FRAMES = ("world", "I", "T", "imu", "right_foot", "left_foot")


class Topic(NamedTuple):
    """A topic of ready-made JSON messages (see :func:`jaxest.io.write_estimate`)."""

    schema: str
    schema_data: bytes
    t_ns: np.ndarray  # (n,) int64
    messages: Iterator[dict]


def _time(t: int) -> dict:
    return {"sec": t // 1_000_000_000, "nsec": t % 1_000_000_000}


def _vec(v: Any) -> dict:
    return {"x": v[0], "y": v[1], "z": v[2]}


def _quat(q: Any) -> dict:
    return {"x": q[0], "y": q[1], "z": q[2], "w": q[3]}


def world_yaw(switch: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """I's yaw in ``world`` at every step [rad] (T,): the stance switches' yaws accumulated
    (``switch`` (T,) bool, ``yaw`` (T,) rad). I turns about its own origin, so its origin is
    ``world``'s."""
    return np.cumsum(np.where(np.asarray(switch, bool), np.asarray(yaw, np.float64), 0.0))


class Poses(NamedTuple):
    """Every frame's pose in its parent, and the COM pose in ``world`` (leading axis T)."""

    world_I: tuple[np.ndarray, np.ndarray]  # (T, 3) m, (T, 4) quaternion
    I_T: tuple[np.ndarray, np.ndarray]
    T_imu: tuple[np.ndarray, np.ndarray]
    T_right: tuple[np.ndarray, np.ndarray]
    T_left: tuple[np.ndarray, np.ndarray]
    com: tuple[np.ndarray, np.ndarray]  # the COM and the IMU frame's orientation, in world


def poses(log: Any, x_V: np.ndarray, x_S: np.ndarray, com_position: np.ndarray,
          rows: np.ndarray | None = None, start: int = 0,
          yaw: np.ndarray | None = None) -> Poses:
    """The frames of the module docstring from a :class:`jaxest.io.Log`'s plan and the
    estimate (``x_V``, ``x_S`` (T, 6), ``com_position`` (T, 3) in I); with ``rows`` (n,)
    int, at those steps only (leading axis n). ``start``: the estimate's arrays hold the
    steps from ``start`` on (``rows`` are the log's steps). ``yaw``: the log's
    :func:`world_yaw`, if already computed (a writer that goes a block at a time)."""
    def at(a: Any, shift: int = 0) -> np.ndarray:
        a = np.asarray(a, np.float64)
        return a if rows is None else a[rows - shift]

    if yaw is None:
        yaw = world_yaw(log.switch, log.switch_yaw)
    q_wI = rotations.about(2, at(yaw))
    x_V, x_S = at(x_V, start), at(x_S, start)
    p_wI = np.zeros((q_wI.shape[0], 3))
    p_IT = np.stack([x_S[:, 2], x_V[:, 2], 0.5 * (x_V[:, 1] + x_S[:, 1])], axis=1)
    q_IT = rotations.tilt(x_V[:, 0], x_S[:, 0])
    beta = at(log.torso_tilt)
    q_Timu = rotations.multiply(rotations.about(2, at(log.torso_yaw)),
                                rotations.tilt(beta[:, 0], beta[:, 1]))
    alpha = at(log.foot_tilt_correction)
    right = (at(log.right_foot_position), rotations.tilt(alpha[:, 0], alpha[:, 2]))
    left = (at(log.left_foot_position), rotations.tilt(alpha[:, 1], alpha[:, 3]))
    com = (p_wI + rotations.rotate(q_wI, at(com_position, start)),
           rotations.multiply(q_wI, rotations.multiply(q_IT, q_Timu)))
    return Poses((p_wI, q_wI), (p_IT, q_IT), (at(log.com_position), q_Timu), right, left, com)


def _every(t_ns: np.ndarray, rate_hz: float, start: int = 0, stop: int | None = None
           ) -> np.ndarray:
    """Indices of the steps kept at about ``rate_hz`` (the first step always), those from
    ``start`` to ``stop`` only (the same steps whatever the span)."""
    stop = t_ns.shape[0] if stop is None else stop
    if rate_hz <= 0 or stop <= start:
        return np.zeros(0, np.int64)
    lo = max(start - 1, 0)
    slot = (t_ns[lo:stop] - t_ns[0]) // int(round(1e9 / rate_hz))
    new = np.r_[True, np.diff(slot) > 0] if lo == start else np.diff(slot) > 0
    return start + np.flatnonzero(new)


def _schema(title: str, properties: dict) -> bytes:
    return json.dumps({"title": title, "type": "object", "properties": properties,
                       "required": list(properties)}).encode()


_NUM = {"type": "number"}
_TIME = {"type": "object", "properties": {"sec": {"type": "integer", "minimum": 0},
                                          "nsec": {"type": "integer", "minimum": 0,
                                                   "maximum": 999_999_999}},
         "required": ["sec", "nsec"]}
_VEC = {"type": "object", "properties": {k: _NUM for k in "xyz"}, "required": list("xyz")}
_QUAT = {"type": "object", "properties": {k: _NUM for k in "xyzw"}, "required": list("xyzw")}
_TRANSFORM = {"type": "object", "properties": {
    "timestamp": _TIME, "parent_frame_id": {"type": "string"},
    "child_frame_id": {"type": "string"}, "translation": _VEC, "rotation": _QUAT},
    "required": ["timestamp", "parent_frame_id", "child_frame_id", "translation", "rotation"]}
FRAME_TRANSFORMS_SCHEMA = _schema("foxglove.FrameTransforms",
                                  {"transforms": {"type": "array", "items": _TRANSFORM}})
POSE_IN_FRAME_SCHEMA = _schema("foxglove.PoseInFrame", {
    "timestamp": _TIME, "frame_id": {"type": "string"},
    "pose": {"type": "object", "properties": {"position": _VEC, "orientation": _QUAT},
             "required": ["position", "orientation"]}})


def topics(log: Any, x_V: np.ndarray, x_S: np.ndarray, com_position: np.ndarray,
           rate_hz: float = RATE_HZ, start: int = 0, yaw: np.ndarray | None = None
           ) -> dict[str, Topic]:
    """``{"/foxglove/tf": ..., "/foxglove/com": ...}`` for :func:`jaxest.io.write_estimate`
    (empty with ``rate_hz`` 0). Non-finite estimates (a diverged filter) are written as they
    are (null): Foxglove then shows nothing for that step. ``start``: the estimate's arrays
    hold the log's steps ``start`` .. ``start + len(x_V)`` (a block of a filter that writes
    as it goes), and the topics that block's messages: the same as of the whole log.
    ``yaw``: the log's :func:`world_yaw`, if already computed (:func:`poses`)."""
    t_ns = np.asarray(log.t_ns, np.int64)
    idx = _every(t_ns, rate_hz, start, start + np.shape(x_V)[0])
    if idx.size == 0:
        return {}
    P = poses(log, x_V, x_S, com_position, rows=idx, start=start, yaw=yaw)  # the kept steps
    links = (("world", "I", P.world_I), ("I", "T", P.I_T), ("T", "imu", P.T_imu),
             ("T", "right_foot", P.T_right), ("T", "left_foot", P.T_left))
    times = t_ns[idx]

    def blocks(arrays: list[np.ndarray]) -> Iterator[tuple]:
        """(t, *rows) as Python values, converted 1024 messages at a time (bounded memory)."""
        for s in range(0, times.shape[0], 1024):
            yield from zip(times[s:s + 1024].tolist(), *(a[s:s + 1024].tolist() for a in arrays))

    def tf() -> Iterator[dict]:
        for t, *pq in blocks([a for _parent, _child, p_q in links for a in p_q]):
            stamp = _time(t)
            yield {"transforms": [
                {"timestamp": stamp, "parent_frame_id": parent, "child_frame_id": child,
                 "translation": _vec(pq[2 * j]), "rotation": _quat(pq[2 * j + 1])}
                for j, (parent, child, _p_q) in enumerate(links)]}

    def com() -> Iterator[dict]:
        for t, p, q in blocks(list(P.com)):
            yield {"timestamp": _time(t), "frame_id": "world",
                   "pose": {"position": _vec(p), "orientation": _quat(q)}}

    return {"/foxglove/tf": Topic("foxglove.FrameTransforms", FRAME_TRANSFORMS_SCHEMA,
                                  t_ns[idx], tf()),
            "/foxglove/com": Topic("foxglove.PoseInFrame", POSE_IN_FRAME_SCHEMA, t_ns[idx],
                                   com())}
