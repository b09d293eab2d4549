"""Newton's final step applied unevaluated (the default) against confirming it
(``ThetaConfig(confirm=True)``, the solver before 2026-12-25 and the thesis configuration's):
the filter's time per step and every state's error against truth.

Both chunk programs of the default estimator are compiled in one process and run in
alternation on the same 1024-step chunk of each log (its second, or its first if it has one
only), ``--rounds`` times; then every sample log of ``data/`` with truth is filtered with both
and the RMSE of each state compared:

    python benchmarks/bench_newton.py [--rounds 15]
"""

from __future__ import annotations

import argparse
import dataclasses
import os
from pathlib import Path

os.environ.setdefault("JAXEST_CACHE_DIR", "off")

import jax  # noqa: E402

from jaxest import io, pipeline  # noqa: E402
from jaxest.biped import estimator as E  # noqa: E402
from bench_step import chunk_times  # noqa: E402  (this folder)

DATA = Path(__file__).resolve().parents[1] / "data"
CHUNK = pipeline.CHUNK


def variants() -> dict[str, E.EstimatorConfig]:
    new = E.EstimatorConfig()
    return {"confirm": dataclasses.replace(new, theta=new.theta._replace(confirm=True)),
            "default": new}


def _inputs(log: io.Log, config: E.EstimatorConfig):
    source = pipeline.source_preset(log)
    steps = pipeline.steps_from_log(log, config)
    params = pipeline.params_from_log(log, source, config, None)
    return steps, params, pipeline.noise_for(source, config, None)


def step_times(name: str, rounds: int) -> dict[str, tuple[float, float]]:
    """(min, median) µs per step of one chunk of ``data/NAME.mcap``, per variant."""
    return {k: (a, b) for k, (a, b, _) in chunk_times(variants(), name, rounds).items()}


def accuracy(path: Path) -> tuple[dict[str, float], dict[str, float]]:
    """Per variant: the RMSE of every state against truth, and the mean Newton iterations."""
    log = io.read_log(path)
    rmse, iters = {}, {}
    for label, config in variants().items():
        steps, params, noise = _inputs(log, config)
        est = pipeline.estimate_steps([steps], [params], noise, config)[0]
        errs = pipeline.truth_errors(est, steps, log)
        assert errs is not None, f"{path} has no truth"
        rmse[label], iters[label] = errs.filter, float(est.iterations.mean())
    ratio = {k: rmse["default"][k] / v for k, v in rmse["confirm"].items() if v}
    return ratio, iters


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=15)
    args = ap.parse_args()
    print(f"jax {jax.__version__}, {jax.devices()[0].device_kind}, chunk {CHUNK} steps")
    print("\n| log | confirm: µs/step min / median | default | ratio min / median |")
    print("| --- | ---: | ---: | ---: |")
    for name in ("walk", "board"):
        t = step_times(name, args.rounds)
        (a0, a1), (b0, b1) = t["confirm"], t["default"]
        print(f"| {name} | {a0:.1f} / {a1:.1f} | {b0:.1f} / {b1:.1f} | "
              f"{b0 / a0:.3f} / {b1 / a1:.3f} |", flush=True)
    print("\n| log | states | RMSE default / confirm: worst state | Newton iterations per step |")
    print("| --- | ---: | --- | ---: |")
    for path in sorted(DATA.glob("*.mcap")):
        if not io.read_log(path).truth:
            continue
        ratio, iters = accuracy(path)
        worst = max(ratio, key=lambda k: abs(ratio[k] - 1.0))
        print(f"| {path.stem} | {len(ratio)} | {worst} {ratio[worst]:.7f} | "
              f"{iters['confirm']:.3f} / {iters['default']:.3f} |", flush=True)


if __name__ == "__main__":
    main()
