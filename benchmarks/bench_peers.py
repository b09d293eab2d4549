"""jaxest against its peers, in one run: FilterPy (a Python-loop EKF) and dynamax's EKF, on the
same models and data.

Run:  python benchmarks/bench_peers.py [--quick] [--out benchmarks/results/peers-cpu2.json]
(dynamax is the ``bench`` extra: ``pip install -e ".[bench]"``; without it its rows are left
out.)

Models:
- ``body``: the 6-state nonlinear stiff body of :mod:`jaxest.examples` (contact spring,
  arctan friction) with explicit Euler at 500 Hz, 4 measurements at every step (dynamax's
  EKF has no missing-data masks, so every step is observed).
- ``biped``: the thesis's KON-FULL estimator (12 states, implicit Euler with Newton, the
  default configuration) on ``data/walk.mcap``. Its z_full measurement is built from the last
  estimate, which dynamax and FilterPy cannot express; both are given the measurements that
  jaxest's own run built, so all three run the same transition and measurement on the same
  numbers (their estimates agree with jaxest's to the printed ``max |dx|``).

What is measured, each a median of repeats after compilation, the peers interleaved round by
round so that a shared machine's load hits them alike:
- one log: µs per step, compile time, and the agreement of the estimates;
- batches of 1 to 1024 logs (body) or 1 to 64 (biped): steps per second, for jaxest's
  lane-layout ``batch_filter``, ``jax.vmap(filter)`` and ``jax.vmap`` of dynamax's filter;
- the gradient of the log-likelihood with respect to log-diagonal Q and R: time as a multiple
  of the forward pass, and XLA's temporary memory: reverse mode (``jax.grad``) plain and
  rematerialised in chunks, and forward mode (``jax.jacfwd``, the tangents of the few
  parameters carried along the scan: no tape, memory independent of T);
- cost against log length T and batch size B.

Ratios are only ever taken between figures of the same run. Nothing is asserted.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time

import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np

import jaxest  # noqa: F401  (float64)
from jaxest import examples as ex
from jaxest.core import Gaussian, Noise, ThetaConfig, batch_filter, filter
from jaxest.core.model import transition_and_jacobians

try:  # the bench extra
    from dynamax.nonlinear_gaussian_ssm import ParamsNLGSSM, extended_kalman_filter

    HAVE_DYNAMAX = True
except ImportError:  # pragma: no cover
    HAVE_DYNAMAX = False


# --------------------------------------------------------------------------- timing
def compile_fn(fn, args):
    """(compile seconds, compiled callable)."""
    t0 = time.perf_counter()
    compiled = jax.jit(fn).lower(*args).compile()
    return time.perf_counter() - t0, compiled


def interleaved(cands: dict, repeats: int) -> dict:
    """Median seconds per call of each ``name -> (compiled, args)``, the candidates taking
    turns within every round (a shared machine's load then hits them alike)."""
    times = {k: [] for k in cands}
    for c, a in cands.values():
        jax.block_until_ready(c(*a))
    for _ in range(repeats):
        for k, (c, a) in cands.items():
            t0 = time.perf_counter()
            jax.block_until_ready(c(*a))
            times[k].append(time.perf_counter() - t0)
    return {k: statistics.median(v) for k, v in times.items()}


def temp_bytes(compiled) -> float | None:
    try:
        return float(compiled.memory_analysis().temp_size_in_bytes)
    except Exception:  # noqa: BLE001  (not every backend reports it)
        return None


# --------------------------------------------------------------------------- models
class Case:
    """One model and one log, in the three libraries' forms.

    jaxest: ``model, params, noise, init, steps``. dynamax: ``dyn_params(noise)`` and the
    arrays ``emissions (T, m)``, ``inputs (T, d)``; its prior is jaxest's prediction into
    step 0 so that both filter the same problem (dynamax updates before it predicts).
    """

    def __init__(self, name, model, params, noise, init, steps):
        self.name, self.model, self.params, self.noise = name, model, params, noise
        self.init, self.steps = init, steps
        T = steps.z.shape[0]
        self.T = T
        flat = jax.vmap(lambda r: jax.flatten_util.ravel_pytree((r.u, r.t, r.dt))[0])(steps)
        _, self._unravel = jax.flatten_util.ravel_pytree(
            jax.tree_util.tree_map(lambda a: a[0], (steps.u, steps.t, steps.dt)))
        self.inputs = flat
        # the measurements jaxest actually used (z_full is built from the last estimate)
        self.emissions = steps.z

    def dyn_functions(self):
        model, params = self.model, self.params

        def f(x, inp):
            u, t, dt = self._unravel(inp)
            out = model.transition(params, x, u, t - dt, dt)
            return out[0] if model.transition_has_aux else out

        def h(x, inp):
            u, t, _ = self._unravel(inp)
            return model.observation(params, x, u, t)

        return f, h

    def dyn_prior(self):
        """jaxest's prediction into step 0, dynamax's initial belief."""
        row0 = jax.tree_util.tree_map(lambda a: a[0], self.steps)
        x, A, _, _ = transition_and_jacobians(self.model, self.params, self.init.mean, row0.u,
                                              row0.t - row0.dt, row0.dt, self.init.mean.shape[0])
        return x, A @ self.init.cov @ A.T + self.noise.Q


def body_case(T: int) -> Case:
    model = ex.body_model(ThetaConfig(theta=0.0))
    steps, _, noise = ex.simulate_body(jax.random.PRNGKey(0), T=T, every=1)
    P0 = jnp.diag(jnp.array([1e-4, 1e-6, 1e-6, 1e-2, 1e-2, 1e-2]))
    return Case("body", model, ex.BODY_PARAMS, noise, Gaussian(ex.body_equilibrium(), P0), steps)


def biped_case(T: int) -> Case:
    from jaxest import io, pipeline
    from jaxest.biped import estimator as E

    config = E.EstimatorConfig.thesis()  # the thesis's KON-FULL
    log = io.read_log(os.path.join(os.path.dirname(__file__), "..", "data", "walk.mcap"))
    steps = pipeline.steps_from_log(log, config)
    steps = jax.tree_util.tree_map(lambda a: a[:T], steps)
    params = pipeline.params_from_log(log, "SIM", config)
    noise = pipeline.noise_for("SIM", config)
    model = E.make_model(config)
    init = E.initial_belief(params, steps)
    # the z_full measurements of jaxest's own run, for the peers (prepare_update is jaxest's)
    from jaxest.core.scan import prepare_row

    res = jax.jit(filter, static_argnums=0)(model, params, noise, init, steps)
    prev = jnp.concatenate([init.mean[None], res.filtered.mean[:-1]])
    z = jax.vmap(lambda xp, xq, r: prepare_row(model, params, xp, xq, r).z)(
        prev, res.predicted.mean, steps)
    case = Case("biped", model, params, noise, init, steps)
    case.emissions = z
    return case


# --------------------------------------------------------------------------- peers
def jaxest_loglik(case: Case):
    return lambda noise, init, steps: filter(case.model, case.params, noise, init,
                                             steps).total_log_likelihood


def dynamax_filter(case: Case):
    f, h = case.dyn_functions()

    def run(noise, m0, P0, emissions, inputs):
        p = ParamsNLGSSM(m0, P0, f, noise.Q, h, noise.R)
        return extended_kalman_filter(p, emissions, inputs=inputs,
                                      output_fields=["filtered_means", "marginal_loglik"])

    return run


def filterpy_per_step(case: Case, T: int) -> tuple[float, float]:
    """FilterPy's ExtendedKalmanFilter in a Python loop, the transition, measurement and
    their Jacobians being jaxest's jitted functions. Returns (s per step, max |dx| to jaxest)."""
    from filterpy.kalman import ExtendedKalmanFilter

    f, h = case.dyn_functions()
    fF = jax.jit(lambda x, i: (f(x, i), jax.jacfwd(f)(x, i)))
    hH = jax.jit(lambda x, i: (h(x, i), jax.jacfwd(h)(x, i)))
    n, m = case.init.mean.shape[0], case.emissions.shape[1]
    m0, P0 = case.dyn_prior()
    kf = ExtendedKalmanFilter(dim_x=n, dim_z=m)
    kf.x, kf.P = np.asarray(m0).copy(), np.asarray(P0).copy()
    kf.Q, kf.R = np.asarray(case.noise.Q), np.asarray(case.noise.R)
    zs, us = np.asarray(case.emissions), np.asarray(case.inputs)
    out = np.zeros((T, n))
    fF(m0, us[0]), hH(m0, us[0])  # compile outside the timing
    t0 = time.perf_counter()
    for k in range(T):
        zh, H = hH(kf.x, us[k])
        zh, H = np.asarray(zh), np.asarray(H)
        kf.update(zs[k], HJacobian=lambda x, H=H: H, Hx=lambda x, zh=zh: zh)
        out[k] = kf.x
        if k + 1 < T:
            xn, F = fF(kf.x, us[k + 1])
            kf.F = np.asarray(F)
            kf.x = np.asarray(xn).copy()
            kf.P = kf.F @ kf.P @ kf.F.T + kf.Q
    dt = (time.perf_counter() - t0) / T
    ref = jax.jit(filter, static_argnums=0)(case.model, case.params, case.noise, case.init,
                                            case.steps).filtered.mean
    return dt, float(np.max(np.abs(out - np.asarray(ref[:T]))))


# --------------------------------------------------------------------------- sections
def tile(tree, B):
    return jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (B,) + jnp.shape(a)), tree)


