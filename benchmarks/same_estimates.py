"""Do two versions of jaxest give the same numbers? For a restructuring that must not
change behaviour.

    python benchmarks/same_estimates.py --save before.json      # on the old commit
    python benchmarks/same_estimates.py --compare before.json   # on the new one

What it saves or compares, every number of it:

- estimates: ``data/walk.mcap`` and ``data/board.mcap`` filtered with both estimators
  (``robust`` and ``thesis``, as ``jaxest filter`` runs them without a tuned file): every
  step's mean, covariance diagonal, COM, log-likelihood and NIS;
- variants: the square-root filter and the lane filter (two logs as lanes) on the first
  1500 steps of those logs, and the likelihood objective of the tuning package with its
  gradient in every entry (rematerialised in chunks of 400 steps);
- tuned files: ``jaxest tune`` (``tuning.cli.tune_command``) with the ``nll`` and the
  ``truth`` objective, 3 Adam steps on the walk, every number of the written file except its
  timings and date;
- findings: ``studies.findings`` on the walk and the step in place (z_full and z_acc);
- with ``--study`` (slow, minutes): ``studies.tuning_study --quick``, every number of its
  ``study.json`` and tuned files except timings.

The compare prints each entry's largest difference and exits 1 if any relative difference
exceeds ``--rtol`` (default 1e-12). The compilation cache is off, so nothing stored is
reused.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

os.environ["JAXEST_CACHE_DIR"] = "off"

import jax  # noqa: E402
import numpy as np  # noqa: E402

import jaxest  # noqa: E402, F401  (float64)
from jaxest import io, pipeline  # noqa: E402
from jaxest.biped import estimator as E  # noqa: E402
from jaxest.core import lanes, sqrt  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "data"
FIELDS = ("mean", "P_diag", "com_position", "com_velocity", "log_likelihood", "nis")
#: keys of the tuned and study files that hold wall-clock measurements or dates
TIMINGS = ("seconds", "date", "jaxest_version")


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
            for f in FIELDS:
                out[f"estimates/{name}/{label}/{f}"] = np.asarray(getattr(est, f)).tolist()
    return out


def variants() -> dict:
    config = E.EstimatorConfig()
    model = E.make_model(config)
    args = []
    for name in ("walk", "board"):
        log = io.read_log(DATA / f"{name}.mcap")
        steps = jax.tree_util.tree_map(lambda a: a[:1500], pipeline.steps_from_log(log, config))
        params = pipeline.params_from_log(log, "SIM", config)
        args.append((params, E.initial_belief(params, steps), steps))
    noise = pipeline.noise_for("SIM", config)
    res = jax.jit(sqrt.sqrt_filter, static_argnums=0)(model, args[0][0], noise, *args[0][1:])
    out = {"variants/sqrt/mean": res.filtered.mean, "variants/sqrt/cov": res.filtered.cov,
           "variants/sqrt/log_likelihood": res.log_likelihood}
    stack = lambda *a: np.stack(a)  # noqa: E731
    params_b, init_b, steps_b = jax.tree_util.tree_map(stack, *args)
    lane = jax.jit(lanes.lane_filter, static_argnums=0, static_argnames="params_batched")(
        model, params_b, noise, init_b, steps_b, params_batched=True)
    out.update({"variants/lanes/mean": lane.filtered.mean, "variants/lanes/cov": lane.filtered.cov,
                "variants/lanes/log_likelihood": lane.log_likelihood})
    out.update(_objective(config, args))
    return {k: np.asarray(v).tolist() for k, v in out.items()}


def _objective(config, args) -> dict:
    import tuning

    noise = pipeline.noise_for("SIM", config)
    param = tuning.biped_parameterization(config, noise, args[0][0],
                                          model_params=("c_cont", "d_cont"))
    problem = tuning.Problem(E.make_model(config), param, E.initial_belief)
    batch = tuning.make_batch([a[2] for a in args], [a[0] for a in args])
    value, grad = jax.jit(jax.value_and_grad(tuning.nll_objective(problem, remat_chunk=400)))(
        param.init(), batch)
    flat = {f"variants/nll_grad{jax.tree_util.keystr(k)}": v
            for k, v in jax.tree_util.tree_leaves_with_path(grad)}
    return {"variants/nll": value, **flat}


def _numbers(tree, prefix: str) -> dict:
    """Every number of a JSON tree, keyed by its path, without the timings."""
    out: dict = {}
    if isinstance(tree, dict):
        for k, v in tree.items():
            if not any(t in k for t in TIMINGS):
                out.update(_numbers(v, f"{prefix}/{k}"))
    elif isinstance(tree, list) and tree and all(isinstance(v, (int, float)) for v in tree):
        out[prefix] = tree
    elif isinstance(tree, list):
        for i, v in enumerate(tree):
            out.update(_numbers(v, f"{prefix}/{i}"))
    elif isinstance(tree, (int, float)) and not isinstance(tree, bool):
        out[prefix] = [tree]
    return out


def tuned_files() -> dict:
    from tuning.cli import tune_command

    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        for objective in ("nll", "truth"):
            path = Path(tmp) / f"{objective}.json"
            rc = tune_command([str(DATA / "walk.mcap")], str(path), objective=objective,
                              steps=3, warmup=1, progress=False)
            assert rc == 0, f"tune {objective} failed"
            out.update(_numbers(json.loads(path.read_text()), f"tuned/{objective}"))
    return out


def findings() -> dict:
    sys.path.insert(0, str(ROOT))
    from studies.findings import measure

    out = {}
    for name in ("walk", "step_in_place"):
        log = io.read_log(DATA / f"{name}.mcap", require_truth=True)
        for meas in ("FULL", "ACC"):
            f = measure(log, meas)._asdict()
            out.update({f"findings/{name}/{meas}/{k}": np.ravel(v).tolist() for k, v in f.items()})
    return out


def study() -> dict:
    sys.path.insert(0, str(ROOT))
    from studies import tuning_study

    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        tuning_study.main(["--quick", "--out", tmp])
        for p in sorted(Path(tmp).glob("*.json")):
            tree = json.loads(p.read_text())
            out.update(_numbers(tree, f"study/{p.stem}"))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    group = ap.add_mutually_exclusive_group(required=True)
    group.add_argument("--save", type=Path)
    group.add_argument("--compare", type=Path)
    ap.add_argument("--rtol", type=float, default=1e-12)
    ap.add_argument("--study", action="store_true", help="also the tuning study (minutes)")
    ap.add_argument("--only", default="estimates,variants,tuned,findings",
                    help="comma-separated parts (estimates, variants, tuned, findings)")
    a = ap.parse_args(argv)
    parts = {"estimates": estimates, "variants": variants, "tuned": tuned_files,
             "findings": findings}
    now: dict = {}
    for name in a.only.split(","):
        now.update(parts[name]())
    if a.study:
        now.update(study())
    if a.save:
        io.write_json(a.save, now)
        print(f"wrote {a.save}")
        return 0
    before = json.loads(a.compare.read_text())
    worst = 0.0
    ran = {*a.only.split(","), *(["study"] if a.study else [])}  # a part not run is no miss
    missing = sorted(k for k in set(before) ^ set(now) if k.split("/")[0] in ran)
    for key in sorted(set(before) & set(now)):
        x, y = np.asarray(before[key], float), np.asarray(now[key], float)
        if x.shape != y.shape:
            missing.append(key)
            continue
        diff = float(np.max(np.abs(x - y))) if x.size else 0.0
        rel = float(np.max(np.abs(x - y) / np.maximum(np.abs(x), 1e-300))) if x.size else 0.0
        worst = max(worst, rel)
        print(f"{key:60s} {str(x.shape):12s} max |diff| {diff:.3g}  relative {rel:.3g}")
    for key in missing:
        print(f"{key}: in only one of the two, or of another shape")
    print(f"largest relative difference: {worst:.3g} (rtol {a.rtol:g})")
    return 0 if worst <= a.rtol and not missing else 1


if __name__ == "__main__":
    sys.exit(main())
