"""Estimates that stay right when the model is wrong: the held-out robustness benchmark.

    python benchmarks/bench_robustness.py [--out bench-robust] [--set first|second|third] [--quick]

Simulates the held-out logs of :data:`HOLDOUT` (20 s each, seeds and scenarios that played
no part in any design or tuning choice; listed in the README), filters every log with
jaxest's default estimator (what ``jaxest filter`` runs without options: no tuned file) and
with the thesis's configuration (``--estimator thesis``), compares every state of both
planes and the COM with the truth (:func:`jaxest.evaluation.compare`), and checks the
targets of :data:`TARGETS`. Writes ``OUT/robustness.json`` (every figure) and prints the
README's tables. The logs are cached in ``OUT/logs``; a rerun filters again.

``--quick``: 8 s logs of a few scenarios, for a smoke run (the targets need the 20 s logs).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

import jaxest  # noqa: F401  (float64)
from jaxest import evaluation, io, pipeline, synthetic
from jaxest.biped import estimator as E
from jaxest.sim import simulate as S
from jaxest.sim.gait import scenario


class Spec(NamedTuple):
    """One held-out log: a scenario name (``jaxest simulate --scenario``), a seed, and
    overrides of the gait (:class:`~jaxest.sim.gait.GaitParams`) and of the sensors
    (:class:`~jaxest.sim.simulate.SensorParams`), which the estimator never saw."""

    name: str
    seed: int
    gait: dict = {}
    sensors: dict = {}
    kind: str = "flat"  # flat | board | parameters | variant

    @property
    def label(self) -> str:
        extra = "".join(f"_{k}{v}" for k, v in {**self.gait, **self.sensors}.items())
        return f"{self.name}_{self.seed}{extra}".replace(" ", "").replace(",", "-")


HOLDOUT: tuple[Spec, ...] = (
    Spec("walk", 901), Spec("curve", 902), Spec("step_in_place", 903),
    Spec("push_x_75", 904), Spec("push_x_100", 905), Spec("push_y_75", 906),
    # the simulated robot falls 2-3 s after a lateral push of 90 N or more (its foot-tilt
    # controller cannot catch it; seen on seeds 505 and 907), so the lateral push is 85 N
    Spec("push_y_85", 907),
    Spec("board", 908, kind="board"),
    Spec("mass_0.9", 909, kind="parameters"), Spec("mass_1.1", 910, kind="parameters"),
    Spec("inertia_0.75", 911, kind="parameters"), Spec("inertia_2", 912, kind="parameters"),
    Spec("contact_0.8", 913, kind="parameters"), Spec("contact_1.2", 914, kind="parameters"),
    Spec("mass_1.1+inertia_2", 915, kind="parameters"),
    # a simulator the estimator was not tuned on: other vibration modes and noise, other gaits
    Spec("walk", 916, sensors={"vib_freqs": (23.0, 37.0, 61.0), "gyro_noise": 0.01,
                               "acc_noise": 0.1, "acc_bias": 0.06}, kind="variant"),
    Spec("walk", 917, gait={"speed": 0.7, "step_duration": 0.7}, kind="variant"),
    Spec("walk", 918, gait={"speed": 0.3, "step_duration": 1.0, "com_bob": 0.01},
         kind="variant"),
)
"""The held-out logs (20 s). Fixed before the last design choice; never used to tune."""


def _reseeded(specs: tuple[Spec, ...], offset: int) -> tuple[Spec, ...]:
    return tuple(s._replace(seed=s.seed + offset) for s in specs)


SECOND: tuple[Spec, ...] = _reseeded(HOLDOUT, 20)
"""A second held-out set (``--set second``): the same 18 scenarios with seeds 921-938, listed
on 2026-12-25 before the floor's pull (``EstimatorConfig.floor_relax``) was made the default,
after :data:`HOLDOUT` had been used to measure the estimators of the choices before it."""

THIRD: tuple[Spec, ...] = _reseeded(HOLDOUT, 40)
"""A third held-out set (``--set third``): the same 18 scenarios with seeds 941-958, listed
on 2026-12-25 before the force-sensed stance (``EstimatorConfig.ft_stance``) was chosen on
development logs only (seeds 61-68 and 71-86), after the first two sets had measured the
choices before it."""

SETS = {"first": HOLDOUT, "second": SECOND, "third": THIRD}

QUICK: tuple[Spec, ...] = (Spec("walk", 991), Spec("board", 992, kind="board"),
                           Spec("mass_1.1+inertia_2", 993, kind="parameters"))

DURATION = 20.0


def simulate_all(folder: Path, specs, duration: float) -> list[str]:
    """Simulate each spec (batches of 4 under ``vmap``) into ``folder``; cached logs are kept.
    Returns the paths in the order of ``specs``."""
    folder.mkdir(parents=True, exist_ok=True)
    path = {s.label: folder / f"{s.label}_{duration:g}s.mcap" for s in specs}
    todo = [s for s in specs if not path[s.label].exists()]
    T = int(round(duration / 0.002))
    groups: dict[tuple, list[Spec]] = {}
    for s in todo:  # one vmap per sensor setting (SensorParams holds a tuple of frequencies)
        groups.setdefault(tuple(sorted(s.sensors.items())), []).append(s)
    for key, group in groups.items():
        sensors = S.SensorParams()._replace(**dict(key))
        for i in range(0, len(group), 4):
            chunk = group[i:i + 4]
            gd = []
            for s in chunk:
                g, d = scenario(s.name)
                gd.append((g._replace(**s.gait), d))
            stack = lambda *a: jnp.stack([jnp.asarray(x, jnp.float64) for x in a])  # noqa
            gaits = jax.tree_util.tree_map(stack, *[g for g, _ in gd])
            dists = jax.tree_util.tree_map(stack, *[d for _, d in gd])
            keys = jnp.stack([jax.random.PRNGKey(s.seed) for s in chunk])
            t0 = time.perf_counter()
            sims = jax.vmap(lambda k, g, d: S.simulate(k, g, d, sensors, T))(keys, gaits, dists)
            for j, s in enumerate(chunk):
                sim = jax.tree_util.tree_map(lambda a: a[j], sims)
                if not bool(np.all(np.asarray(sim.info["converged"]))):
                    print(f"warning: the simulator did not converge on {s.label}",
                          file=sys.stderr)
                synthetic.write_simulated(path[s.label], sim, s.name, s.seed)
            print(f"simulated {[s.label for s in chunk]} ({time.perf_counter() - t0:.0f} s)",
                  flush=True)
    return [str(path[s.label]) for s in specs]


def estimate(logs: list[io.Log], config: E.EstimatorConfig):
    """Filter the logs as ``jaxest filter`` does without a parameter file (each log's
    source preset, :func:`jaxest.pipeline.noise_for`)."""
    src = [pipeline.source_preset(lg) for lg in logs]
    steps = [pipeline.steps_from_log(lg, config) for lg in logs]
    params = [pipeline.params_from_log(lg, s, config) for lg, s in zip(logs, src)]
    ests = pipeline.estimate_steps(steps, params, pipeline.noise_for(src[0], config), config)
    return steps, params, ests


def contact_margin(config: E.EstimatorConfig, log: io.Log, steps, params, est,
                   by_plan: bool = False) -> float:
    """[m] The largest height of a foot above its (estimated) ground over the steps where it
    carries the robot: its force sensor reads more than a tenth of the robot's weight (the
    plan's stance where the log has no force sensors) (:func:`jaxest.biped.estimator.
    stance_gaps`, raw gaps): 0 when the model never loses a contact the robot has. Only for
    KON. ``by_plan``: over the plan's stance, as before 2026-12-25, where a foot that lands
    late after a push counts as lost while it is still in the air."""
    if config.model != "KON":
        return float("nan")
    x = jnp.asarray(est.mean)
    gaps = jax.vmap(lambda xx, u: E.stance_gaps(config, params, xx, u))(x, steps.u)
    gaps = np.asarray(gaps)  # (T, 4): V right, V left, S right, S left
    if not by_plan and log.ft_right_mask.any() and log.ft_left_mask.any():
        weight = float(params.biped.robot.m) * float(params.biped.robot.g)
        loaded = np.stack([log.ft_right_force[:, 2], log.ft_left_force[:, 2]], -1) > 0.1 * weight
    else:
        loaded = np.asarray(steps.u.swing) < 0.2
    stance = np.concatenate([loaded, loaded], axis=1)
    return float(np.max(np.where(stance, gaps, 0.0)))


def drift(log: io.Log, mean: np.ndarray, index: int, window: float = 2.0) -> float:
    """[m] |mean error over the last ``window`` s - mean error over the first|, of state
    ``index`` (a height): what a slow drift would make of it."""
    truth = np.concatenate([np.asarray(log.truth.x_V), np.asarray(log.truth.x_S)], axis=1)
    e = np.asarray(mean)[:, index] - truth[:, index]
    n = int(round(window / float(np.median(log.dt))))
    return float(abs(np.mean(e[-n:]) - np.mean(e[:n])))


TARGETS = {
    "dz": "flat floor: RMSE(dz) <= 0.3 x RMS(true dz), both planes",
    "board": "board: z RMSE <= 5 mm, peak <= 15 mm, horizontal velocity RMSE <= 0.05 m/s",
    "parameters": "parameter errors: z RMSE <= 5 mm, horizontal velocity RMSE <= 0.05 m/s, "
                  "no drift (<= 5 mm), contact kept",
    "pushes": "pushes: the model keeps contact (margin <= 5 mm), no reset",
    "dphi": "no regression: RMSE(dphi) <= 0.6 x raw gyro, lag <= 15 ms",
    "z_flat": "no regression: flat-floor z RMSE <= 1 mm",
    "phi": "no regression: RMSE(phi) <= raw IMU angle",
}


def check(spec: Spec, row: dict) -> dict[str, bool]:
    """Which targets this log meets (only those that apply to its kind)."""
    c = row["compare"]
    both = lambda f: all(f(p) for p in "VS")  # noqa: E731
    vel = {"V": "dy_V", "S": "dx_S"}
    out = {}
    flat = spec.kind in ("flat", "variant")
    if flat:
        out["dz"] = both(lambda p: c[f"dz_{p}"]["rmse"] <= 0.3 * c[f"dz_{p}"]["truth_rms"])
        out["z_flat"] = both(lambda p: c[f"z_{p}"]["rmse"] <= 1e-3)
    if spec.kind == "board":
        out["board"] = both(lambda p: c[f"z_{p}"]["rmse"] <= 5e-3 and c[f"z_{p}"]["peak"]
                            <= 15e-3 and c[vel[p]]["rmse"] <= 0.05)
    if spec.kind == "parameters":
        out["parameters"] = (both(lambda p: c[f"z_{p}"]["rmse"] <= 5e-3
                                  and c[vel[p]]["rmse"] <= 0.05)
                             and max(row["drift_z"]) <= 5e-3 and row["contact_margin"] <= 5e-3)
    if spec.name.startswith("push"):
        out["pushes"] = row["contact_margin"] <= 5e-3 and row["resets"] == 0
    out["dphi"] = both(lambda p: c[f"dphi_{p}"]["rmse"] <= 0.6 * c[f"dphi_{p}"]["reference_rmse"]
                       and c[f"dphi_{p}"]["lag"] <= 0.015)
    out["phi"] = both(lambda p: c[f"phi_{p}"]["rmse"] <= c[f"phi_{p}"]["reference_rmse"])
    return out


def run(specs, duration: float, out: Path) -> dict:
    paths = simulate_all(out / "logs", specs, duration)
    logs = [io.read_log(p) for p in paths]
    refs = [evaluation.reference(lg) for lg in logs]
    results: dict = {"duration_s": duration, "logs": {}, "machine": _machine()}
    for label, config in (("default", E.EstimatorConfig()), ("thesis", E.EstimatorConfig.thesis())):
        t0 = time.perf_counter()
        steps, params, ests = estimate(logs, config)
        seconds = time.perf_counter() - t0
        for spec, lg, st, pr, est, ref in zip(specs, logs, steps, params, ests, refs):
            row = {"compare": evaluation.compare(lg, est.mean, est.com_position,
                                                 est.com_velocity, ref),
                   "drift_z": [drift(lg, est.mean, 1), drift(lg, est.mean, 7)],
                   "resets": int(np.sum(est.reset)),
                   "health": pipeline.health_text(est, lg),
                   "contact_margin": contact_margin(config, lg, st, pr, est),
                   "contact_margin_plan": contact_margin(config, lg, st, pr, est, by_plan=True)}
            row["targets"] = check(spec, row)
            results["logs"].setdefault(spec.label, {"kind": spec.kind})[label] = row
        results[f"seconds_{label}"] = seconds
        print(f"{label}: filtered {len(logs)} logs in {seconds:.0f} s", flush=True)
    out.mkdir(parents=True, exist_ok=True)
    (out / "robustness.json").write_text(json.dumps(results, indent=1))
    print(tables(results))
    return results


def _machine() -> str:
    import platform

    return f"{platform.machine()}, {jax.devices()[0].platform}, jax {jax.__version__}"


def tables(results: dict) -> str:
    """The README's tables: per log the main figures of both estimators, then the targets."""
    return log_table(results) + "\n\n" + target_table(results)


def log_table(results: dict) -> str:
    """Per log and estimator: the vertical velocity's RMSE over the true RMS, the heights'
    RMSE and peak, the horizontal velocities' RMSE, the rates' and inclinations' RMSE over the
    raw IMU's, the rates' lag and the contact margin."""
    lines = ["| log | estimator | dz_V / true | dz_S / true | z_V RMSE [mm] | z_S RMSE [mm] | "
             "z peak [mm] | dy_V [mm/s] | dx_S [mm/s] | dphi / raw gyro (V, S) | lag [ms] | "
             "phi / raw IMU (V, S) | contact margin [mm] |",
             "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: "
             "| ---: |"]
    for name, entry in results["logs"].items():
        for label in ("default", "thesis"):
            r = entry[label]
            c = r["compare"]
            f = lambda s: c[s]["rmse"] / c[s]["truth_rms"]  # noqa: E731
            g = lambda s: c[s]["rmse"] / c[s]["reference_rmse"]  # noqa: E731
            lines.append(
                f"| {name} | {label} | {f('dz_V'):.2f} | {f('dz_S'):.2f} | "
                f"{1e3 * c['z_V']['rmse']:.2f} | {1e3 * c['z_S']['rmse']:.2f} | "
                f"{1e3 * max(c['z_V']['peak'], c['z_S']['peak']):.1f} | "
                f"{1e3 * c['dy_V']['rmse']:.2f} | {1e3 * c['dx_S']['rmse']:.2f} | "
                f"{g('dphi_V'):.2f}, {g('dphi_S'):.2f} | "
                f"{1e3 * max(c['dphi_V']['lag'], c['dphi_S']['lag']):.0f} | "
                f"{g('phi_V'):.2f}, {g('phi_S'):.2f} | {1e3 * r['contact_margin']:.1f} |")
    return "\n".join(lines)


def target_table(results: dict) -> str:
    """Per target of :data:`TARGETS`: how many logs each estimator meets it on."""
    lines = ["| target | default: logs meeting it | thesis: logs meeting it |",
             "| --- | ---: | ---: |"]
    for key, text in TARGETS.items():
        cells = []
        for label in ("default", "thesis"):
            hits = [e[label]["targets"][key] for e in results["logs"].values()
                    if key in e[label]["targets"]]
            cells.append(f"{sum(hits)} of {len(hits)}")
        lines.append(f"| {text} | {cells[0]} | {cells[1]} |")
    return "\n".join(lines)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="bench-robust", type=Path)
    ap.add_argument("--quick", action="store_true", help="8 s logs of 3 scenarios (smoke run)")
    ap.add_argument("--set", default="first", choices=tuple(SETS),
                    help="the held-out set: first (seeds 901-918), second (921-938) "
                         "or third (941-958)")
    args = ap.parse_args(argv)
    specs, duration = (QUICK, 8.0) if args.quick else (SETS[args.set], DURATION)
    return run(specs, duration, args.out)


if __name__ == "__main__":
    main()
