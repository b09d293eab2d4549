"""Estimates against the truth of a synthetic log, every state beside a trivial reference.

What :func:`compare` reports, per log, for each of the twelve plane states (LOG_FORMAT.md:
``phi_V, z_V, y_V, dphi_V, dz_V, dy_V`` and ``phi_S, z_S, x_S, dphi_S, dz_S, dx_S``) and the
COM position and velocity in I (``com_x .. com_z``, ``vcom_x .. vcom_z``, eq. 3.42):

* ``rmse`` and ``peak`` (largest absolute error) of the estimate;
* ``reference_rmse`` of the honest baseline that needs no filter (:data:`REFERENCES`):
  the raw IMU for the inclinations and their rates (eq. E.1-E.4, no notch), zero for the
  height, the vertical and the horizontal velocity (T sits at the stance foot: it stays on
  the floor and does not move unless the foot slips), the plan's own odometry (the
  stance-switch shifts, eq. 3.38) for the horizontal position, and for the COM the plan's
  trajectory placed with that reference state;
* ``truth_rms``: the RMS of the true value itself (an error below it beats reporting 0);
* for the rates, ``lag``: the delay [s] of the estimate behind the truth (cross-correlation
  peak, :func:`phase_lag`), and ``reference_lag`` of the raw gyro.

Everything is plain numpy on a log's arrays; :func:`compare` is what ``jaxest evaluate``,
the demo, ``studies.tuning_study`` and ``benchmarks/bench_robustness.py`` report.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import numpy as np

from jaxest import cache, io
from jaxest.biped import estimator as E
from jaxest.core.data import map_rows_host

PLANE_STATES: tuple[str, ...] = ("phi_V", "z_V", "y_V", "dphi_V", "dz_V", "dy_V",
                                 "phi_S", "z_S", "x_S", "dphi_S", "dz_S", "dx_S")
"""The twelve plane states in the estimator's order (LOG_FORMAT.md)."""

COM_STATES: tuple[str, ...] = ("com_x", "com_y", "com_z", "vcom_x", "vcom_y", "vcom_z")
"""The COM position and velocity in I (eq. 3.42)."""

STATES: tuple[str, ...] = PLANE_STATES + COM_STATES

UNITS: dict[str, str] = {
    **{s: u for p in "VS" for s, u in ((f"phi_{p}", "rad"), (f"dphi_{p}", "rad/s"),
                                       (f"z_{p}", "m"), (f"dz_{p}", "m/s"))},
    "y_V": "m", "dy_V": "m/s", "x_S": "m", "dx_S": "m/s",
    **{s: "m" for s in COM_STATES[:3]}, **{s: "m/s" for s in COM_STATES[3:]},
}

REFERENCES: dict[str, str] = {
    **{f"phi_{p}": "raw IMU" for p in "VS"}, **{f"dphi_{p}": "raw gyro" for p in "VS"},
    **{f"z_{p}": "zero" for p in "VS"}, **{f"dz_{p}": "zero" for p in "VS"},
    "y_V": "plan odometry", "x_S": "plan odometry", "dy_V": "zero", "dx_S": "zero",
    **{s: "plan" for s in COM_STATES},
}
"""The trivial reference each state is shown beside (see the module docstring)."""


class Reference(NamedTuple):
    """The reference estimate of a log: ``x`` (T, 12) plane states, ``com`` (T, 3) and
    ``vcom`` (T, 3) in I."""

    x: np.ndarray
    com: np.ndarray
    vcom: np.ndarray


def phase_lag(estimate: np.ndarray, reference: np.ndarray, dt: float,
              max_lag: float = 0.2) -> float:
    """Delay [s] of ``estimate`` behind ``reference``: the lag in [0, max_lag] that maximises
    their cross-correlation (both demeaned). Positive = the estimate lags."""
    a = np.asarray(estimate, float) - np.nanmean(estimate)
    b = np.asarray(reference, float) - np.nanmean(reference)
    ok = np.isfinite(a) & np.isfinite(b)
    a, b = np.where(ok, a, 0.0), np.where(ok, b, 0.0)
    lags = np.arange(0, int(max_lag / dt) + 1)
    corr = [np.dot(a[k:], b[: len(b) - k]) for k in lags]
    return float(lags[int(np.argmax(corr))] * dt)


