"""What an estimate file holds: the topics of a filtered log (``/estimate`` per
LOG_FORMAT.md, ``/filter_health``, ``/smoothed``, ``/external_force``, ``/terrain``, the
Foxglove frames) and its health metadata, and the functions that write them: the whole
estimate at once (:func:`write_outputs`), or a block of steps at a time as the filter goes
(:func:`open_outputs`, which ``jaxest filter`` uses), the same file either way.

:func:`output_topics` is also what :func:`jaxest.tables.estimate_frame` reads, so a
DataFrame made in memory equals the one :func:`jaxest.tables.load_estimate` reads back.
``est`` is a :class:`jaxest.pipeline.LogEstimate` (any object with its fields).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from jaxest import foxglove, io
from jaxest.biped import estimator as E
from jaxest.core import health as H

LogEstimate = Any  # jaxest.pipeline.LogEstimate (not imported: the pipeline imports this)


def health_text(est: LogEstimate, log: io.Log | None = None) -> str:
    """One line on the log's filter health: ``"ok"`` or ``"DIVERGED: ..."`` with the first
    step (and time, relative to the log's start) of each flag and the number of resets."""
    t = None if log is None else np.asarray(log.t) - float(log.t[0])
    return H.describe(est.health_summary, t, int(np.sum(est.reset)))


def output_topics(t_ns: np.ndarray, est: LogEstimate,
                  config: E.EstimatorConfig | None = None) -> dict[str, dict[str, np.ndarray]]:
    """The topics an output file holds, as ``{topic: {"t_ns": (T,), field: (T, k)}}``:
    ``/estimate`` per LOG_FORMAT.md, ``/filter_health`` (the per-step health flags) and, if
    smoothed, ``/smoothed``; with the estimator's extension states, ``/external_force``
    (``force`` (3,) in I [N]) and ``/terrain`` (``ground`` (2,): the right and left foot's
    ground height in I [m]). ``config``: the estimator that made ``est`` (where its extension
    states are); None: the default estimator's layout for 16 states, the thesis's force
    extension for 14."""
    t_ns = np.asarray(t_ns, np.int64)
    health = {}
    if est.health is not None:
        health = {"health_flags": est.health.astype(np.int64), "nis_window_ratio": est.nis_ratio}
    out = {
        "/estimate": {
            "t_ns": t_ns, "x_V": est.mean[:, :6], "x_S": est.mean[:, 6:12],
            "P_V_diag": est.P_diag[:, :6], "P_S_diag": est.P_diag[:, 6:12],
            "com_position": est.com_position, "com_velocity": est.com_velocity,
        },
        "/filter_health": {
            "t_ns": t_ns, "log_likelihood": est.log_likelihood, "nis": est.nis,
            "newton_iterations": est.iterations.astype(np.float64),
            "converged": est.converged.astype(np.float64),
            "reset": est.reset.astype(np.float64),
            **health,
        },
    }
    if est.smoothed_mean is not None:
        out["/smoothed"] = {
            "t_ns": t_ns, "x_V": est.smoothed_mean[:, :6], "x_S": est.smoothed_mean[:, 6:12],
            "P_V_diag": est.smoothed_P_diag[:, :6], "P_S_diag": est.smoothed_P_diag[:, 6:12],
        }
    n = est.mean.shape[1]
    if config is None:
        config = E.EstimatorConfig() if n == E.EstimatorConfig().n else \
            E.EstimatorConfig.thesis(external_force=n > E.N_BASE)
    if config.n != n:
        raise ValueError(f"the estimate has {n} states, the estimator {config.n}")
    if config.force_index is not None:
        i = config.force_index
        out["/external_force"] = {"t_ns": t_ns, "force": np.stack(
            [est.mean[:, i + 1], est.mean[:, i], np.zeros(est.mean.shape[0])], axis=1)}
    if config.ground_index is not None:
        i = config.ground_index
        out["/terrain"] = {"t_ns": t_ns, "ground": est.mean[:, i:i + 2]}
    return out


class OutputFile(NamedTuple):
    """An output file being written a block of steps at a time (:func:`open_outputs`)."""

    file: io.EstimateFile
    log: io.Log
    config: E.EstimatorConfig | None
    foxglove_hz: float
    yaw: np.ndarray  # (T,) the log's foxglove.world_yaw, computed once for every block

    def add(self, start: int, est: LogEstimate) -> None:
        """The log's steps ``start`` .. ``start + len(est.mean)``: ``est`` holds those steps'
        rows of every field :func:`output_topics` reads (its health fields included, its
        ``health_summary`` not needed), after the steps added before."""
        t_ns = np.asarray(self.log.t_ns, np.int64)[start:start + est.mean.shape[0]]
        topics = output_topics(t_ns, est, self.config)
        e = topics.pop("/estimate")
        extra = {k: {f: v for f, v in d.items() if f != "t_ns"} for k, d in topics.items()}
        self.file.add(
            t_ns, e["x_V"], e["x_S"], e["P_V_diag"], e["P_S_diag"], e["com_position"],
            e["com_velocity"], extra_topics=extra,
            message_topics=foxglove.topics(self.log, e["x_V"], e["x_S"], e["com_position"],
                                           self.foxglove_hz, start=start, yaw=self.yaw))

    def finish(self, summary: H.HealthSummary | None, resets: int,
               metadata: dict | None = None) -> None:
        """The metadata written when the file closes: ``jaxest.estimate`` (the source log,
        plus ``metadata``'s string entries) and ``jaxest.health`` of the whole log's
        ``summary`` and number of ``resets`` (:func:`health_metadata`)."""
        self.file.set_metadata({
            "jaxest.estimate": {"source_log": str(self.log.path), **(metadata or {})},
            **_health_record(summary, resets, self.log)})


@contextlib.contextmanager
def open_outputs(path: str | Path, log: io.Log, config: E.EstimatorConfig | None = None,
                 foxglove_hz: float = foxglove.RATE_HZ) -> Iterator[OutputFile]:
    """:func:`write_outputs` a block of steps at a time, as a filter goes (``jaxest filter``:
    no whole estimate in memory): ``with open_outputs(p, log) as out: out.add(0, rows); ...;
    out.finish(summary, resets)``. The file is byte for byte the one :func:`write_outputs`
    writes of the whole estimate; it appears, complete, when the block ends without an
    exception, and never otherwise."""
    with io.open_estimate(path) as f:
        yield OutputFile(f, log, config, foxglove_hz, foxglove.world_yaw(log.switch,
                                                                          log.switch_yaw))


def write_outputs(
    path: str | Path, log: io.Log, est: LogEstimate, metadata: dict | None = None,
    config: E.EstimatorConfig | None = None, foxglove_hz: float = foxglove.RATE_HZ,
) -> None:
    """Write the topics of :func:`output_topics` atomically, and Foxglove's frames and COM
    pose at ``foxglove_hz`` (:mod:`jaxest.foxglove`; 0: none). Metadata: ``jaxest.estimate``
    (the source log, plus ``metadata``'s string entries) and ``jaxest.health``
    (:func:`health_metadata`). A non-finite estimate is written as null and always comes with
    ``jaxest.health`` status "diverged"."""
    with open_outputs(path, log, config, foxglove_hz) as out:
        out.add(0, est)
        out.finish(est.health_summary, int(np.sum(est.reset)), metadata)


def health_metadata(est: LogEstimate, log: io.Log) -> dict:
    """The ``jaxest.health`` metadata record of an output file: ``status`` ("ok" or
    "diverged"), ``flags`` (the OR of every step's flags, decimal), ``final_flags``,
    ``resets``, ``description`` (:func:`health_text`), and per flag its first step and number
    of steps (``first_nonfinite``, ``steps_nonfinite``, ... ``_not_spd``, ``_nis_high``)."""
    return _health_record(est.health_summary, int(np.sum(est.reset)), log)


def _health_record(s: H.HealthSummary | None, resets: int, log: io.Log) -> dict:
    if s is None:
        return {}
    t = np.asarray(log.t) - float(log.t[0])
    rec = {
        "status": "ok" if int(s.flags) == 0 else "diverged",
        "flags": str(int(s.flags)),
        "final_flags": str(int(s.final_flags)),
        "resets": str(resets),
        "max_nis_window_ratio": repr(float(s.max_nis_ratio)),
        "description": H.describe(s, t, resets),
    }
    for j, name in enumerate(("nonfinite", "not_spd", "nis_high")):
        rec[f"first_{name}"] = str(int(s.first[j]))
        rec[f"steps_{name}"] = str(int(s.count[j]))
    return {"jaxest.health": rec}
