"""The ``jaxest`` commands that make logs, and the demos: ``simulate`` (the 3-D simulator),
``convert`` (a ROS bag), ``demo`` (simulate, filter, evaluate and plot a walk) and
``demo-core`` (the core on its reference model). Registered on the app by :mod:`jaxest.cli`.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Optional

import numpy as np
import typer

from jaxest.cli.common import (
    EXIT_BAD_INPUT,
    EXIT_CHECK_FAILED,
    EstimatorChoice,
    _error,
    _progress,
    _warn,
)
from jaxest.cli.interrupt import _ctrl_c_exits_130


def _scenarios() -> tuple[str, ...]:
    from jaxest.sim.gait import SCENARIOS

    return SCENARIOS


def _known_scenario(name: str) -> bool:
    from jaxest.sim.gait import scenario

    try:
        scenario(name)
    except ValueError:
        return False
    return True


def simulate(
    scenario: str = typer.Option("walk", help="Scenario name: stand, walk, step_in_place, curve, push_x_50, push_x_75, push_x_100, push_y_75, board, mass_0.9, mass_1.1, inertia_0.75, inertia_2, contact_0.8, contact_1.2 (thesis ch. 4); also push_x|y_<N>, mass_|inertia_|contact_<scale>, and combinations with '+' (mass_1.1+inertia_2)."),
    seed: int = typer.Option(0, help="Random seed (sensor noise, IMU yaw offset)."),
    out: Path = typer.Option(..., "--out", "-o", help="Output MCAP log (LOG_FORMAT.md, with /truth)."),
    duration: float = typer.Option(10.0, help="Simulated time in seconds (500 Hz plan)."),
) -> None:
    """Simulate a LOLA-like walk with the 3-D single-body simulator and write a log with truth."""
    from jaxest import synthetic
    from jaxest.sim import simulate as sim_mod

    if not _known_scenario(scenario):
        raise typer.BadParameter(f"unknown scenario {scenario!r}; choose from {', '.join(_scenarios())}",
                                 param_hint="--scenario")
    if duration <= 0.02:
        raise typer.BadParameter("must be longer than 0.02 s", param_hint="--duration")
    t0 = time.perf_counter()
    sim = sim_mod.simulate_scenario(scenario, seed, duration)
    synthetic.write_simulated(out, sim, scenario, seed)
    it = np.asarray(sim.info["newton_iterations"])
    typer.echo(f"{scenario}: {len(np.asarray(sim.t_plan))} steps, {int(np.asarray(sim.plan['switch']).sum())} "
               f"stance switches, Newton max {int(it.max())} it -> {out} "
               f"({time.perf_counter() - t0:.1f} s)")
    if not bool(np.all(np.asarray(sim.info["converged"]))):
        _warn("warning: the simulator's implicit step did not always converge")
        raise typer.Exit(EXIT_CHECK_FAILED)


def demo(
    out: Path = typer.Option(Path("demo"), "--out", "-o", help="Folder for the log, the estimate and the plot."),
    seed: int = typer.Option(0, help="Random seed of the simulated walk."),
    duration: float = typer.Option(6.0, help="Simulated time in seconds."),
    estimator: EstimatorChoice = typer.Option(EstimatorChoice.robust, help="robust (jaxest's default) or thesis."),
) -> None:
    """The main job on an embedded default: simulate a walk, filter it, print errors, plot."""
    from jaxest import evaluation, io, pipeline, plots, synthetic
    from jaxest.biped import estimator as E
    from jaxest.sim import simulate as sim_mod

    t0 = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    log_path, est_path, fig_path = out / "walk.mcap", out / "walk_estimate.mcap", out / "walk.png"
    config = E.ESTIMATORS[estimator.value]
    # compile the filter on the second core while XLA compiles the simulator and it runs;
    # started once the simulator is traced: two threads tracing at once contend for the GIL
    warm = threading.Thread(target=pipeline.compile_estimator, args=(config,), daemon=True)
    sim = sim_mod.simulate_scenario("walk", seed, duration, traced=warm.start)
    synthetic.write_simulated(log_path, sim, "walk", seed)
    typer.echo(f"simulated {duration:g} s of walking -> {log_path} ({time.perf_counter() - t0:.1f} s)")
    log = io.read_log(log_path)
    steps = pipeline.steps_from_log(log, config)
    warm.join()
    est = pipeline.estimate_steps([steps], [pipeline.params_from_log(log, "SIM", config)],
                                  pipeline.noise_for("SIM", config), config, smooth=False)[0]
    pipeline.write_outputs(est_path, log, est, config=config)
    errs = pipeline.truth_errors(est, steps, log)
    assert errs is not None  # a simulated log has /truth
    typer.echo(f"filtered with the {estimator.value} estimator -> {est_path}")
    typer.echo(evaluation.markdown({"walk": errs.table}))
    lags = plots.plot_estimate(est_path, fig_path, log_path)
    typer.echo("  phase lag of the rate estimate: " + ", ".join(f"{k} {1e3 * v:.0f} ms" for k, v in lags.items()))
    typer.echo(f"plot written: {fig_path}  ({time.perf_counter() - t0:.1f} s in all)")
    if not np.all(np.isfinite(est.mean)):
        raise typer.Exit(EXIT_CHECK_FAILED)


@_ctrl_c_exits_130
def convert(
    bag: Path = typer.Argument(..., help="A rosbag2 folder (MCAP or SQLite storage) or its .mcap file, or a ROS 1 .bag."),
    out: Path = typer.Option(..., "--out", "-o", help="The LOG_FORMAT.md log to write (.mcap)."),
    map_file: Path = typer.Option(..., "--map", help="Map file (TOML): the bag's topics for the plan, IMU and foot wrenches, header.stamp or receive time, each sensor's frame and transform (docs/bring_your_own_robot.md)."),
    robot: Optional[Path] = typer.Option(None, "--robot", help="Robot file (TOML, SI units: mass, theta_V, theta_S, g, b1, b2, l1, l2, u, v, w of table F.1; optionally c_cont, d_cont, mu0 of table F.2) written into the log's jaxest.robot metadata; default LOLA's."),
) -> None:
    """Convert a ROS bag into a LOG_FORMAT.md log that `jaxest filter` reads."""
    from jaxest import bags, io

    if out.resolve() == bag.resolve():
        raise typer.BadParameter("the output would replace the bag", param_hint="--out")
    try:
        bag_map = bags.read_map(map_file)
    except (bags.MapError, OSError) as exc:
        raise typer.BadParameter(str(exc), param_hint="--map")
    try:
        robot_values = bags.read_robot(robot) if robot is not None else None
    except (bags.MapError, OSError) as exc:
        raise typer.BadParameter(str(exc), param_hint="--robot")
    try:
        with _progress() as bar:
            task = bar.add_task("reading the bag", total=None)
            report = bags.convert(bag, out, bag_map, robot_values, progress=lambda done, total:
                                  bar.update(task, completed=done, total=total))
    except (io.LogFormatError, bags.MapError, OSError) as exc:
        _error(f"error: {exc}")
        raise typer.Exit(EXIT_BAD_INPUT)
    for w in report.warnings:
        _warn(f"warning: {w}")
    n = sum(report.messages.values())
    typer.echo(", ".join(f"{k} {v}" for k, v in report.messages.items())
               + f" messages -> {out} ({report.seconds:.1f} s, {n / max(report.seconds, 1e-9):.0f} messages/s)")


def demo_core(
    out: Path = typer.Option(Path("demo_core.png"), "--out", "-o", help="Where to write the plot (PNG)."),
    seed: int = typer.Option(0, help="Random seed of the simulated run."),
    duration: float = typer.Option(5.0, help="Simulated time in seconds (500 Hz steps)."),
) -> None:
    """The core on its reference model: simulate, filter and smooth, print errors, plot.

    The example is a 6-state planar body on a stiff regularised-friction contact (the core's
    reference model, ``jaxest.examples``) measured by a 200 Hz IMU-like sensor inside a
    500 Hz loop (masked steps). It compares the thesis's filter (explicit Euler, eq. 3.21)
    with implicit Euler solved by Newton and linearised exactly, and the RTS smoother.
    """
    import jax
    import jax.numpy as jnp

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
