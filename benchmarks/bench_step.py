"""The filter step on one log: µs per step and XLA compile time of ``jaxest filter``'s chunk
program (1024 steps of ``data/walk.mcap``, its second chunk) for both estimators.

For an A/B of two checkouts, run it from each in alternating processes, e.g.

    for i in 1 2 3; do
        PYTHONPATH=/path/to/old python benchmarks/bench_step.py
        PYTHONPATH=. python benchmarks/bench_step.py
    done

(the machine's speed drifts between minutes, so compare pairs, not single runs). Each
program is compiled once and run ``--rounds`` times; the minimum is the figure.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

os.environ.setdefault("JAXEST_CACHE_DIR", "off")

import jax  # noqa: E402
import numpy as np  # noqa: E402

import jaxest  # noqa: E402
from jaxest import io, pipeline  # noqa: E402
from jaxest.biped import estimator as E  # noqa: E402

DATA = Path(__file__).resolve().parents[1] / "data"
CHUNK = pipeline.CHUNK


def chunk_times(configs: dict[str, E.EstimatorConfig], name: str, rounds: int
                ) -> dict[str, tuple[float, float, float]]:
    """Per configuration: (min, median) µs per step of one 1024-step chunk of
    ``data/NAME.mcap`` (its second, or its first if it has one only) and the XLA compile time
    [s] of its chunk program; the programs run in alternation."""
    log = io.read_log(DATA / f"{name}.mcap")
    progs, args, compile_s = {}, {}, {}
    for label, config in configs.items():
        source = pipeline.source_preset(log)
        steps = pipeline.steps_from_log(log, config)
        params = pipeline.params_from_log(log, source, config, None)
        noise = pipeline.noise_for(source, config, None)
        c = 1 if steps.z.shape[0] > CHUNK else 0
        seg, pb, belief = pipeline._stack_batch([steps], [params], (c + 1) * CHUNK)
        seg = jax.tree_util.tree_map(lambda a: a[:, c * CHUNK:], seg)
        args[label] = (pb, noise, belief, seg)
        fn, _key = pipeline.chunk_program(config)
        lowered = jax.jit(fn).lower(*args[label])
        t0 = time.perf_counter()
        progs[label] = lowered.compile()
        compile_s[label] = time.perf_counter() - t0
    times: dict[str, list[float]] = {k: [] for k in progs}
    for _ in range(rounds):
        for k, prog in progs.items():
            t0 = time.perf_counter()
            jax.block_until_ready(prog(*args[k]))
            times[k].append(time.perf_counter() - t0)
    return {k: (1e6 * min(v) / CHUNK, 1e6 * float(np.median(v)) / CHUNK, compile_s[k])
            for k, v in times.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=9)
    ap.add_argument("--log", default="walk", help="a sample log of data/ (default: walk)")
    args = ap.parse_args()
    configs = {"robust": E.EstimatorConfig(), "thesis": E.EstimatorConfig.thesis()}
    t = chunk_times(configs, args.log, args.rounds)
    print(f"jaxest at {Path(jaxest.__file__).parent}, jax {jax.__version__}, "
          f"{jax.devices()[0].device_kind}: " + " | ".join(
              f"{k} {a:.1f} us/step (median {b:.1f}), compile {c:.1f} s"
              for k, (a, b, c) in t.items()))


if __name__ == "__main__":
    main()
