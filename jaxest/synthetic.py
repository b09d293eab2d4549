"""Synthetic logs: the simulator's output written as LOG_FORMAT.md MCAP files."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from jaxest import io

#: Absolute start time of synthetic logs [ns]: times need not start at zero (LOG_FORMAT.md),
#: and our own logs should not hide a reader that assumes they do.
EPOCH_NS = 1_700_000_000 * 10**9


def _to_steps(t_plan_ns: np.ndarray, t_ns: np.ndarray,
              values: dict) -> tuple[dict, np.ndarray, np.ndarray]:
    """Align samples to plan steps: a sample belongs to the last plan step at or before its
    time; when several fall into one step, the latest is kept. Returns ``(values (T, ...),
    mask (T,), sample times (T,) ns)``."""
    k = np.searchsorted(t_plan_ns, t_ns, side="right") - 1
    ok = k >= 0
    T = t_plan_ns.shape[0]
    mask = np.zeros(T, bool)
    out = {name: np.full((T,) + np.asarray(v).shape[1:], np.nan) for name, v in values.items()}
    times = t_plan_ns.copy()  # steps without a sample: the plan time (keeps times increasing)
    # later samples overwrite earlier ones of the same step (the latest wins)
    for name, v in values.items():
        out[name][k[ok]] = np.asarray(v)[ok]
    times[k[ok]] = t_ns[ok]
    mask[k[ok]] = True
    return out, mask, times


def log_dict(sim) -> dict:
    """A :func:`jaxest.io.write_log` input from a (non-batched) ``SimLog``."""
    t_plan = EPOCH_NS + np.round(np.asarray(sim.t_plan) * 1e9).astype(np.int64)
    log: dict[str, Any] = {k: np.asarray(v) for k, v in sim.plan.items()}
    log["t_ns"] = t_plan
    t_imu = EPOCH_NS + np.round(np.asarray(sim.t_imu) * 1e9).astype(np.int64)
    imu, imu_mask, imu_t = _to_steps(t_plan, t_imu, sim.imu)
    log.update({f"imu_{k}": v for k, v in imu.items()})
    log["imu_mask"], log["imu_t_ns"] = imu_mask, imu_t
    t_ft = EPOCH_NS + np.round(np.asarray(sim.t_ft) * 1e9).astype(np.int64)
    for side in ("right", "left"):
        ft, ft_mask, ft_t = _to_steps(t_plan, t_ft, getattr(sim, f"ft_{side}"))
        log[f"ft_{side}_force"], log[f"ft_{side}_torque"] = ft["force"], ft["torque"]
        log[f"ft_{side}_mask"], log[f"ft_{side}_t_ns"] = ft_mask, ft_t
    truth = {k: np.asarray(v) for k, v in sim.truth.items()}
    truth["mask"] = np.ones(t_plan.shape[0], bool)
    log["truth"] = truth
    return log


def write_simulated(path: str | Path, sim, scenario: str, seed: int) -> None:
    """Write a simulated run as an MCAP log (atomically), with /truth and metadata."""
    robot = {k: float(v) for k, v in sim.robot.items()}
    io.write_log(str(path), log_dict(sim), robot=robot, source="sim",
                 scenario=scenario, metadata={"jaxest.simulation": {"seed": str(seed)}})