def one_log(case: Case, repeats: int, rows: list) -> dict:
    T = case.T
    fwd = jaxest_loglik(case)
    cj, fj = compile_fn(fwd, (case.noise, case.init, case.steps))
    cands = {"jaxest": (fj, (case.noise, case.init, case.steps))}
    comp = {"jaxest": cj}
    agree = {}
    if HAVE_DYNAMAX:
        run = dynamax_filter(case)
        m0, P0 = case.dyn_prior()
        args = (case.noise, m0, P0, case.emissions, case.inputs)
        cd, fd = compile_fn(run, args)
        cands["dynamax"], comp["dynamax"] = (fd, args), cd
        ref = jax.jit(filter, static_argnums=0)(case.model, case.params, case.noise, case.init,
                                                case.steps)
        agree["dynamax"] = float(jnp.max(jnp.abs(fd(*args).filtered_means - ref.filtered.mean)))
    t = interleaved(cands, repeats)
    for k, v in t.items():
        rows.append({"model": case.name, "case": f"{k}: one log", "compile_s": comp[k],
                     "us_per_step": 1e6 * v / T, "max_abs_dx_vs_jaxest": agree.get(k),
                     "speedup_of_jaxest": v / t["jaxest"] if k != "jaxest" else None})
    fp_T = min(T, 300 if case.name == "biped" else 2000)
    fp, dx = filterpy_per_step(case, fp_T)
    rows.append({"model": case.name, "case": "FilterPy EKF, Python loop: one log",
                 "us_per_step": 1e6 * fp, "max_abs_dx_vs_jaxest": dx,
                 "speedup_of_jaxest": fp / (t["jaxest"] / T)})
    return t


