"""The ``jaxest`` commands on logs and estimates: ``filter`` (the batch of logs, with
Ctrl-C), ``plot``, ``evaluate`` (errors against the truth) and ``tune`` (tuning's command
line, :mod:`tuning.cli`). Registered on the app by :mod:`jaxest.cli`.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import TYPE_CHECKING, List, Optional

import typer

from jaxest.cli.common import (
    ESTIMATOR_HELP,
    EXIT_BAD_INPUT,
    FT_STANCE_HELP,
    SOLVER_HELP,
    EstimatorChoice,
    ExportChoice,
    GradientChoice,
    ImuModeChoice,
    KindChoice,
    MeasChoice,
    ModelChoice,
    ObjectiveChoice,
    PresetChoice,
    SolverChoice,
    _error,
    _estimator_config,
    _load_params,
    _progress,
    _warn,
)
from jaxest.cli.interrupt import INTERRUPTED_MESSAGE, _ctrl_c_exits_130, _interruptible

if TYPE_CHECKING:
    from jaxest.biped.estimator import EstimatorConfig


@_ctrl_c_exits_130
def filter_cmd(
    logs: List[Path] = typer.Argument(..., help="Input MCAP logs (LOG_FORMAT.md). Logs are filtered batch_size at a time as one vmap batch."),
    out: Path = typer.Option(..., "--out", "-o", help="Output: a .mcap file for one log, else a folder (each output keeps its log's file name)."),
    estimator: Optional[EstimatorChoice] = typer.Option(None, help=ESTIMATOR_HELP),
    model: Optional[ModelChoice] = typer.Option(None, help="KON: modelled ground contact (both estimators); KMS: driven by the ankle force sensors (thesis sec. 2.2)."),
    meas: Optional[MeasChoice] = typer.Option(None, help="IMU: the IMU's inclinations, rates and COM accelerations as measured (robust); FULL: integrated IMU accelerations (eq. 3.34-3.37, thesis); ACC: accelerations of T's origin (eq. 3.29)."),
    preset: Optional[PresetChoice] = typer.Option(None, help="Source column of the thesis's tables F.5-F.7 (Q and R of its measurement models, P0 of all); default: the log's source (sim or real)."),
    params: Optional[Path] = typer.Option(None, help="Tuned parameters (JSON from `jaxest tune`) instead of the presets; also the estimator settings it was fitted with."),
    smooth: bool = typer.Option(False, "--smooth", help="Also run the RTS smoother and write /smoothed."),
    theta: Optional[float] = typer.Option(None, help="Theta method of the prediction: 0 explicit Euler (thesis's table F.3), 0.5 trapezoid, 1 implicit Euler with Newton (both estimators' default)."),
    solver: Optional[SolverChoice] = typer.Option(None, help=SOLVER_HELP),
    imu_mode: Optional[ImuModeChoice] = typer.Option(None, help="hold: re-use each IMU sample at every step until the next (both estimators), for at most 0.1 s; mask: use each sample once."),
    imu_notch: Optional[str] = typer.Option(None, help="Notch the IMU's structural resonances ahead of the filter: 'off' (thesis), 'auto' (robust: found per log), or frequencies '18,31,52' [Hz]."),
    external_force: Optional[bool] = typer.Option(None, "--external-force/--no-external-force", help="Estimate an unknown horizontal force at the COM (thesis ch. 5 extension; on in robust)."),
    ft_stance: Optional[bool] = typer.Option(None, "--ft-stance/--no-ft-stance", help=FT_STANCE_HELP),
    reset: bool = typer.Option(False, help="Reset x and P when the COM height becomes implausible (thesis ch. 5 extension) or the filter diverges (non-finite state, covariance not positive definite)."),
    chunk: int = typer.Option(1024, help="Steps per compiled chunk (memory per log ~ chunk x 12 x 12 floats; default jaxest.pipeline.CHUNK)."),
    batch_size: int = typer.Option(8, min=1, help="Logs read, filtered and written at a time (memory ~ batch_size logs)."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Filter every log again, even when its output is up to date (by default a complete output made from the same input with the same settings is kept: an interrupted run resumes)."),
    report: Optional[Path] = typer.Option(None, help="Write a JSON report of every log's outcome here (updated after every batch)."),
    export: Optional[ExportChoice] = typer.Option(None, help="Also write each estimate as a table beside its output (est.mcap -> est.csv or est.parquet): the columns of jaxest.load_estimate, time index t [s]."),
) -> None:
    """Filter logs with the thesis's EKF and write /estimate per LOG_FORMAT.md.

    A log that is refused or fails is reported and the others are still done; a summary ends
    the run. Outputs are written atomically, and a rerun skips logs whose output is complete
    and up to date, so an interrupted batch resumes without redoing finished logs.
    """
    from jaxest import batch

    if len(logs) > 1 and out.suffix == ".mcap":
        raise typer.BadParameter("with several logs, --out must be a folder", param_hint="--out")
    tuned = _load_params(params)
    config = _estimator_config(estimator, tuned, model=model, meas=meas, theta=theta,
                               solver=solver, imu_mode=imu_mode, imu_notch=imu_notch,
                               external_force=external_force, reset=reset, ft_stance=ft_stance,
                               params_path=params)
    settings = batch.Settings(config=config, preset=preset.value if preset else None,
                              tuned=tuned, smooth=smooth, chunk=chunk, batch_size=batch_size,
                              export=export.value if export else None)
    t0 = time.perf_counter()
    try:
        batch.plan_outputs(logs, out)
    except ValueError as exc:
        raise typer.BadParameter(str(exc), param_hint="--out")
    stop = batch.Stop()
    batch.return_large_blocks()  # a lower peak memory (its docstring)
    with _progress() as bar:
        every = bar.add_task("logs", total=len(logs))  # its ETA is the whole batch's
        task = bar.add_task("reading", total=1)

        def progress(what: str, done: int, total: int) -> None:
            bar.update(task, description=what, completed=done, total=total)

        def interrupted() -> None:
            bar.stop()
            typer.echo(INTERRUPTED_MESSAGE, err=True)

        # a KeyboardInterrupt raised inside the batch: _ctrl_c_exits_130, after the display
        outcomes = _interruptible(lambda: batch.run_batch(
            logs, out, settings, overwrite=overwrite, report=report,
            echo=typer.echo, warn=_warn, error=_error, progress=progress,
            on_outcome=lambda _o: bar.advance(every), stop=stop), stop, interrupted)
    for line in batch.summary_lines(outcomes, time.perf_counter() - t0):
        typer.echo(line)
    code = batch.exit_code(outcomes)
    if code:
        raise typer.Exit(code)


def plot(
    estimate: Path = typer.Argument(..., help="An estimate file written by `jaxest filter`."),
    out: Path = typer.Option(..., "--out", "-o", help="The figure (PNG)."),
    log: Optional[Path] = typer.Option(None, "--log", help="The input log: adds the measured IMU signals and truth."),
) -> None:
    """Plot an estimate the way the thesis does: inclination and rate versus the IMU (with the
    estimate's phase lag), trace(P), COM height and horizontal COM; truth where present."""
    from jaxest import io, plots

    try:
        lags = plots.plot_estimate(estimate, out, log)
    except (io.LogFormatError, OSError) as exc:
        _error(f"error: {exc}")
        raise typer.Exit(EXIT_BAD_INPUT)
    for plane, lag in lags.items():
        typer.echo(f"phase lag of dphi_{plane} behind the IMU: {1e3 * lag:.0f} ms")
    typer.echo(f"plot written: {out}")


def evaluate(
    logs: List[Path] = typer.Argument(..., help="Logs with /truth (e.g. data/*.mcap)."),
    estimator: Optional[EstimatorChoice] = typer.Option(None, help=ESTIMATOR_HELP),
    model: Optional[ModelChoice] = typer.Option(None, help="KON or KMS."),
    meas: Optional[MeasChoice] = typer.Option(None, help="IMU, FULL or ACC."),
    params: Optional[Path] = typer.Option(None, help="Tuned parameters (JSON) instead of the presets."),
    theta: Optional[float] = typer.Option(None, help="Theta method of the prediction (0 = the thesis's explicit Euler)."),
    solver: Optional[SolverChoice] = typer.Option(None, help=SOLVER_HELP),
    imu_mode: Optional[ImuModeChoice] = typer.Option(None, help="hold or mask."),
    imu_notch: Optional[str] = typer.Option(None, help="off, auto or '18,31,52' [Hz]."),
    external_force: Optional[bool] = typer.Option(None, "--external-force/--no-external-force", help="The thesis's external-force states."),
    ft_stance: Optional[bool] = typer.Option(None, "--ft-stance/--no-ft-stance", help=FT_STANCE_HELP),
    json_out: Optional[Path] = typer.Option(None, "--json", help="Also write every figure to this JSON file: per log and state the RMSE, peak, the reference's RMSE and kind, the true RMS, the rates' lags."),
) -> None:
    """Print every state's errors versus truth, each beside a trivial reference.

    For both planes' six states and the COM position and velocity: the estimate's RMSE and
    peak error, the RMSE of the honest baseline that needs no filter (the raw IMU for the
    angles and rates, zero for the heights and velocities, the plan's odometry for the
    horizontal positions and the COM), their ratio and the RMS of the true value.
    """
    import json

    from jaxest import evaluation, io, pipeline
    from jaxest.biped import estimator as E

    tuned = _load_params(params)
    config = _estimator_config(estimator, tuned, model=model, meas=meas, theta=theta,
                               solver=solver, imu_mode=imu_mode, imu_notch=imu_notch,
                               external_force=external_force, ft_stance=ft_stance,
                               params_path=params)
    loaded = []
    for path in logs:
        try:
            loaded.append(pipeline.read_log_for(path, config, require_truth=True))
        except (io.LogFormatError, OSError) as exc:
            _error(f"error: {exc}")
    if not loaded:
        raise typer.Exit(EXIT_BAD_INPUT)
    name = "tuned " + str(params) if params else "presets"
    typer.echo(f"estimator: {json.dumps(_describe(config))}, {name}; units SI (rad, m, s)")
    typer.echo("")
    results = {}
    with _progress() as bar:
        task = bar.add_task("evaluating (the first log compiles)", total=len(loaded))
        for lg in loaded:
            source = pipeline.source_preset(lg)
            steps = pipeline.steps_from_log(lg, config)
            est = pipeline.estimate_steps(
                [steps], [pipeline.params_from_log(lg, source, config, tuned)],
                pipeline.noise_for(source, config, tuned), config)[0]
            table = evaluation.compare(lg, est.mean, est.com_position, est.com_velocity)
            assert table is not None  # the logs are read with require_truth=True
            results[Path(lg.path).name] = table
            bar.update(task, advance=1, description="evaluating")
    typer.echo(evaluation.markdown(results))
    if json_out is not None:
        io.write_json(json_out, {"estimator": E.config_to_dict(config), "parameters": name,
                                 "logs": results})
        typer.echo(f"\nwrote {json_out}")
    if len(loaded) < len(logs):
        raise typer.Exit(EXIT_BAD_INPUT)


def _describe(config: "EstimatorConfig") -> dict:
    """The settings worth printing: the named estimator it equals or derives from, and what
    differs from it."""
    from jaxest.biped import estimator as E

    d = E.config_to_dict(config)
    base = E.config_to_dict(E.ESTIMATORS[d["estimator"]])
    return {"estimator": d["estimator"], **{k: v for k, v in d.items() if base.get(k) != v}}


def tune(
    logs: List[Path] = typer.Argument(..., help="Training logs (MCAP, LOG_FORMAT.md)."),
    out: Path = typer.Option(..., "--out", "-o", help="Tuned parameters (versioned JSON) for `jaxest filter --params`."),
    estimator: EstimatorChoice = typer.Option(EstimatorChoice.robust, help="The estimator to fit (robust, jaxest's default, or thesis); the options below change single settings of it. Recorded in the file; `jaxest filter --params` uses it."),
    model: Optional[ModelChoice] = typer.Option(None, help="KON or KMS."),
    meas: Optional[MeasChoice] = typer.Option(None, help="IMU, FULL or ACC."),
    objective: ObjectiveChoice = typer.Option(ObjectiveChoice.nll, help="nll: innovation likelihood of the sensor components of z (under FULL the IMU's inclinations and rates; under IMU and ACC all of the IMU's) (no truth needed); nll_all: of every component of z, with the covariance that z_full's integrated heights and velocities have (no truth needed); truth: mean RMSE of phi, z, dphi and v per plane relative to the presets' on the training logs, plus a small NEES term (synthetic logs); rate: smooth rate trend with small phase lag."),
    steps: int = typer.Option(200, help="Optimisation steps (Adam)."),
    val: Optional[List[Path]] = typer.Option(None, "--val", help="Validation logs (early stopping, best-parameter choice)."),
    lr: float = typer.Option(0.05, help="Peak learning rate (log-parameters)."),
    batch_size: Optional[int] = typer.Option(None, help="Logs per minibatch (default: all)."),
    seed: int = typer.Option(0, help="Seed of the minibatch order."),
    checkpoint: Optional[Path] = typer.Option(None, help="Write a resumable checkpoint here."),
    resume: Optional[Path] = typer.Option(None, help="Resume from a checkpoint."),
    gradient: GradientChoice = typer.Option(GradientChoice.auto, help="auto: linearized where it can run these options, else exact (with --model-param); exact; frozen: the EKF's Jacobians held fixed in the gradient (no second derivatives of the model; an approximation, 2-3x faster steps and half the compile time); linearized: the Adam steps run on the EKF's affine stand-in, recorded every --relinearize-every steps (the frozen gradient at each recording; a linear Kalman filter between them, about 15x faster a step than exact; noise and P0 only, no --model-param; docs/tuning.md)."),
    relinearize_every: int = typer.Option(20, help="With --gradient linearized (and auto, where it runs linearized): Adam steps between two recordings of the linearisation."),
    remat_chunk: Optional[int] = typer.Option(None, help="Rematerialise the backward pass in chunks of this many steps (bounded memory for many or long logs); 0: never. Default: chunks of 256 steps where the plain pass would need more than a quarter of the machine's memory (about 330 kB per step and log)."),
    theta: Optional[float] = typer.Option(None, help="Theta method of the prediction (default implicit Euler; 0 = explicit, compiles faster)."),
    solver: Optional[SolverChoice] = typer.Option(None, help=SOLVER_HELP),
    fit_p0: bool = typer.Option(False, help="Also fit the diagonal of P0."),
    kind: KindChoice = typer.Option(KindChoice.diag, help="diag (log-diagonal) or cholesky (full covariances)."),
    model_param: Optional[List[str]] = typer.Option(None, "--model-param", help="Also fit this model parameter as a multiplier (repeatable), e.g. c_cont, d_cont, m."),
    fit_r: Optional[bool] = typer.Option(None, "--fit-r/--no-fit-r", help="Fit R too, or keep the presets' R and fit Q and the rest. Default: kept, except for a likelihood under the thesis's z_full/z_acc (--estimator thesis), whose R the thesis set by hand; under robust's IMU model R is the sensors' level (docs/tuning.md measures both)."),
    imu_mode: Optional[ImuModeChoice] = typer.Option(None, help="hold (each IMU sample re-used at every step until the next; the likelihood scores it once) or mask (the filter uses each sample once). Recorded in the file; `jaxest filter --params` uses it."),
    external_force: Optional[bool] = typer.Option(None, "--external-force/--no-external-force", help="The thesis's external-force states (ch. 5; on in robust): an unknown horizontal force at the COM as a random walk, whose Q is fitted too. Recorded in the file; `jaxest filter --params` uses it."),
    ft_stance: Optional[bool] = typer.Option(None, "--ft-stance/--no-ft-stance", help=FT_STANCE_HELP + " Recorded in the file; `jaxest filter --params` uses it."),
    model_uncertainty: Optional[List[str]] = typer.Option(None, "--model-uncertainty", help="NAME=FACTOR (repeatable), e.g. theta_S=2: also filter every training log with that model parameter times FACTOR and times 1/FACTOR, so that the fit allows for model errors of that size (names as for --model-param)."),
    imu_notch: Optional[str] = typer.Option(None, help="auto (robust's), off (thesis's) or '18,31,52' [Hz]: notch the IMU's structural resonances ahead of the filter, found per log (none found: nothing changes). The likelihood cannot fit R to a resonance. Recorded in the file; `jaxest filter --params` applies it."),
) -> None:
    """Fit Q and R (and optionally P0) by gradient descent through the filter over many logs."""
    from tuning.cli import TuneOptions, parse_uncertainty, tune_command

    try:
        uncertainty = parse_uncertainty(model_uncertainty or ())
    except ValueError as exc:
        raise typer.BadParameter(str(exc), param_hint="--model-uncertainty")
    options = TuneOptions(
        estimator=estimator.value, model=model.value if model else None,
        meas=meas.value if meas else None, external_force=external_force,
        ft_stance=ft_stance, theta=theta,
        solver=solver.value if solver else None, imu_mode=imu_mode.value if imu_mode else None,
        imu_notch=imu_notch, objective=objective.value, kind=kind.value, fit_p0=fit_p0,
        fit_r=fit_r, model_params=tuple(model_param or ()), model_uncertainty=uncertainty,
        steps=steps, lr=lr, batch_size=batch_size, seed=seed,
        val=[str(p) for p in val] if val else None, resume=str(resume) if resume else None,
        checkpoint=str(checkpoint) if checkpoint else None,
        remat_chunk="auto" if remat_chunk is None else remat_chunk, gradient=gradient.value,
        relinearize_every=relinearize_every)
    code = tune_command([str(p) for p in logs], str(out), options)
    if code:
        raise typer.Exit(EXIT_BAD_INPUT if code == 2 else code)
