"""The thesis's figure types for one estimate file (``jaxest plot``).

Panels: estimated versus measured inclination (fig. 4.4), estimated versus measured rate with
the phase lag of the estimate (fig. 4.5), trace(P) per plane (fig. 4.1/4.2, eq. 4.1), COM height
(fig. 4.6) and horizontal COM (fig. 4.7); truth is drawn where the log has it.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from jaxest.evaluation import phase_lag  # noqa: F401  (also plots.phase_lag; its home)

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from jaxest import io


def plot_estimate_figure(estimate: str | Path, log: str | Path | io.Log | None = None,
                         axes=None) -> Figure:
    """The figure of ``jaxest plot`` for an estimate file, as a :class:`matplotlib.figure.
    Figure` (made without pyplot: matplotlib's backend is left as it is, and the figure is
    not registered with pyplot, so nothing needs closing). ``log``: the input log (its path,
    or the :class:`jaxest.io.Log`), which adds the measured IMU signals, the phase lags and
    the truth. ``axes``: 3 x 2 axes to draw into (e.g. ``plt.subplots(3, 2)[1]``), whose
    figure is returned; the figure's title and layout are then left to the caller.
    ``fig.jaxest_lags`` holds the phase lags of the rate estimates ({'V': s, 'S': s}, or {}
    without a log)."""
    fig, _lags = _draw(estimate, log, axes)
    return fig


def plot_estimate(est_path: str | Path, out: str | Path,
                  log_path: str | Path | None = None) -> dict:
    """Draw the figure (:func:`plot_estimate_figure`) and write it to ``out`` (PNG, written
    whole: a temporary file renamed into place); returns the phase lags it printed
    ({'V': s, 'S': s} or {}). matplotlib's backend is left as it is."""
    fig, lags = _draw(est_path, log_path, None)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp.png")
    try:
        fig.savefig(tmp, dpi=100)
        tmp.replace(out)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return lags


def _draw(est_path, log, axes):
    """(figure, phase lags) of :func:`plot_estimate_figure`."""
    from matplotlib.figure import Figure

    from jaxest import evaluation, io, pipeline

    topics = pipeline.read_topics(est_path, ["/estimate", "/smoothed"])
    if "/estimate" not in topics:
        raise io.LogFormatError(str(est_path), "required topic is missing", topic="/estimate")
    est = topics["/estimate"]
    t = (est["t_ns"] - est["t_ns"][0]) * 1e-9
    if log is not None and not isinstance(log, io.Log):
        log = io.read_log(log)
    meas = None
    if log is not None:
        meas = evaluation.raw_imu(log)
    truth = log.truth if log is not None else None
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.002

    own = axes is None
    if own:
        fig = Figure(figsize=(13, 10))
        ax = fig.subplots(3, 2, sharex=True)
    else:
        ax = np.asarray(axes, dtype=object).reshape(3, 2)
        fig = ax[0, 0].figure
    lags = {}
    for col, (plane, xs) in enumerate((("V", "x_V"), ("S", "x_S"))):
        x = est[xs]
        a = ax[0, col]
        if meas is not None:
            a.plot(t, meas[0][:, col], color="0.6", lw=0.8, label=f"phi_{plane}IMS (measured)")
        if truth is not None:
            a.plot(t, getattr(truth, xs)[:, 0], "k", lw=1.0, label="truth")
        a.plot(t, x[:, 0], "C0", lw=1.0, label=f"phi_{plane} estimate")
        a.set_ylabel(f"phi_{plane} [rad]")
        a.legend(fontsize=7)
        a = ax[1, col]
        if meas is not None:
            a.plot(t, meas[1][:, col], color="0.6", lw=0.6, label="measured rate")
            lags[plane] = phase_lag(x[:, 3], meas[1][:, col], dt)
        if truth is not None:
            a.plot(t, getattr(truth, xs)[:, 3], "k", lw=1.0, label="truth")
        a.plot(t, x[:, 3], "C1", lw=1.0, label="estimated rate")
        title = f"dphi_{plane}" + (f": estimate lags the measurement by {1e3 * lags[plane]:.0f} ms"
                                   if plane in lags else "")
        a.set_title(title, fontsize=9)
        a.set_ylabel(f"dphi_{plane} [rad/s]")
        a.legend(fontsize=7)
    a = ax[2, 0]
    for plane, key in (("V", "P_V_diag"), ("S", "P_S_diag")):
        a.semilogy(t, est[key].sum(axis=1), lw=1.0, label=f"trace(P_{plane})")
    a.set_ylabel("trace(P) (eq. 4.1)")
    a.legend(fontsize=7)
    a = ax[2, 1]
    com = est["com_position"]
    a.plot(t, com[:, 2], "C0", lw=1.0, label="COM z (estimate, eq. 3.42)")
    a.plot(t, com[:, 0], "C1", lw=1.0, label="COM x")
    a.plot(t, com[:, 1], "C2", lw=1.0, label="COM y")
    if truth is not None:
        for i, c in enumerate(("C1", "C2", "C0")):
            a.plot(t, truth.com_position[:, i], c, ls="--", lw=0.8)
        a.set_title("dashed: truth", fontsize=9)
    a.set_ylabel("COM in I [m]")
    a.legend(fontsize=7)
    for a in ax[-1]:
        a.set_xlabel("t [s]")
    if own:
        fig.suptitle(f"jaxest: {Path(est_path).name}")
        fig.tight_layout()
    fig.jaxest_lags = lags
    return fig, lags
