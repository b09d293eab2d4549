"""Benchmark of the EKF core: per-step time for one log, steps/s for batches, compile time,
the likelihood gradient's cost, and FilterPy's Python-loop Kalman filter as a peer.

Run:  python benchmarks/bench_core.py [--quick] [--out benchmarks/results/core.json]

Timings are medians of repeats after a warm-up call (compile excluded, reported apart).
Ratios are taken between figures of the same run only. Not a test: nothing is asserted.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxest import examples as ex
from jaxest.core import Gaussian, Noise, ThetaConfig, filter


def median_time(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def compile_and_time(fn, args, repeats):
    jitted = jax.jit(fn)
    t0 = time.perf_counter()
    compiled = jitted.lower(*args).compile()
    compile_s = time.perf_counter() - t0
    return compile_s, median_time(lambda: compiled(*args), repeats)


def body_setup(T: int, B: int | None):
    steps, _, noise = ex.simulate_body(jax.random.PRNGKey(0), T=T, every=5)
    x0 = ex.body_equilibrium()
    P0 = jnp.diag(jnp.array([1e-4, 1e-6, 1e-6, 1e-2, 1e-2, 1e-2]))
    if B is None:
        return steps, Gaussian(x0, P0), noise
    tile = lambda a: jnp.broadcast_to(a, (B,) + a.shape)  # noqa: E731
    return jax.tree_util.tree_map(tile, steps), Gaussian(tile(x0), tile(P0)), noise


def bench_filterpy(T: int) -> float:
    """Per-step seconds of FilterPy's KalmanFilter (predict + update) on a 6-state system."""
    from filterpy.kalman import KalmanFilter

    params, noise, prior = ex.random_linear_system(jax.random.PRNGKey(1), n=6, m=4, p=1)
    steps, _ = ex.simulate_linear(jax.random.PRNGKey(2), params, noise, prior, T)
    kf = KalmanFilter(dim_x=6, dim_z=4)
    kf.F, kf.H = np.asarray(params.F), np.asarray(params.H)
    kf.Q, kf.R = np.asarray(noise.Q), np.asarray(noise.R)
    kf.x, kf.P = np.asarray(prior.mean), np.asarray(prior.cov)
    zs = np.asarray(steps.z)
    t0 = time.perf_counter()
    for z in zs:
        kf.predict()
        kf.update(z)
    return (time.perf_counter() - t0) / T


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="short logs, few repeats")
    ap.add_argument("--out", default="benchmarks/results/core.json")
    args = ap.parse_args()
    T = 1000 if args.quick else 5000
    repeats = 3 if args.quick else 7
    batches = [1, 16, 64] if args.quick else [1, 16, 64, 256]

    results: dict = {
        "machine": {
            "platform": platform.platform(),
            "processor": platform.processor() or platform.machine(),
            "cpus": os.cpu_count(),
            "jax": jax.__version__,
            "backend": jax.default_backend(),
            "devices": [str(d) for d in jax.devices()],
        },
        "T": T,
        "rows": [],
    }
    rows = results["rows"]

    variants = {
        "body explicit Euler (theta=0)": ThetaConfig(theta=0.0),
        "body implicit Euler, Newton": ThetaConfig(theta=1.0, solver="newton", tol=1e-10),
    }
    for name, cfg in variants.items():
        model = ex.body_model(cfg)
        steps, init, noise = body_setup(T, None)
        fwd = lambda n, i, s, m=model: filter(m, ex.BODY_PARAMS, n, i, s).total_log_likelihood  # noqa: E731
        c, t = compile_and_time(fwd, (noise, init, steps), repeats)
        rows.append({"case": f"{name}: one log", "compile_s": c, "us_per_step": 1e6 * t / T})

        def loss(log_q, log_r, i, s, m=model):
            n = Noise(jnp.diag(jnp.exp(log_q)), jnp.diag(jnp.exp(log_r)))
            return filter(m, ex.BODY_PARAMS, n, i, s).total_log_likelihood

        lq, lr = jnp.log(jnp.diagonal(noise.Q)), jnp.log(jnp.diagonal(noise.R))
        cg, tg = compile_and_time(jax.grad(loss, argnums=(0, 1)), (lq, lr, init, steps), repeats)
        rows.append({"case": f"{name}: grad of loglik wrt log-diag Q,R", "compile_s": cg,
                     "us_per_step": 1e6 * tg / T, "ratio_to_forward": tg / t})

        for B in batches:
            bsteps, binit, _ = body_setup(T, B)
            bf = jax.vmap(fwd, in_axes=(None, 0, 0))
            cb, tb = compile_and_time(bf, (noise, binit, bsteps), repeats)
            rows.append({"case": f"{name}: batch of {B}", "compile_s": cb,
                         "steps_per_s": B * T / tb, "us_per_log_step": 1e6 * tb / (B * T)})

    fp = bench_filterpy(min(T, 2000))
    rows.append({"case": "FilterPy KalmanFilter 6-state linear, Python loop",
                 "us_per_step": 1e6 * fp})
    lin_params, lin_noise, lin_prior = ex.random_linear_system(jax.random.PRNGKey(1), n=6, m=4, p=1)
    lin_steps, _ = ex.simulate_linear(jax.random.PRNGKey(2), lin_params, lin_noise, lin_prior, T)
    lf = lambda s: filter(ex.LINEAR_MODEL, lin_params, lin_noise, lin_prior, s).total_log_likelihood  # noqa: E731
    cl, tl = compile_and_time(lf, (lin_steps,), repeats)
    rows.append({"case": "jaxest filter 6-state linear, one log", "compile_s": cl,
                 "us_per_step": 1e6 * tl / T, "speedup_vs_filterpy": fp / (tl / T)})

    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    with open(args.out, "w") as fh:
        json.dump(results, fh, indent=2)
    print(f"machine: {results['machine']['processor']}, {results['machine']['cpus']} CPUs, "
          f"jax {jax.__version__} ({jax.default_backend()}), T = {T} steps")
    print(f"{'case':<62} {'compile s':>9} {'us/step':>9} {'steps/s':>11} {'ratio':>7}")
    for r in rows:
        us = r.get("us_per_step", r.get("us_per_log_step"))
        sps = r.get("steps_per_s")
        ratio = r.get("ratio_to_forward", r.get("speedup_vs_filterpy"))
        print(f"{r['case']:<62} {r.get('compile_s', float('nan')):>9.2f} {us:>9.2f} "
              f"{'' if sps is None else f'{sps:>11.3g}':>11} "
              f"{'' if ratio is None else f'{ratio:>7.2f}':>7}")
    print(f"written: {args.out}")


if __name__ == "__main__":
    main()
