"""The tuned-parameter file: its one definition, reader and writer.

``jaxest tune`` writes it (:func:`tuning.output.save_params` builds the content and calls
:func:`write`); ``jaxest filter|evaluate --params``, :func:`jaxest.filter_log` and the study
read it with :func:`read`. Both check the same things (:func:`check`), so no path takes a
file another path would refuse. Format (``"version": 1``, JSON, SI units, in the order of the
estimator's state and measurement vectors)::

    {
      "version": 1,
      "format": "jaxest.tuned_params",
      "config": {"model": "KON", "meas": "IMU", ..., "n": 16, "m": 12},  # fitted for
      "Q_diag": [n floats], "R_diag": [m floats],      # always: positive finite variances
      "Q_full": [[n x n]], "R_full": [[m x m]],        # Cholesky parameterisation only
      "P0_diag": [n floats],                           # only if P0 was fitted
      "model_multipliers": {"c_cont": 1.2, ...},       # only if model parameters were fitted
      "model_paths": {"c_cont": "biped.contact.c_cont", ...},
      "parameterisation": {...}, "fitted_on": {...}    # how and on what it was fitted
    }

:func:`jaxest.pipeline.noise_for` reads Q and R (the full matrices where present),
:func:`jaxest.pipeline.params_from_log` P0 and the multipliers, and
:func:`jaxest.pipeline.base_config` the configuration.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping
from typing import Any

VERSION = 1
FORMAT = "jaxest.tuned_params"
VARIANCES = ("Q_diag", "R_diag", "P0_diag")
"""The keys holding variances (``P0_diag`` optional): lists of positive finite numbers."""


class TunedFileError(ValueError):
    """A tuned-parameter file that cannot be used; the message names the file and the key."""


def _number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def check(data: Any, source: str = "parameter file") -> dict:
    """Check a tuned-parameter file's content and return it (as a dict).

    Refused: anything but a JSON object; another ``version``; a missing ``Q_diag`` or
    ``R_diag``; a variance (``Q_diag``, ``R_diag``, ``P0_diag``) that is not a positive
    finite number; ``P0_diag`` of another length than ``Q_diag``; a full matrix (``Q_full``,
    ``R_full``) that is not square of its diagonal's size, holds a non-finite entry or
    disagrees with its diagonal; ``model_multipliers`` that are not positive finite or have
    no ``model_paths`` entry.

    Raises:
        TunedFileError: naming ``source``, the key, and where it applies the index and value.
    """
    if not isinstance(data, Mapping):
        raise TunedFileError(f"{source}: a tuned-parameter file holds a JSON object, "
                             f"not {type(data).__name__}")
    if data.get("version") != VERSION:
        raise TunedFileError(f"{source}: unsupported tuned-parameter version "
                             f"{data.get('version')!r} (this jaxest reads version {VERSION})")
    for key in VARIANCES:
        _check_variances(data, key, source)
    if "P0_diag" in data and len(data["P0_diag"]) != len(data["Q_diag"]):
        raise TunedFileError(f"{source}: P0_diag has {len(data['P0_diag'])} entries, "
                             f"Q_diag {len(data['Q_diag'])}")
    for name in ("Q", "R"):
        if data.get(f"{name}_full") is not None:
            _check_full(data[f"{name}_full"], data[f"{name}_diag"], name, source)
    paths = data.get("model_paths", {})
    for name, factor in data.get("model_multipliers", {}).items():
        if not (_number(factor) and factor > 0):
            raise TunedFileError(f"{source}: model_multipliers[{name!r}] = {factor!r} is not a "
                                 "positive finite multiplier")
        if name not in paths:
            raise TunedFileError(f"{source}: model_multipliers scales {name!r} but "
                                 "model_paths has no entry for it")
    return dict(data)


def _check_variances(data: Mapping, key: str, source: str) -> None:
    values = data.get(key)
    if values is None:
        if key != "P0_diag":
            raise TunedFileError(f"{source}: parameter file has no {key!r}")
        return
    if not isinstance(values, list) or not values:
        raise TunedFileError(f"{source}: {key} is not a list of variances")
    for i, v in enumerate(values):
        if not (_number(v) and v > 0):
            raise TunedFileError(f"{source}: {key}[{i}] = {v!r} is not a positive finite "
                                 "variance")


def _check_full(full: Any, diag: list, name: str, source: str) -> None:
    n = len(diag)
    if not (isinstance(full, list) and len(full) == n
            and all(isinstance(row, list) and len(row) == n for row in full)):
        raise TunedFileError(f"{source}: {name}_full is not a {n} x {n} matrix "
                             f"(the size of {name}_diag)")
    for i, row in enumerate(full):
        for j, v in enumerate(row):
            if not _number(v):
                raise TunedFileError(f"{source}: {name}_full[{i}][{j}] = {v!r} is not a "
                                     "finite number")
        if not math.isclose(row[i], diag[i], rel_tol=1e-9):
            raise TunedFileError(f"{source}: {name}_full[{i}][{i}] = {row[i]!r} differs "
                                 f"from {name}_diag[{i}] = {diag[i]!r}")


def read(path: str | os.PathLike) -> dict:
    """Read and :func:`check` a tuned-parameter file.

    Raises:
        OSError: the file cannot be read.
        TunedFileError: it is not JSON (line and column named) or fails :func:`check`.
    """
    with open(path, encoding="utf-8") as fh:
        text = fh.read()
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise TunedFileError(f"{path}: not JSON ({exc.msg} at line {exc.lineno}, column "
                             f"{exc.colno})") from None
    return check(data, str(path))


def write(path: str | os.PathLike, data: Mapping[str, Any]) -> dict:
    """:func:`check` ``data`` and write it to ``path`` atomically (indented JSON); returns
    it. A file that :func:`read` would refuse is never written."""
    from jaxest.logs.atomic import write_json

    data = check(data, str(path))
    write_json(path, data)
    return data