def plan_odometry(log: io.Log) -> np.ndarray:
    """(T, 2) horizontal position of T in I, (x_S, y_V), from the plan alone: zero at the
    start, then moved by every stance switch's shift and turned by its yaw (eq. 3.38)."""
    shift = np.asarray(log.switch_shift, float)
    yaw = np.asarray(log.switch_yaw, float)
    pos = np.zeros(2)
    out = np.empty((shift.shape[0], 2))
    for k in range(shift.shape[0]):
        if log.switch[k]:
            c, s = np.cos(yaw[k]), np.sin(yaw[k])
            p = pos + shift[k]
            pos = np.array([c * p[0] + s * p[1], -s * p[0] + c * p[1]])
        out[k] = pos
    return out


_REFERENCE_CONFIG = dataclasses.replace(E.EstimatorConfig(), imu_notch=None)
"""The raw IMU's inclinations and rates (no notch) as the default estimator's inputs: the
same compiled input program (:class:`~jaxest.biped.steps.StepsLayout`), so that a
``jaxest filter`` of a log with truth compiles it once."""


def _raw_steps(log: io.Log):
    return E.prepare_steps(log.plan(), log.imu(), log.imu_mask, log.t, log.dt,
                           _REFERENCE_CONFIG, g=float(log.robot.get("g", 9.81)))


def raw_imu(log: io.Log) -> tuple[np.ndarray, np.ndarray]:
    """The raw IMU's inclinations and their rates (no notch, the sample held at every step),
    each (T, 2) for the planes V, S [rad, rad/s]: the thesis configuration's inputs, from the
    default estimator's input program."""
    steps = _raw_steps(log)
    return np.asarray(steps.u.imu.phi), np.asarray(steps.u.imu.dphi)


def reference(log: io.Log) -> Reference:
    """The trivial reference of a log (see the module docstring)."""
    steps = _raw_steps(log)
    phi, dphi = np.asarray(steps.u.imu.phi), np.asarray(steps.u.imu.dphi)
    T = int(np.asarray(log.t).shape[0])
    odo = plan_odometry(log)
    x = np.zeros((T, 12))
    x[:, 0], x[:, 3] = phi[:, 0], dphi[:, 0]
    x[:, 6], x[:, 9] = phi[:, 1], dphi[:, 1]
    x[:, 8], x[:, 2] = odo[:, 0], odo[:, 1]
    com, vcom = _com_of_states(x, steps.u, 0.5)
    return Reference(x, com, vcom)


_BLOCK = 1024  # _com_of_states runs on lengths rounded up to whole blocks: one program


def _com_of_states(x: np.ndarray, u, gamma: float) -> tuple[np.ndarray, np.ndarray]:
    """The COM position and velocity (T, 3) in I of states x (T, 12) under inputs u (T, ...),
    computed over the length rounded up to a whole block (the last row repeated), so that
    logs of every length share a compiled program (it was one per length, 0.1-0.15 s each)."""
    return map_rows_host(lambda xu: _com_block(xu[0], xu[1], gamma),
                         lambda s, e: jax.tree_util.tree_map(lambda a: a[s:e], (x, u)),
                         x.shape[0], multiple=_BLOCK)


def _com_block(x: np.ndarray, u, gamma: float) -> tuple:
    """One block of :func:`_com_of_states`: the program stored on disk where the cache is on
    (:func:`jaxest.cache.stored_program`: a later process neither traces nor lowers it, about
    0.5 s of a warm ``jaxest filter`` of a log with truth), else the jitted one."""
    args = (x, u, np.float64(gamma))
    stored = cache.stored_program(_com_program, args, key="evaluation.com_of_states")
    return (stored or _com_program)(*args)


