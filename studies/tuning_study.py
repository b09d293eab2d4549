"""Tuned versus hand-tuned: fit Q on simulated logs, judge it on other logs.

    python -m studies.tuning_study [--out study] [--estimator robust|thesis]
                                   [--objectives truth,nll] [--confirm] [--fit-r auto]
                                   [--no-vibration] [--imu-mode mask] [--imu-notch auto]
                                   [--meas ACC] [--train-add SCENARIO:SEED]
                                   [--model-uncertainty NAME=F,..] [--external-force]
                                   [--final] [--reuse] [--quick]

1. Simulates a training set and a separate test set with :mod:`jaxest.sim.simulate`
   (other seeds, and scenarios the training set does not have: a harder push, the board,
   wrong mass, wrong contact); logs are cached as MCAP files under ``OUT/logs``.
2. Fits, from the thesis's SIM presets (tables F.5/F.6), the estimator's diagonal Q per
   plane (with ``--model-params c_cont,d_cont`` also multipliers on the contact stiffness
   and damping; the default fits what ``jaxest tune`` fits by default, the noise) by Adam
   through the filter, and R for the objectives named in ``--fit-r`` (default ``auto``,
   ``jaxest tune``'s own choice, :func:`tuning.cli.default_fit_r`: the likelihoods under the
   thesis's z_full/z_acc, whose R the thesis set by hand; under the default estimator's IMU
   model R is the sensors' level and stays). The truth objective's RMSE cannot tell a joint
   scaling of Q, R and P0 (the estimate does not change), so fitting R only adds freedom to
   overfit; it keeps the presets' R. Per objective:
   * ``nll``: the innovation likelihood alone (no truth: what a user does on real logs);
   * ``nll_all``: the estimate-aware likelihood of every component (no truth either);
   * ``truth``: the mean over phi, dphi, z and the horizontal velocity of each plane of the
     RMSE against ``/truth`` divided by the presets' RMSE on the training set (the score
     below, on the training logs), plus a small NEES calibration term.
3. Filters the test set with the presets and with each fitted file (KON, z_full, implicit
   Euler with Newton: the estimator's defaults, or the ``--meas``, ``--imu-mode`` and
   ``--imu-notch`` chosen for the fits; ``presets+`` is then the presets in that
   configuration) and prints the RMSE ratios to the presets;
   with ``--confirm`` also the confirmation set (:data:`CONFIRM`), with ``--final`` the final
   hold-out set (:data:`FINAL`).

The score is the issue's: for phi, dphi, z and the horizontal velocity, the RMSE over the
test set (all logs pooled) averaged over the two planes and divided by the presets'; then
the mean of the four ratios. Below 0.7 means at least 30 % better. Everything it prints is
written to ``OUT/study.json``, the fitted files to ``OUT/tuned_*.json``, the loss curves to
``OUT/loss.png``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Sequence, cast

import numpy as np

import jaxest  # noqa: F401  (float64)
from jaxest import evaluation, io, pipeline, synthetic
from jaxest.biped import estimator as E
from tuning.cli import GRADIENTS, TuneOptions, parse_uncertainty, tune_command

TRAIN: tuple[tuple[str, int], ...] = (
    ("walk", 101), ("step_in_place", 103), ("curve", 104), ("push_x_50", 105),
    ("push_y_75", 106), ("mass_0.9", 109), ("inertia_0.75", 110), ("contact_1.2", 111),
)
"""(scenario, seed) of the training logs: the gaits and pushes, and three parameter errors
(the other sign of those in the test set), so that the fitted Q also covers model error."""

TEST: tuple[tuple[str, int], ...] = (
    ("walk", 201), ("curve", 202), ("step_in_place", 203), ("push_x_100", 204),
    ("board", 205), ("mass_1.1", 206), ("contact_0.8", 207), ("inertia_2", 208),
)
"""(scenario, seed) of the test logs: other seeds, and four scenarios not trained on."""

CONFIRM: tuple[tuple[str, int], ...] = (
    ("walk", 301), ("curve", 302), ("step_in_place", 303), ("push_y_100", 304),
    ("mass_0.8", 305), ("inertia_0.5", 306), ("contact_1.5", 307), ("inertia_1.5", 308),
)
"""(scenario, seed) of the confirmation logs (``--confirm``): fixed after the study's design
choices had been made on the test set, to check them on logs that influenced none of them
(a lateral push, and parameter errors of other sizes)."""

FINAL: tuple[tuple[str, int], ...] = (
    ("walk", 401), ("curve", 402), ("step_in_place", 403), ("push_x_75", 404),
    ("push_y_100", 405), ("mass_1.2", 406), ("inertia_1.25", 407), ("contact_0.7", 408),
)
"""(scenario, seed) of the final hold-out logs (``--final``, 6 s each): fixed after every
design choice had been made on the test and confirmation sets, and long enough for the
pushes, which start at 4.0 s (the 2 s and 4 s logs of the other sets end before them)."""

QUANTITIES: dict[str, tuple[str, str]] = {
    "phi": ("phi_V", "phi_S"), "dphi": ("dphi_V", "dphi_S"),
    "z": ("z_V", "z_S"), "dz": ("dz_V", "dz_S"), "v": ("dy_V", "dx_S"),
}
"""The scored quantities and their per-plane entries in :func:`jaxest.pipeline.truth_errors`
(v: the horizontal velocity). The vertical velocity dz joined the score with jaxest's own
estimator; the rows of the thesis-era study (README) scored the other four."""

def simulate_set(folder: Path, specs: Sequence[tuple[str, int]], duration: float,
                 vibration: bool = True) -> list[str]:
    """Simulate each (scenario, seed) for ``duration`` [s] into ``folder`` (kept if present);
    ``vibration=False``: the IMU without its structural vibration."""
    from jaxest.sim import simulate

    folder.mkdir(parents=True, exist_ok=True)
    sensors = None if vibration else simulate.SensorParams(vib_gyro=0.0, vib_acc=0.0)
    paths = []
    for name, seed in specs:
        path = folder / f"{name}_{seed}_{duration:g}s{'' if vibration else '_novib'}.mcap"
        if not path.exists():
            sim = simulate.simulate_scenario(name, seed, duration, sensors=sensors)
            synthetic.write_simulated(path, sim, name, seed)
        paths.append(str(path))
    return paths


def filter_errors(logs: Sequence[io.Log], config: E.EstimatorConfig,
                  tuned: dict | None = None) -> dict[str, pipeline.Errors]:
    """Errors versus truth per log (``{path: Errors}``: every state, the estimate's and the
    trivial reference's, :func:`jaxest.pipeline.truth_errors`) of the filter with the SIM
    presets (``tuned=None``) or a tuned file's parameters, all logs filtered as one batch."""
    steps = [pipeline.steps_from_log(lg, config) for lg in logs]
    params = [pipeline.params_from_log(lg, "SIM", config, tuned) for lg in logs]
    ests = pipeline.estimate_steps(steps, params, pipeline.noise_for("SIM", config, tuned),
                                   config)
    # the logs have /truth (score_set reads them with require_truth=True): never None
    return {lg.path: cast(pipeline.Errors, pipeline.truth_errors(e, s, lg))
            for e, s, lg in zip(ests, steps, logs)}


def pooled(errors: dict[str, dict[str, float]]) -> dict[str, float]:
    """RMSE over all logs together (the logs have equal lengths: the root mean square)."""
    entries = next(iter(errors.values())).keys()
    return {k: float(np.sqrt(np.mean([e[k] ** 2 for e in errors.values()]))) for k in entries}


def ratios(errors: dict[str, float], reference: dict[str, float]) -> dict[str, float]:
    """Per quantity: the mean over the two planes of RMSE / the reference's; and ``score``,
    the mean of the four."""
    out = {q: float(np.mean([errors[k] / reference[k] for k in ks]))
           for q, ks in QUANTITIES.items()}
    out["score"] = float(np.mean(list(out.values())))
    return out


def score_set(paths: Sequence[str], tuned: dict[str, dict], config: E.EstimatorConfig,
              label: str = "test", tuned_config: E.EstimatorConfig | None = None) -> dict:
    """Filter ``paths`` with the presets and each tuned file, print and return the ratios:
    ``{"presets_rmse", "ratios", "per_log_score", "rmse"}`` (pooled over the logs).

    With a ``tuned_config`` other than ``config``, the row ``presets+`` is the presets' noise
    in the tuned estimators' configuration: what the configuration does without the fit."""
    logs = [io.read_log(p, require_truth=True) for p in paths]  # read once, filtered often
    errors = {"presets": filter_errors(logs, config)}
    if tuned_config is not None and tuned_config != config:
        errors["presets+"] = filter_errors(logs, tuned_config)
    errors.update({k: filter_errors(logs, tuned_config or config, t) for k, t in tuned.items()})
    results = {k: {p: e.filter for p, e in v.items()} for k, v in errors.items()}
    reference = pooled({p: e.reference for p, e in errors["presets"].items()})
    base = pooled(results["presets"])
    table = {k: ratios(pooled(v), base) for k, v in results.items()}
    per_log = {k: {Path(p).stem: ratios(e, results["presets"][p])["score"]
                   for p, e in v.items()} for k, v in results.items() if k != "presets"}
    print(f"\n{label.capitalize()} set, RMSE / the SIM presets' ({', '.join(QUANTITIES)} "
          "averaged over the planes):")
    print(f"  {'':<10}" + "".join(f"{q:>9}" for q in (*QUANTITIES, "score")))
    for k, r in table.items():
        print(f"  {k:<10}" + "".join(f"{r[q]:>9.3f}" for q in (*QUANTITIES, "score")))
    print(f"Score per {label} log:")
    for k, scores in per_log.items():
        print(f"  {k:<6} " + "  ".join(f"{n.rsplit('_', 2)[0]} {s:.2f}" for n, s in scores.items()))
    rmse = {k: pooled(v) for k, v in results.items()}
    print(f"Every state, RMSE pooled over the {label} logs (the reference: "
          "jaxest.evaluation.REFERENCES):")
    print(f"  {'state':<8}{'reference':>11}" + "".join(f"{k:>11}" for k in rmse))
    for state in evaluation.STATES:
        print(f"  {state:<8}{reference[state]:>11.3g}"
              + "".join(f"{rmse[k][state]:>11.3g}" for k in rmse))
    return {"presets_rmse": base, "ratios": table, "per_log_score": per_log,
            "rmse": rmse, "reference_rmse": reference}


def fit_one(objective: str, train: Sequence[str], steps: int, lr: float, out: Path,
            batch_size: int | None = None, model_params: Sequence[str] = (),
            remat_chunk: int | None = 250, **options) -> None:
    """``jaxest tune`` on ``train`` with ``objective``, writing ``out``: diagonal Q per plane
    from the SIM presets and multipliers of ``model_params``; ``options`` go to
    :class:`tuning.cli.TuneOptions` as they are (``fit_r``, ``imu_mode``, ``imu_notch``,
    ``meas``, ``external_force``, ``model_uncertainty``)."""
    rc = tune_command(list(train), str(out), TuneOptions(
        objective=objective, steps=steps, lr=lr, batch_size=batch_size,
        remat_chunk=remat_chunk, warmup=5, model_params=tuple(model_params), **options))
    if rc != 0:
        raise SystemExit(f"jaxest tune failed with exit code {rc}")


def plot_losses(fits: dict[str, dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(fits), figsize=(5 * len(fits), 3.5), squeeze=False)
    for ax, (name, f) in zip(axes[0], fits.items()):
        ax.plot(f["train_loss_curve"])
        ax.set_title(f"objective {name}")
        ax.set_xlabel("optimiser step")
        ax.set_ylabel("training loss")
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: Sequence[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=Path("study"))
    ap.add_argument("--steps", type=int, default=60, help="optimiser steps per objective")
    ap.add_argument("--lr", type=float, default=0.25, help="Adam peak learning rate (log scale)")
    ap.add_argument("--batch-size", type=int, default=4, help="training logs per step")
    ap.add_argument("--train-duration", type=float, default=2.0, help="[s] per training log")
    ap.add_argument("--test-duration", type=float, default=4.0, help="[s] per test log")
    ap.add_argument("--objectives", default="truth,nll")
    ap.add_argument("--model-params", default="",
                    help="model parameters fitted as multipliers too, e.g. c_cont,d_cont "
                         "(default: none, Q and R only, as jaxest tune)")
    ap.add_argument("--gradient", default="auto", choices=GRADIENTS,
                    help="the fits' gradient, as jaxest tune --gradient (default auto: the "
                         "EKF's affine stand-in where it can follow the options, else exact)")
    ap.add_argument("--fit-r", default="auto",
                    help="objectives (comma-separated) that fit R too; the others keep the "
                         "presets' R ('' none; auto: jaxest tune's default, "
                         "tuning.cli.default_fit_r: the likelihoods under the thesis's "
                         "z_full/z_acc only)")
    ap.add_argument("--no-vibration", action="store_true",
                    help="simulate the IMU without structural vibration (a diagnosis run)")
    ap.add_argument("--estimator", default="robust", choices=tuple(E.ESTIMATORS),
                    help="the estimator whose presets are the baseline and which is fitted "
                         "(robust: jaxest's default; thesis: the thesis's configuration)")
    ap.add_argument("--imu-mode", default=None, choices=("hold", "mask"),
                    help="IMU use of the tuned estimators (default: the estimator's; the "
                         "presets keep the estimator's own)")
    ap.add_argument("--meas", default=None, choices=("FULL", "ACC", "IMU"),
                    help="measurement model of the tuned estimators (default: the "
                         "estimator's); under z_acc and IMU every component is sensor data, "
                         "so the likelihood scores and fits all of R")
    ap.add_argument("--external-force", default=None, action=argparse.BooleanOptionalAction,
                    help="the tuned estimators carry the thesis's external-force states (ch. 5)"
                         " (default: the estimator's)")
    ap.add_argument("--imu-notch", default=None,
                    help="off, 'auto' or frequencies '18,31,52' Hz: whether the tuned "
                         "estimators notch the IMU's resonances (jaxest.core.notch; default: "
                         "the estimator's)")
    ap.add_argument("--train-add", action="append", default=[], metavar="SCENARIO:SEED",
                    help="another training log (repeatable), e.g. inertia_1.5:112")
    ap.add_argument("--model-uncertainty", default="",
                    help="NAME=FACTOR,... e.g. theta_V=2,theta_S=2: the fits also filter every "
                         "training log with each parameter times FACTOR and 1/FACTOR")
    ap.add_argument("--confirm", action="store_true",
                    help="also score the fits on the confirmation logs (CONFIRM)")
    ap.add_argument("--final", action="store_true",
                    help="also score the fits on the final hold-out logs (FINAL, 6 s)")
    ap.add_argument("--final-duration", type=float, default=6.0, help="[s] per final log")
    ap.add_argument("--reuse", action="store_true",
                    help="use OUT/tuned_<objective>.json where it exists instead of fitting")
    ap.add_argument("--quick", action="store_true",
                    help="4 training logs of 1.5 s, 10 steps: a smoke run")
    a = ap.parse_args(argv)
    train_specs, test_specs = TRAIN, TEST
    for spec in a.train_add:
        name, _, seed = spec.partition(":")
        if not seed.isdigit():
            ap.error(f"--train-add {spec!r}: expected SCENARIO:SEED, e.g. inertia_1.5:112")
        train_specs += ((name, int(seed)),)
    if a.quick:
        train_specs, a.train_duration, a.steps = TRAIN[:4], 1.5, 10
    config = E.ESTIMATORS[a.estimator]
    t0 = time.perf_counter()
    vib = not a.no_vibration
    train = simulate_set(a.out / "logs", train_specs, a.train_duration, vib)
    test = simulate_set(a.out / "logs", test_specs, a.test_duration, vib)
    t_sim = time.perf_counter() - t0
    print(f"{len(train)} training and {len(test)} test logs ({t_sim:.0f} s)")

    # the tuned estimators' configuration, as tune_command spells it
    est_options = dict(estimator=a.estimator, meas=a.meas, imu_mode=a.imu_mode,
                       imu_notch=a.imu_notch, external_force=a.external_force)
    uncertainty = parse_uncertainty([u for u in a.model_uncertainty.split(",") if u])
    fits, tuned = {}, {}
    for name in a.objectives.split(","):
        path = a.out / f"tuned_{name}.json"
        if not (a.reuse and path.exists()):
            fit_one(name, train, a.steps, a.lr, path, a.batch_size,
                    [m for m in a.model_params.split(",") if m],
                    fit_r=None if a.fit_r == "auto" else name in a.fit_r.split(","),
                    model_uncertainty=uncertainty, gradient=a.gradient,
                    **est_options)
        tuned[name] = pipeline.load_params(path)
        fits[name] = tuned[name]["fitted_on"]
    for k, f in fits.items():
        print(f"  fit {k}: {len(train)} logs, minibatches of {a.batch_size}, first step "
              f"{f['first_step_seconds']:.1f} s (compilation), then "
              f"{f['seconds_per_step']:.2f} s/step")

    sets = {"test": test}
    if a.confirm:
        sets["confirm"] = simulate_set(a.out / "logs", CONFIRM, a.test_duration, vib)
    if a.final:
        sets["final"] = simulate_set(a.out / "logs", FINAL, a.final_duration, vib)
    tuned_config = pipeline.estimator_config(**est_options)
    scored = {k: score_set(paths, tuned, config, k, tuned_config) for k, paths in sets.items()}
    summary = {"train": train, **sets, "steps": a.steps, "lr": a.lr, "vibration": vib,
               "estimator": a.estimator,
               "fit_r": a.fit_r, "imu_mode": a.imu_mode, "imu_notch": a.imu_notch,
               "meas": a.meas, "model_uncertainty": a.model_uncertainty,
               "external_force": a.external_force,
               "batch_size": a.batch_size, "model_params": a.model_params,
               "gradient": a.gradient,
               **scored["test"], "sets": scored, "fits": fits, "simulation_seconds": t_sim}
    io.write_json(a.out / "study.json", summary)
    plot_losses(fits, a.out / "loss.png")
    print(f"wrote {a.out / 'study.json'} and {a.out / 'loss.png'}")
    return summary


if __name__ == "__main__":
    main()
