"""Estimates as tables: pandas DataFrames of ``jaxest filter``'s outputs, and CSV/Parquet export.

Columns (SI units; the states in LOG_FORMAT.md's order and conventions):

* ``t_ns``: the step's plan ``log_time`` [ns] (int64, absolute); the index ``t`` is the time
  since the first step [s];
* the twelve plane states :data:`PLANE_STATES` (``phi_V`` [rad], ``z_V`` [m], ``y_V`` [m],
  ``dphi_V`` [rad/s], ``dz_V`` [m/s], ``dy_V`` [m/s], then the side plane's ``phi_S``, ``z_S``,
  ``x_S``, ``dphi_S``, ``dz_S``, ``dx_S``) and their variances ``P_<state>`` (the squared
  units);
* the COM in I (eq. 3.42): ``com_x``, ``com_y``, ``com_z`` [m], ``vcom_x``, ``vcom_y``,
  ``vcom_z`` [m/s];
* where the file has them: ``force_x``, ``force_y``, ``force_z`` [N] (``/external_force``),
  ``ground_right``, ``ground_left`` [m] (``/terrain``), ``smoothed_<state>`` and
  ``smoothed_P_<state>`` (``/smoothed``), and the filter's health per step:
  ``log_likelihood``, ``nis``, ``newton_iterations``, ``converged``, ``reset``,
  ``health_flags``, ``nis_window_ratio`` (``/filter_health``).

This module imports numpy, pandas and ``mcap``; never JAX.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from typing import Any

import numpy as np

from jaxest import io

PLANE_STATES: tuple[str, ...] = ("phi_V", "z_V", "y_V", "dphi_V", "dz_V", "dy_V",
                                 "phi_S", "z_S", "x_S", "dphi_S", "dz_S", "dx_S")
"""The twelve plane states in the estimator's order (LOG_FORMAT.md)."""

COM_STATES: tuple[str, ...] = ("com_x", "com_y", "com_z", "vcom_x", "vcom_y", "vcom_z")
"""The COM position and velocity in I (eq. 3.42)."""

_TOPICS = ("/estimate", "/smoothed", "/external_force", "/terrain", "/filter_health")
EXPORT_FORMATS = ("csv", "parquet")


def _columns(topics: Mapping[str, Mapping[str, np.ndarray]]) -> dict[str, np.ndarray]:
    e = topics["/estimate"]
    cols: dict[str, Any] = {"t_ns": np.asarray(e["t_ns"], np.int64)}
    x = np.concatenate([e["x_V"], e["x_S"]], axis=1)
    P = np.concatenate([e["P_V_diag"], e["P_S_diag"]], axis=1)
    for j, name in enumerate(PLANE_STATES):
        cols[name] = x[:, j]
    for j, name in enumerate(PLANE_STATES):
        cols["P_" + name] = P[:, j]
    com = np.concatenate([e["com_position"], e["com_velocity"]], axis=1)
    for j, name in enumerate(COM_STATES):
        cols[name] = com[:, j]
    T = x.shape[0]

    def aligned(topic: str, field: str) -> np.ndarray | None:
        d = topics.get(topic)
        if d is None or field not in d:
            return None
        if d["t_ns"].shape[0] != T or not np.array_equal(d["t_ns"], cols["t_ns"]):
            raise ValueError(f"{topic} is not on the /estimate steps")
        return np.asarray(d[field], np.float64)

    if (f := aligned("/external_force", "force")) is not None:
        for j, a in enumerate("xyz"):
            cols[f"force_{a}"] = f[:, j]
    if (g := aligned("/terrain", "ground")) is not None:
        cols["ground_right"], cols["ground_left"] = g[:, 0], g[:, 1]
    if (sx := aligned("/smoothed", "x_V")) is not None:
        sm = np.concatenate([sx, aligned("/smoothed", "x_S")], axis=1)
        sp = np.concatenate([aligned("/smoothed", "P_V_diag"), aligned("/smoothed", "P_S_diag")],
                            axis=1)
        for j, name in enumerate(PLANE_STATES):
            cols["smoothed_" + name] = sm[:, j]
        for j, name in enumerate(PLANE_STATES):
            cols["smoothed_P_" + name] = sp[:, j]
    for name in ("log_likelihood", "nis", "newton_iterations", "converged", "reset",
                 "health_flags", "nis_window_ratio"):
        if (h := aligned("/filter_health", name)) is not None:
            cols[name] = h.reshape(T)
    return cols


def _frame(cols: dict[str, np.ndarray]):
    import pandas as pd

    t = cols["t_ns"]
    index = pd.Index((t - t[0]) / 1e9 if t.size else t.astype(float), name="t")
    return pd.DataFrame(cols, index=index)


def load_estimate(path: str | os.PathLike):
    """An estimate file of ``jaxest filter`` as a pandas DataFrame (module docstring's
    columns; index ``t`` [s] since the first step). Raises :class:`jaxest.io.LogFormatError`
    for a file without ``/estimate``."""
    topics = io.read_topics(path, _TOPICS)
    if "/estimate" not in topics:
        raise io.LogFormatError(os.fspath(path), "no /estimate messages (is it an output of "
                                "jaxest filter?)", "/estimate")
    try:
        return _frame(_columns(topics))
    except (KeyError, ValueError) as exc:
        raise io.LogFormatError(os.fspath(path), f"unexpected estimate layout ({exc})") from None


def estimate_frame(t_ns: np.ndarray, est: Any, config: Any = None):
    """A :class:`jaxest.pipeline.LogEstimate` (with its log's ``t_ns``) as the DataFrame that
    :func:`load_estimate` gives for the file ``jaxest filter`` writes from it."""
    from jaxest import outputs

    topics = outputs.output_topics(t_ns, est, config)
    return _frame(_columns(topics))


def export(df, path: str | os.PathLike, fmt: str | None = None) -> None:
    """Write ``df`` as CSV or Parquet (``fmt``, default from the suffix), atomically; the
    index ``t`` becomes the first column."""
    p = os.fspath(path)
    fmt = fmt or os.path.splitext(p)[1].lstrip(".")
    if fmt not in EXPORT_FORMATS:
        raise ValueError(f"{p}: export format must be one of {EXPORT_FORMATS}, got {fmt!r}")
    with io.atomic_path(p) as tmp:
        if fmt == "csv":
            df.to_csv(tmp, float_format="%.17g")
        else:
            df.to_parquet(tmp)
