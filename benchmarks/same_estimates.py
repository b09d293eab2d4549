"""Do two versions of jaxest give the same estimates? For a restructuring that must not
change behaviour.

    python benchmarks/same_estimates.py --save before.json      # on the old commit
    python benchmarks/same_estimates.py --compare before.json   # on the new one

Filters the sample logs ``data/walk.mcap`` and ``data/board.mcap`` with both estimators
(``robust`` and ``thesis``, as ``jaxest filter`` runs them without a tuned file) and saves
or compares every step's mean, covariance diagonal, COM, log-likelihood and NIS. The compare
prints each array's largest difference and exits 1 if any relative difference exceeds
``--rtol`` (default 1e-12). The compilation cache is off, so nothing stored is reused.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

os.environ["JAXEST_CACHE_DIR"] = "off"

import numpy as np  # noqa: E402

import jaxest  # noqa: E402, F401  (float64)
from jaxest import io, pipeline  # noqa: E402
from jaxest.biped import estimator as E  # noqa: E402

DATA = Path(__file__).resolve().parents[1] / "data"
FIELDS = ("mean", "P_diag", "com_position", "com_velocity", "log_likelihood", "nis")


def estimates() -> dict:
    out = {}
    for name in ("walk", "board"):
        log = io.read_log(DATA / f"{name}.mcap")
        for label, config in (("robust", E.EstimatorConfig()),
                              ("thesis", E.EstimatorConfig.thesis())):
            source = pipeline.source_preset(log)
            steps = pipeline.steps_from_log(log, config)
            params = pipeline.params_from_log(log, source, config)
            est = pipeline.estimate_steps([steps], [params], pipeline.noise_for(source, config),
                                          config)[0]
            out[f"{name}/{label}"] = {f: np.asarray(getattr(est, f)).tolist() for f in FIELDS}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    group = ap.add_mutually_exclusive_group(required=True)
    group.add_argument("--save", type=Path)
    group.add_argument("--compare", type=Path)
    ap.add_argument("--rtol", type=float, default=1e-12)
    a = ap.parse_args(argv)
    now = estimates()
    if a.save:
        io.write_json(a.save, now)
        print(f"wrote {a.save}")
        return 0
    before = json.loads(a.compare.read_text())
    worst = 0.0
    for key, fields in before.items():
        for f, values in fields.items():
            x, y = np.asarray(values), np.asarray(now[key][f])
            diff = float(np.max(np.abs(x - y))) if x.size else 0.0
            rel = float(np.max(np.abs(x - y) / np.maximum(np.abs(x), 1e-300))) if x.size else 0.0
            worst = max(worst, rel)
            print(f"{key:14s} {f:15s} {str(x.shape):12s} max |diff| {diff:.3g}  relative {rel:.3g}")
    print(f"largest relative difference: {worst:.3g} (rtol {a.rtol:g})")
    return 0 if worst <= a.rtol else 1


if __name__ == "__main__":
    sys.exit(main())
