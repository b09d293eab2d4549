"""Benchmark of parallel-in-time filtering and smoothing (associative scan) against the
sequential filter and RTS smoother, over log lengths T = 1e2 .. 1e5.

Run:  python benchmarks/bench_parallel.py [--quick] [--max-T 100000] [--body-max-T 10000]
                                          [--out benchmarks/results/parallel-cpu2.json]

Cases:
- linear: a random 6-state linear system with 4 measurements (``examples.random_linear_system``),
  sequential ``filter`` (+ ``rts_smoother``) against ``parallel_filter`` (+
  ``parallel_smoother``) on the same model;
- body: the 6-state stiff body of ``examples`` (implicit Euler, Newton; 4 measurements at
  every 5th step), an iterated extended smoother with the same number of iterations both ways:
  sequential (linearise with ``affine_model``, ``filter`` + ``rts_smoother`` on that affine
  model, per iteration) against ``iterated_parallel_smoother``; and one plain EKF + RTS pass
  for scale.

Every figure is the median of repeats of the compiled program (compile time reported apart);
ratios are parallel time / sequential time of the same run. The device is whatever
``jax.devices()`` gives (a GPU when one is present). Not a test: nothing is asserted.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import jax
import jax.numpy as jnp

from bench_core import median_time  # benchmarks/ is on sys.path when run as a script
from jaxest import examples as ex
from jaxest.core import (
    Gaussian,
    StateSpaceModel,
    ThetaConfig,
    filter,
    rts_smoother,
)
from jaxest.core.parallel import (
    affine_model,
    iterated_parallel_smoother,
    parallel_filter,
    parallel_smoother,
    smooth_initial,
)


def compile_and_time(fn, args, repeats):
    t0 = time.perf_counter()
    compiled = jax.jit(fn).lower(*args).compile()
    compile_s = time.perf_counter() - t0
    out = compiled(*args)
    return compile_s, median_time(lambda: compiled(*args), repeats), out


# a StateSpaceModel whose per-step affine model rides in u = (A, b, H, c) (additive noise)
AFFINE_SSM = StateSpaceModel(
    lambda p, x, u, t, dt: u[0] @ x + u[1], lambda p, x, u, t: u[2] @ x + u[3]
)


def sequential_iterated_smoother(model, params, noise, init, steps, iterations):
    """The sequential iterated extended RTS smoother: per iteration, linearise around the last
    smoothed trajectory (the same ``affine_model`` as the parallel version), then ``filter``
    and ``rts_smoother`` on that affine model. Same first trajectory (the prior mean)."""
    T, n = steps.z.shape[0], init.mean.shape[-1]

    def body(traj, _):
        aff = affine_model(model, params, noise, steps, traj)
        res = filter(AFFINE_SSM, None, noise, init, steps._replace(u=(aff.A, aff.b, aff.H, aff.c)))
        sm = rts_smoother(res).smoothed
        x0 = smooth_initial(init, res, sm)
        return jnp.concatenate([x0.mean[None], sm.mean]), None

    traj, _ = jax.lax.scan(body, jnp.broadcast_to(init.mean, (T + 1, n)), None, length=iterations)
    return traj[1:]


def bench_linear(T: int, repeats: int) -> list[dict]:
    params, noise, prior = ex.random_linear_system(jax.random.PRNGKey(1), n=6, m=4, p=1)
    steps, _ = ex.simulate_linear(jax.random.PRNGKey(2), params, noise, prior, T)
    aff = affine_model(ex.LINEAR_MODEL, params, noise, steps, jnp.zeros((T + 1, 6)))

    def seq_f(s):
        r = filter(ex.LINEAR_MODEL, params, noise, prior, s)
        return r.filtered.mean, r.total_log_likelihood

    def par_f(a, s):
        r = parallel_filter(a, prior, s.z, s.mask)
        return r.filtered.mean, r.total_log_likelihood

    def seq_fs(s):
        return rts_smoother(filter(ex.LINEAR_MODEL, params, noise, prior, s)).smoothed.mean

    def par_fs(a, s):
        return parallel_smoother(parallel_filter(a, prior, s.z, s.mask)).smoothed.mean

    rows = []
    for what, seq, par in (("filter", seq_f, par_f), ("filter + smoother", seq_fs, par_fs)):
        cs, ts, out_s = compile_and_time(seq, (steps,), repeats)
        cp, tp, out_p = compile_and_time(par, (aff, steps), repeats)
        ms = out_s[0] if isinstance(out_s, tuple) else out_s
        mp = out_p[0] if isinstance(out_p, tuple) else out_p
        rows.append({
            "model": "linear 6-state", "case": what, "T": T,
            "seq_compile_s": cs, "seq_s": ts, "par_compile_s": cp, "par_s": tp,
            "ratio_par_over_seq": tp / ts, "max_abs_diff": float(jnp.max(jnp.abs(ms - mp))),
        })
        print_row(rows[-1])
    return rows


def bench_body(T: int, repeats: int, iterations: int) -> list[dict]:
    model = ex.body_model(ThetaConfig(theta=1.0, solver="newton", tol=1e-10))
    steps, truth, noise = ex.simulate_body(jax.random.PRNGKey(0), T=T, every=5)
    x0 = ex.body_equilibrium()
    init = Gaussian(x0, jnp.diag(jnp.array([1e-4, 1e-6, 1e-6, 1e-2, 1e-2, 1e-2])))
    p = ex.BODY_PARAMS

    def ekf_rts(s):
        return rts_smoother(filter(model, p, noise, init, s)).smoothed.mean

    def seq_it(s):
        return sequential_iterated_smoother(model, p, noise, init, s, iterations)

    def par_it(s):
        out = iterated_parallel_smoother(model, p, noise, init, s, iterations)
        return out.smoother.smoothed.mean, out.update_norm

    ce, te, out_e = compile_and_time(ekf_rts, (steps,), repeats)
    cs, ts, out_s = compile_and_time(seq_it, (steps,), repeats)
    cp, tp, (out_p, norms) = compile_and_time(par_it, (steps,), repeats)
    rmse = lambda m: float(jnp.sqrt(jnp.mean((m - truth) ** 2)))  # noqa: E731
    row = {
        "model": "body 6-state (implicit Euler, Newton)",
        "case": f"iterated smoother, {iterations} iterations", "T": T,
        "seq_compile_s": cs, "seq_s": ts, "par_compile_s": cp, "par_s": tp,
        "ratio_par_over_seq": tp / ts, "max_abs_diff": float(jnp.max(jnp.abs(out_s - out_p))),
        "update_norm": [float(v) for v in norms],
        "rmse_vs_truth": {"ekf_rts": rmse(out_e), "iterated_seq": rmse(out_s),
                          "iterated_par": rmse(out_p)},
        "ekf_rts_compile_s": ce, "ekf_rts_s": te,
    }
    print_row(row)
    return [row]


def print_header() -> None:
    print(f"{'model':<38} {'case':<30} {'T':>7} {'seq comp s':>10} {'seq ms':>10} "
          f"{'par comp s':>10} {'par ms':>10} {'par/seq':>8} {'max|diff|':>9}")


def print_row(r: dict) -> None:
    print(f"{r['model']:<38} {r['case']:<30} {r['T']:>7} {r['seq_compile_s']:>10.2f} "
          f"{1e3 * r['seq_s']:>10.2f} {r['par_compile_s']:>10.2f} {1e3 * r['par_s']:>10.2f} "
          f"{r['ratio_par_over_seq']:>8.2f} {r['max_abs_diff']:>9.1e}", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="T up to 1e3, 3 repeats")
    ap.add_argument("--max-T", type=int, default=100_000, help="longest linear log")
    ap.add_argument("--body-max-T", type=int, default=10_000, help="longest body log")
    ap.add_argument("--iterations", type=int, default=3, help="iterations of both smoothers")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", default="benchmarks/results/parallel-cpu2.json")
    args = ap.parse_args()
    max_T = 1000 if args.quick else args.max_T
    body_max_T = 1000 if args.quick else args.body_max_T
    repeats = 3 if args.quick else args.repeats
    lengths = [T for T in (100, 1000, 10_000, 100_000) if T <= max_T]
    body_lengths = [T for T in (100, 1000, 10_000, 100_000) if T <= body_max_T]

    t_start = time.perf_counter()
    results: dict = {
        "machine": {
            "platform": platform.platform(),
            "processor": platform.processor() or platform.machine(),
            "cpus": os.cpu_count(),
            "load_average_at_start": os.getloadavg(),
            "jax": jax.__version__,
            "backend": jax.default_backend(),
            "devices": [str(d) for d in jax.devices()],
            "dtype": str(jnp.zeros(()).dtype),
        },
        "repeats": repeats,
        "iterations": args.iterations,
        "rows": [],
    }
    print(f"machine: {results['machine']['processor']}, {results['machine']['cpus']} CPUs, "
          f"jax {jax.__version__} ({jax.default_backend()}: {results['machine']['devices']}), "
          f"{results['machine']['dtype']}, load average {os.getloadavg()[0]:.1f}")
    print_header()
    for T in lengths:
        results["rows"] += bench_linear(T, repeats)
    for T in body_lengths:
        results["rows"] += bench_body(T, repeats, args.iterations)
    results["machine"]["load_average_at_end"] = os.getloadavg()
    results["total_s"] = time.perf_counter() - t_start

    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    with open(args.out, "w") as fh:
        json.dump(results, fh, indent=2)
    for r in results["rows"]:
        if "rmse_vs_truth" in r:
            print(f"body T={r['T']}: RMSE vs truth {r['rmse_vs_truth']}, "
                  f"EKF+RTS {1e3 * r['ekf_rts_s']:.2f} ms, update norms {r['update_norm']}")
    print(f"written: {args.out} ({results['total_s']:.0f} s)")


if __name__ == "__main__":
    main()