def batches(case: Case, sizes, repeats: int, rows: list) -> None:
    T = case.T
    for B in sizes:
        init, steps = tile(case.init, B), tile(case.steps, B)
        cands, comp = {}, {}
        lanes = lambda n, i, s: batch_filter(case.model, case.params, n, i, s).total_log_likelihood  # noqa: E731
        comp["jaxest batch_filter (lanes)"], c = compile_fn(lanes, (case.noise, init, steps))
        cands["jaxest batch_filter (lanes)"] = (c, (case.noise, init, steps))
        vm = jax.vmap(jaxest_loglik(case), in_axes=(None, 0, 0))
        comp["jaxest vmap(filter)"], c = compile_fn(vm, (case.noise, init, steps))
        cands["jaxest vmap(filter)"] = (c, (case.noise, init, steps))
        if HAVE_DYNAMAX:
            run = dynamax_filter(case)
            m0, P0 = case.dyn_prior()
            dv = jax.vmap(lambda n, a, b, e, i: run(n, a, b, e, i).marginal_loglik,
                          in_axes=(None, 0, 0, 0, 0))
            args = (case.noise, tile(m0, B), tile(P0, B), tile(case.emissions, B),
                    tile(case.inputs, B))
            comp["dynamax vmap"], c = compile_fn(dv, args)
            cands["dynamax vmap"] = (c, args)
        t = interleaved(cands, repeats)
        for k, v in t.items():
            rows.append({"model": case.name, "case": f"{k}: batch of {B}", "B": B,
                         "compile_s": comp[k], "steps_per_s": B * T / v,
                         "us_per_log_step": 1e6 * v / (B * T),
                         "speedup_of_jaxest": (v / t["jaxest batch_filter (lanes)"]
                                               if k != "jaxest batch_filter (lanes)" else None)})


def chunked_loglik(case: Case, chunk: int):
    """Total log-likelihood with the scan cut into chunks whose steps are recomputed in the
    backward pass (``jax.checkpoint``): memory O(T / chunk + chunk) instead of O(T)."""
    def fn(noise, init, steps):
        T = steps.z.shape[0]
        nc = T // chunk
        seg = jax.tree_util.tree_map(lambda a: a.reshape((nc, chunk) + a.shape[1:]), steps)

        @jax.checkpoint
        def one(belief, s):
            r = filter(case.model, case.params, noise, belief, s)
            return Gaussian(r.filtered.mean[-1], r.filtered.cov[-1]), r.total_log_likelihood

        _, ll = jax.lax.scan(one, init, seg)
        return jnp.sum(ll)

    return fn


