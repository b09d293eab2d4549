"""Writing the tuned-parameter file from a fit: what :func:`save_params` records of the
parameterisation and the fit. The format itself, its checks, its reader and its atomic
writer are :mod:`jaxest.tuned` (one definition for every path that reads or writes one).
"""

from __future__ import annotations

import datetime as _dt
import os
from typing import Any, Mapping, Sequence

import numpy as np

import jaxest
from jaxest import tuned as tuned_file
from jaxest.tuned import VERSION
from tuning.params import Parameterization, Theta


def _jsonable(x: Any) -> Any:
    if isinstance(x, Mapping):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if hasattr(x, "shape") and hasattr(x, "tolist"):  # numpy / jax arrays and scalars
        return _jsonable(np.asarray(x).tolist())
    if isinstance(x, float) and not np.isfinite(x):
        return None  # JSON has no NaN / inf
    return x


def params_dict(
    param: Parameterization,
    theta: Theta,
    *,
    config: Mapping[str, Any],
    fitted_on: Mapping[str, Any] | None = None,
) -> dict:
    """The file's content as a dict (see the module docstring)."""
    out: dict[str, Any] = {"version": VERSION, "format": tuned_file.FORMAT,
                           "jaxest_version": jaxest.__version__, "config": dict(config)}
    out.update(param.describe(theta))
    out["parameterisation"] = param.layout
    fo = dict(fitted_on or {})
    fo.setdefault("date", _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"))
    out["fitted_on"] = fo
    return _jsonable(out)


def estimator_config_dict(config: Any, source: str | None = None) -> dict:
    """The ``config`` entry for a :class:`jaxest.biped.estimator.EstimatorConfig`: every
    field (:func:`jaxest.biped.estimator.config_to_dict`, which
    :func:`~jaxest.biped.estimator.config_from_dict` reads back), with ``n`` and ``m``."""
    from jaxest.biped.estimator import config_to_dict

    out = {**config_to_dict(config), "n": int(config.n), "m": int(config.m)}
    if source is not None:
        out["source"] = source
    return out


def save_params(
    path: str | os.PathLike,
    param: Parameterization,
    theta: Theta,
    *,
    config: Mapping[str, Any],
    train: Sequence[str] = (),
    val: Sequence[str] = (),
    objective: str = "nll",
    result: Any | None = None,
    extra: Mapping[str, Any] | None = None,
) -> dict:
    """Write the tuned parameters to ``path`` (atomically) and return what was written.

    config: what they were fitted for (for the biped :func:`estimator_config_dict`; must hold
    n and m). train/val: log paths or scenario names. result: a
    :class:`~tuning.fit.FitResult` (steps, losses, timing are recorded from it).
    """
    fo: dict[str, Any] = {"train": [str(t) for t in train], "val": [str(v) for v in val],
                          "objective": objective}
    if result is not None:
        times = np.asarray(result.step_time)
        fo.update({
            "steps": int(result.step),
            "initial_train_loss": result.initial_train_loss,
            "final_train_loss": result.final_train_loss,
            "initial_val_loss": result.initial_val_loss,
            "final_val_loss": result.final_val_loss,
            "best_loss": result.best_loss, "best_step": int(result.best_step),
            "stopped_early": bool(result.stopped_early),
            "seconds_per_step": float(np.median(times[1:])) if times.size > 1 else (
                float(times[0]) if times.size else None),
            "first_step_seconds": float(times[0]) if times.size else None,
            "train_loss_curve": np.asarray(result.train_loss, float).tolist(),
            "val_loss_curve": {"step": np.asarray(result.val_step).tolist(),
                               "loss": np.asarray(result.val_loss, float).tolist()},
        })
    fo.update(dict(extra or {}))
    return tuned_file.write(path, params_dict(param, theta, config=config, fitted_on=fo))