@jax.jit
def _com_program(x, u, gamma):
    return jax.vmap(lambda xx, uu: E.com_estimate(xx, uu, gamma))(x, u)


def compare(log: io.Log, mean: np.ndarray, com: np.ndarray, vcom: np.ndarray,
            ref: Reference | None = None) -> dict[str, dict[str, float | str]] | None:
    """Per state of :data:`STATES`: ``rmse``, ``peak``, ``reference_rmse``, ``reference``
    (its kind), ``truth_rms``, ``unit``, and for the rates ``lag``/``reference_lag`` [s];
    over the steps with truth. None for a log without ``/truth``.

    mean: (T, >= 12) estimated states; com, vcom: (T, 3) the estimated COM in I.
    """
    if log.truth is None:
        return None
    ok = np.asarray(log.truth.mask, bool)
    truth = np.concatenate([np.asarray(log.truth.x_V), np.asarray(log.truth.x_S),
                            np.asarray(log.truth.com_position),
                            np.asarray(log.truth.com_velocity)], axis=1)
    ref = reference(log) if ref is None else ref
    est = np.concatenate([np.asarray(mean)[:, :12], np.asarray(com), np.asarray(vcom)], axis=1)
    base = np.concatenate([ref.x, ref.com, ref.vcom], axis=1)
    dt = float(np.median(np.asarray(log.dt))) if len(log.dt) else 0.002
    out: dict[str, dict[str, float | str]] = {}
    for j, name in enumerate(STATES):
        e = (est[:, j] - truth[:, j])[ok]
        r = (base[:, j] - truth[:, j])[ok]
        row: dict[str, float | str] = {
            "rmse": _rms(e), "peak": float(np.max(np.abs(e))) if e.size else float("nan"),
            "reference_rmse": _rms(r), "reference": REFERENCES[name],
            "truth_rms": _rms(truth[ok, j]), "unit": UNITS[name]}
        if name.startswith("dphi"):
            row["lag"] = phase_lag(est[ok, j], truth[ok, j], dt)
            row["reference_lag"] = phase_lag(base[ok, j], truth[ok, j], dt)
        out[name] = row
    return out


def _rms(a: np.ndarray) -> float:
    a = np.asarray(a, float)
    return float(np.sqrt(np.mean(a**2))) if a.size else float("nan")


def markdown_table(header: list[str], rows: list[list], fmt: str = "{:.3g}") -> str:
    """A Markdown table of ``rows`` under ``header``; floats are formatted with ``fmt``, the
    rest with ``str`` (the notebooks' tables)."""
    cell = lambda v: fmt.format(v) if isinstance(v, (float, np.floating)) else str(v)  # noqa: E731
    lines = ["| " + " | ".join(header) + " |", "|" + " --- |" * len(header)]
    lines += ["| " + " | ".join(cell(v) for v in row) + " |" for row in rows]
    return "\n".join(lines)


def markdown(results: dict[str, dict[str, dict]], states: tuple[str, ...] = STATES) -> str:
    """A Markdown table of :func:`compare` results: one row per log and state with the
    estimate's RMSE and peak, the reference's RMSE and kind, their ratio and the truth's
    RMS; ``results`` maps a log's name to its comparison."""
    lines = ["| log | state | unit | RMSE | peak | reference | reference RMSE | RMSE / reference "
             "| true RMS |", "| --- | --- | --- | ---: | ---: | --- | ---: | ---: | ---: |"]
    for name, res in results.items():
        for s in states:
            r = res[s]
            ratio = r["rmse"] / r["reference_rmse"] if r["reference_rmse"] > 0 else float("nan")
            lines.append(f"| {name} | {s} | {r['unit']} | {r['rmse']:.3g} | {r['peak']:.3g} | "
                         f"{r['reference']} | {r['reference_rmse']:.3g} | {ratio:.3g} | "
                         f"{r['truth_rms']:.3g} |")
    return "\n".join(lines)