def gradient(case: Case, repeats: int, rows: list, chunk: int) -> None:
    T = case.T

    def as_noise(lq, lr):
        return Noise(jnp.diag(jnp.exp(lq)), jnp.diag(jnp.exp(lr)))

    lq, lr = jnp.log(jnp.diagonal(case.noise.Q)), jnp.log(jnp.diagonal(case.noise.R))
    fwd = lambda a, b, i, s: jaxest_loglik(case)(as_noise(a, b), i, s)  # noqa: E731
    rem = lambda a, b, i, s: chunked_loglik(case, chunk)(as_noise(a, b), i, s)  # noqa: E731
    args = (lq, lr, case.init, case.steps)
    cands, comp, mem = {}, {}, {}
    for k, fn in {"forward": fwd, "grad (reverse mode)": jax.grad(fwd, argnums=(0, 1)),
                  f"grad (reverse, remat chunks of {chunk})": jax.grad(rem, argnums=(0, 1)),
                  "grad (forward mode, jacfwd)": jax.jacfwd(fwd, argnums=(0, 1))}.items():
        comp[k], c = compile_fn(fn, args)
        cands[k], mem[k] = (c, args), temp_bytes(c)
    t = interleaved(cands, repeats)
    for k, v in t.items():
        rows.append({"model": case.name, "case": f"jaxest {k} of loglik wrt log-diag Q,R (T={T})",
                     "T": T, "compile_s": comp[k], "us_per_step": 1e6 * v / T,
                     "ratio_to_forward": v / t["forward"] if k != "forward" else None,
                     "temp_MB": None if mem[k] is None else mem[k] / 1e6})


def growth(case_fn, lengths, repeats: int, rows: list, chunk: int) -> None:
    """One log at several lengths: µs per step (forward) and the gradient's memory."""
    for T in lengths:
        case = case_fn(T)
        gradient(case, repeats, rows, chunk)


# --------------------------------------------------------------------------- main
def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="short logs, few repeats")
    ap.add_argument("--out", default="benchmarks/results/peers-cpu2.json")
    ap.add_argument("--skip-biped", action="store_true")
    args = ap.parse_args()
    q = args.quick
    T = 500 if q else 2000
    repeats = 3 if q else 5
    sizes = [1, 16, 64] if q else [1, 16, 64, 256, 1024]
    T_biped = 200 if q else 1000
    sizes_biped = [1, 8] if q else [1, 8, 64]
    chunk = 50

    results = {"machine": {
        "platform": platform.platform(), "processor": platform.processor() or platform.machine(),
        "cpus": os.cpu_count(), "jax": jax.__version__, "backend": jax.default_backend(),
        "devices": [str(d) for d in jax.devices()], "dynamax": HAVE_DYNAMAX,
        "load_average_at_start": os.getloadavg()}, "rows": []}
    rows = results["rows"]

    body = body_case(T)
    one_log(body, repeats, rows)
    batches(body_case(500 if q else 1000), sizes, repeats, rows)
    growth(body_case, [500, 2000] if q else [1000, 4000, 16000], repeats, rows, chunk)

    if not args.skip_biped:
        bip = biped_case(T_biped)
        one_log(bip, repeats, rows)
        batches(biped_case(100 if q else 200), sizes_biped, max(3, repeats - 2), rows)
        gradient(biped_case(200 if q else 500), max(3, repeats - 2), rows, chunk)

    results["machine"]["load_average_at_end"] = os.getloadavg()
    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    with open(args.out, "w") as fh:
        json.dump(results, fh, indent=2)
    print_table(results)
    print(f"written: {args.out}")


def print_table(results: dict) -> None:
    m = results["machine"]
    print(f"machine: {m['processor']}, {m['cpus']} CPUs, jax {m['jax']} ({m['backend']}), "
          f"load average {m['load_average_at_start'][0]:.1f} -> {m['load_average_at_end'][0]:.1f}")
    print(f"{'model':<6} {'case':<62} {'compile s':>9} {'us/step':>9} {'steps/s':>9} "
          f"{'ratio':>7} {'temp MB':>8} {'max|dx|':>8}")
    for r in results["rows"]:
        us = r.get("us_per_step", r.get("us_per_log_step"))
        sps = r.get("steps_per_s")
        ratio = r.get("ratio_to_forward", r.get("speedup_of_jaxest"))
        mem, dx = r.get("temp_MB"), r.get("max_abs_dx_vs_jaxest")
        fmt = lambda v, f: "" if v is None else format(v, f)  # noqa: E731
        print(f"{r['model']:<6} {r['case']:<62} {fmt(r.get('compile_s'), '9.2f'):>9} "
              f"{fmt(us, '9.2f'):>9} {fmt(sps, '9.3g'):>9} {fmt(ratio, '7.2f'):>7} "
              f"{fmt(mem, '8.2f'):>8} {fmt(dx, '8.1e'):>8}")


if __name__ == "__main__":
    main()
