"""The tuned-parameter file: readable, versioned JSON, written atomically.

Format (``"version": 1``)::

    {
      "version": 1,
      "format": "jaxest.tuned_params",
      "config": {"model": "KON", "meas": "FULL", "external_force": false, "n": 12, "m": 12,
                 ...},                          # what the file was fitted for
      "Q_diag": [n floats], "R_diag": [m floats],   # always (read by jaxest.pipeline)
      "Q_full": [[n x n]], "R_full": [[m x m]],     # Cholesky parameterisation only
      "P0_diag": [n floats],                        # only if P0 was fitted
      "model_multipliers": {"c_cont": 1.2, ...},    # only if model parameters were fitted
      "model_paths": {"c_cont": "biped.contact.c_cont", ...},
      "parameterisation": {"Q": {...}, "R": {...}, "P0": {...} | null, "model": {...}},
      "fitted_on": {"train": [...], "val": [...], "objective": "nll", "steps": 200,
                    "initial_train_loss": ..., "final_train_loss": ..., "initial_val_loss": ...,
                    "final_val_loss": ..., "best_loss": ..., "best_step": ...,
                    "seconds_per_step": ..., "date": "2025-...Z"}
    }

Units are SI, in the order of the state / measurement vector. ``jaxest.pipeline.load_params``
and ``noise_for`` read ``Q_diag``, ``R_diag`` (and ``params_from_log`` ``P0_diag``).
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import tempfile
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

import jaxest
from tuning.params import Parameterization, Theta

VERSION = 1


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


def write_json_atomic(path: str | os.PathLike, data: dict) -> None:
    """Write ``data`` as indented JSON via a temporary file in the same folder + os.replace."""
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=".tmp-", suffix=".json")
    try:
        with os.fdopen(fd, "w") as fh:
            json.dump(data, fh, indent=2, allow_nan=False)
            fh.write("\n")
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def params_dict(
    param: Parameterization,
    theta: Theta,
    *,
    config: Mapping[str, Any],
    fitted_on: Mapping[str, Any] | None = None,
) -> dict:
    """The file's content as a dict (see the module docstring)."""
    out: dict[str, Any] = {"version": VERSION, "format": "jaxest.tuned_params",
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
    data = params_dict(param, theta, config=config, fitted_on=fo)
    write_json_atomic(path, data)
    return data


def read_params(path: str | os.PathLike) -> dict:
    """Read a file written by :func:`save_params` (checks the version)."""
    with open(Path(path)) as fh:
        data = json.load(fh)
    if data.get("version") != VERSION:
        raise ValueError(f"{path}: unsupported tuned-parameter version {data.get('version')!r}")
    return data
