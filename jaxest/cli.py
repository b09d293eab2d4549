"""The ``jaxest`` command line.

Exit codes: 0 success, 1 a run that finished but failed its own check (e.g. a non-finite
estimate), 2 bad usage or bad input (typer's convention for usage errors).
"""

from __future__ import annotations

import time
from pathlib import Path

import typer

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="Differentiable, batched EKF state estimation for biped robot logs (JAX, float64).",
)


@app.callback()
def _main() -> None:
    """jaxest: filter, smooth and tune state estimators on robot logs."""


@app.command()
def demo(
    out: Path = typer.Option(Path("demo.png"), "--out", "-o", help="Where to write the plot (PNG)."),
    seed: int = typer.Option(0, help="Random seed of the simulated run."),
    duration: float = typer.Option(5.0, help="Simulated time in seconds (500 Hz steps)."),
) -> None:
    """Simulate, filter and smooth the embedded example, print the errors, write a plot.

    The example is a 6-state planar body on a stiff regularised-friction contact (the core's
    reference model, ``jaxest.examples``) measured by a 200 Hz IMU-like sensor inside a
    500 Hz loop (masked steps). It compares the thesis's filter (explicit Euler, eq. 3.21)
    with implicit Euler solved by Newton and linearised exactly, and the RTS smoother.
    """
    import jax
    import jax.numpy as jnp
    import numpy as np

    from jaxest import examples as ex
    from jaxest.core import Gaussian, ThetaConfig, filter, nees, rts_smoother, trace_cov

    t_start = time.perf_counter()
    T = int(round(duration * 500))
    if T < 10:
        raise typer.BadParameter("duration must cover at least 10 steps (0.02 s)")
    steps, truth, noise = ex.simulate_body(jax.random.PRNGKey(seed), T=T, mask=ex.rate_mask(T))
    init = Gaussian(ex.body_equilibrium(), jnp.diag(jnp.array([1e-4, 1e-6, 1e-6, 1e-2, 1e-2, 1e-2])))
    names = ["phi", "z", "x", "dphi", "dz", "dx"]
    configs = {
        "explicit Euler (thesis)": ThetaConfig(theta=0.0),
        "implicit Euler + Newton": ThetaConfig(theta=1.0, solver="newton", tol=1e-10),
    }
    results = {}
    for label, cfg in configs.items():
        model = ex.body_model(cfg, with_info=cfg.theta > 0)
        res = jax.jit(filter)(model, ex.BODY_PARAMS, noise, init, steps)
        results[label] = res
    implicit = results["implicit Euler + Newton"]
    smoothed = jax.jit(rts_smoother)(implicit).smoothed

    def rmse(mean):
        return np.sqrt(np.nanmean((np.asarray(mean) - np.asarray(truth)) ** 2, axis=0))

    rows = {label: rmse(r.filtered.mean) for label, r in results.items()}
    rows["implicit + RTS smoother"] = rmse(smoothed.mean)
    rows["raw measurement"] = np.full(6, np.nan)
    meas_idx = [0, 3, 4, 5]
    raw = np.asarray(steps.z)[np.asarray(steps.mask[:, 0])]
    rows["raw measurement"][meas_idx] = np.sqrt(
        np.mean((raw - np.asarray(truth)[np.asarray(steps.mask[:, 0])][:, meas_idx]) ** 2, axis=0))

    typer.echo(f"simulated {T} steps ({duration:g} s at 500 Hz, 200 Hz sensor, seed {seed})")
    typer.echo("RMSE versus truth (rad, m, m, rad/s, m/s, m/s):")
    typer.echo(f"  {'':<26}" + "".join(f"{n:>10}" for n in names))
    for label, r in rows.items():
        typer.echo(f"  {label:<26}" + "".join(f"{v:>10.2e}" for v in r))
    info = implicit.aux
    typer.echo(f"Newton iterations per step: mean {float(jnp.mean(info.iterations)):.2f}, "
               f"max {int(jnp.max(info.iterations))}, all converged: "
               f"{bool(jnp.all(info.converged))}")
    mean_nees = float(jnp.mean(nees(implicit.filtered, truth)))
    typer.echo(f"mean NEES (implicit filter, n = 6 if consistent): {mean_nees:.2f}")
    typer.echo(f"log-likelihood: explicit {float(results['explicit Euler (thesis)'].total_log_likelihood):.1f}, "
               f"implicit {float(implicit.total_log_likelihood):.1f}")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.asarray(steps.t)
    fig, axes = plt.subplots(2, 2, figsize=(11, 7), sharex=True)
    for ax, i in zip(axes.flat[:3], (0, 3, 5)):
        ax.plot(t, np.asarray(truth)[:, i], "k", lw=1.2, label="truth")
        for label, r in results.items():
            ax.plot(t, np.asarray(r.filtered.mean)[:, i], lw=0.9, label=label)
        ax.plot(t, np.asarray(smoothed.mean)[:, i], "--", lw=0.9, label="RTS smoother")
        ax.set_ylabel(names[i])
    axes.flat[0].legend(fontsize=8)
    ax = axes.flat[3]
    for label, r in results.items():
        ax.semilogy(t, np.asarray(trace_cov(r.filtered)), lw=0.9, label=label)
    ax.set_ylabel("trace(P)")
    ax.legend(fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    fig.suptitle("jaxest demo: stiff planar body, EKF versus truth")
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp.png")
    fig.savefig(tmp, dpi=110)
    tmp.replace(out)  # atomic: never a half-written figure
    plt.close(fig)
    typer.echo(f"plot written: {out}  ({time.perf_counter() - t_start:.1f} s in all)")
    if not np.all(np.isfinite(np.asarray(implicit.filtered.mean))):
        raise typer.Exit(code=1)


if __name__ == "__main__":
    app()
