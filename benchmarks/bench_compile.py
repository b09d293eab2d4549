"""Compile time of the programs a user waits for, taken apart: trace, lower, XLA compile.

    python benchmarks/bench_compile.py [--only filter,thesis,linear,simulator] [--out FILE]

Builds each program as the commands build it, with no cache (``JAXEST_CACHE_DIR`` plays no
part: ``jax.jit(...).trace``, ``.lower`` and ``.compile`` are called directly), and reports
per program the seconds of each phase, the size of its StableHLO module, and the median of
5 runs after compilation:

- ``filter``: the default estimator's filter chunk (``pipeline.CHUNK`` steps) for one log (what
  ``jaxest filter`` compiles; ``pipeline._filter_chunk``);
- ``thesis``: the same for ``--estimator thesis``;
- ``linear``: the default estimator with ``--solver linear``;
- ``simulator``: the simulator's 6 s walk (``jaxest simulate`` and ``jaxest demo``);
- ``imports``: not a program but every command's start, ``import jaxest.cli`` in 5 fresh
  interpreters (``python -X importtime``): the median, and that run's slowest modules by
  their own time (ml_dtypes 0.7.0 was 1.0-1.5 s of it, and is excluded in ``pyproject.toml``).

Each program is compiled in a fresh process, so one's tracing caches do not shorten the next
one's. Writes ``benchmarks/results/compile-cpu2.json`` by default. Compare two versions of
the code by running this file from each checkout on the same idle machine, one after the
other.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

PROGRAMS = ("filter", "thesis", "linear", "simulator", "imports")


def _filter_program(name: str):
    from jaxest import pipeline
    from jaxest.biped import estimator as E

    config = E.EstimatorConfig.thesis() if name == "thesis" else E.EstimatorConfig()
    if name == "linear":
        config = dataclasses.replace(config, theta=config.theta._replace(solver="linear"))
    args = pipeline.chunk_arguments(config)  # what compile_estimator compiles
    return functools.partial(pipeline._filter_chunk, pipeline._model(config)), args


def _simulator_program():
    import jax

    from jaxest.sim import simulate as S

    gait, dist = S.scenario("walk")
    args = (jax.random.PRNGKey(0), gait, dist, S.SensorParams())
    return functools.partial(S.simulate, T=3000, dt=0.002, substeps=4), args


def profile(name: str) -> dict:
    """Trace, lower, compile and run program ``name`` once in this process."""
    import jax
    import numpy as np

    import jaxest  # noqa: F401  (float64)

    fn, args = _simulator_program() if name == "simulator" else _filter_program(name)
    jitted = jax.jit(fn)
    t0 = time.perf_counter()
    traced = jitted.trace(*args)
    t1 = time.perf_counter()
    lowered = traced.lower()
    t2 = time.perf_counter()
    lines = lowered.as_text().count("\n")
    t3 = time.perf_counter()
    compiled = lowered.compile()
    t4 = time.perf_counter()
    jax.block_until_ready(compiled(*args))  # the first run also warms up the executable
    runs = []
    for _ in range(5):
        t5 = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        runs.append(time.perf_counter() - t5)
    return {"program": name, "trace_s": t1 - t0, "lower_s": t2 - t1, "compile_s": t4 - t3,
            "stablehlo_lines": lines, "run_s": float(np.median(runs))}


def import_time(runs: int = 5, slowest: int = 5) -> dict:
    """``import jaxest.cli`` in ``runs`` fresh interpreters: the median run's total [s] and
    its ``slowest`` modules by their own import time [s] (``python -X importtime``)."""
    totals = []
    for _ in range(runs):
        err = subprocess.run([sys.executable, "-X", "importtime", "-c", "import jaxest.cli"],
                             check=True, capture_output=True, text=True).stderr
        own = {}
        for line in err.splitlines():
            fields = line.removeprefix("import time:").split("|")
            if line.startswith("import time:") and fields[0].strip().isdigit():
                own[fields[2].strip()] = int(fields[0]) / 1e6  # microseconds
        totals.append((sum(own.values()), own))
    total, own = sorted(totals, key=lambda t: t[0])[runs // 2]
    top = sorted(own.items(), key=lambda kv: -kv[1])[:slowest]
    return {"program": "imports", "import_s": total, "slowest": dict(top)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--only", default=",".join(PROGRAMS),
                    help="comma-separated programs: " + ", ".join(PROGRAMS))
    ap.add_argument("--out", type=Path,
                    default=Path(__file__).parent / "results" / "compile-cpu2.json")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child:
        print(json.dumps(profile(a.child)))
        return 0
    names = [n for n in a.only.split(",") if n]
    unknown = set(names) - set(PROGRAMS)
    if unknown:
        ap.error(f"unknown programs {sorted(unknown)}; choose from {', '.join(PROGRAMS)}")
    rows = []
    print("| program | trace [s] | lower [s] | XLA compile [s] | StableHLO lines | run [s] |")
    print("| --- | ---: | ---: | ---: | ---: | ---: |")
    for name in names:
        if name == "imports":
            rows.append(imp := import_time())
            print(f"| import jaxest.cli: {imp['import_s']:.2f} s (median of 5); slowest: "
                  + ", ".join(f"{m} {t:.2f} s" for m, t in imp["slowest"].items()) + " |")
            continue
        out = subprocess.run([sys.executable, __file__, "--child", name], check=True,
                             capture_output=True, text=True).stdout
        row = json.loads(out.strip().splitlines()[-1])
        rows.append(row)
        print(f"| {name} | {row['trace_s']:.2f} | {row['lower_s']:.2f} | "
              f"{row['compile_s']:.2f} | {row['stablehlo_lines']:,} | {row['run_s']:.3f} |",
              flush=True)
    import jax

    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps({"machine": platform.processor() or platform.machine(),
                                 "cpus": os.cpu_count(),
                                 "jax": jax.__version__, "programs": rows}, indent=1) + "\n")
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
