"""The thesis's findings of sec. 4.1/4.2, measured with ground truth on a synthetic log.

    python -m studies.findings data/walk.mcap data/step_in_place.mcap

For z_full and z_acc (KON, implicit Euler, SIM presets) it reports:
- the rank of the Kalman observability matrix of the linearisation at t = 5 s (thesis 4.1),
- trace(P) at 1 s, 3 s and the end, and its growth rate over the second half (eq. 4.1),
- the drift of the horizontal position error (error at the end minus at the start) against
  the RMSE of the horizontal velocity and of z (thesis 4.1/4.2: position drifts, velocity and
  height do not).
"""

from __future__ import annotations

import argparse
from typing import NamedTuple

import jax
import numpy as np

from jaxest import io, pipeline
from jaxest.biped import estimator as E
from jaxest.core import ekf
from jaxest.core.diagnostics import observability_rank
from jaxest.core.model import linearize


class Findings(NamedTuple):
    rank_5s: int
    trace_1s: float
    trace_3s: float
    trace_end: float
    trace_slope: float  # per second, over the second half
    position_error: tuple  # m, RMS horizontal position error over the first / last second
    velocity_error: tuple  # m/s, RMS horizontal velocity error, first / last second
    z_error: tuple  # m, RMS height error, first / last second


def measure(log: io.Log, meas: str) -> Findings:
    config = E.EstimatorConfig.thesis(meas=meas)
    steps = pipeline.steps_from_log(log, config)
    params = pipeline.params_from_log(log, "SIM", config)
    noise = pipeline.noise_for("SIM", config)
    model = E.make_model(config)
    res = jax.jit(ekf.filter)(model, params, noise, E.initial_belief(params, steps), steps)
    t = np.asarray(log.t) - log.t[0]
    k5 = int(np.searchsorted(t, 5.0))
    row = jax.tree_util.tree_map(lambda a: a[k5], steps)
    lin = jax.jit(linearize)(model, params, res.filtered.mean[k5 - 1], row.u, row.t - row.dt,
                             row.dt)
    tr = np.trace(np.asarray(res.filtered.cov), axis1=1, axis2=2)
    half = len(t) // 2
    slope = (tr[-1] - tr[half]) / (t[-1] - t[half])
    m = np.asarray(res.filtered.mean)
    assert log.truth is not None  # a log with /truth (read with require_truth=True)
    tv, ts = log.truth.x_V, log.truth.x_S
    n1 = max(1, int(np.searchsorted(t, 1.0)))

    def first_last(i_V, i_S):
        e = np.stack([m[:, i_V] - tv[:, i_V], m[:, 6 + i_S] - ts[:, i_S]], 1)
        return (float(np.sqrt(np.mean(e[:n1] ** 2))), float(np.sqrt(np.mean(e[-n1:] ** 2))))

    return Findings(
        rank_5s=int(observability_rank(lin.A, lin.Z)),
        trace_1s=float(tr[int(np.searchsorted(t, 1.0))]),
        trace_3s=float(tr[int(np.searchsorted(t, 3.0))]),
        trace_end=float(tr[-1]), trace_slope=float(slope),
        position_error=first_last(2, 2), velocity_error=first_last(5, 5), z_error=first_last(1, 1),
    )


def main(paths: list[str]) -> None:
    print("| log | meas | rank at 5 s (of 12) | trace(P) 1 s | 3 s | end | d trace/dt [1/s] "
          "| horizontal position error, first -> last s [m] | horizontal velocity error [m/s] "
          "| z error [m] |")
    print("| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for path in paths:
        log = io.read_log(path, require_truth=True)
        for meas in ("FULL", "ACC"):
            f = measure(log, meas)
            print(f"| {path.split('/')[-1]} | {meas} | {f.rank_5s} | "
                  f"{f.trace_1s:.3g} | {f.trace_3s:.3g} | "
                  f"{f.trace_end:.3g} | {f.trace_slope:.3g} | {_pair(f.position_error)} | "
                  f"{_pair(f.velocity_error)} | {_pair(f.z_error)} |")


def _pair(p: tuple) -> str:
    return f"{p[0]:.1e} -> {p[1]:.1e}"


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("logs", nargs="*", default=["data/walk.mcap", "data/step_in_place.mcap"],
                    help="logs with /truth (default: the sample walk and step in place)")
    main(ap.parse_args().logs)
