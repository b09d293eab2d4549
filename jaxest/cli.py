"""The ``jaxest`` command line.

Exit codes (stable, for scripts; where several apply, the highest of 4, 3, 1 wins):
  0  success;
  1  the run finished but a result failed its own check (a filter that diverged: non-finite
     state, covariance not positive definite, or innovations far outside their covariance;
     a simulator solve that did not converge); the outputs were written and say so;
  2  bad usage (unknown option, bad value, outputs that would collide or replace inputs:
     typer's convention);
  3  one or more input files were refused (LOG_FORMAT.md "Bad input"); the others were done;
  4  one or more logs failed for another reason (an error while filtering or writing: a full
     disk, memory, a bug); the others were done;
  130  interrupted (Ctrl-C); the outputs written so far are complete, a rerun resumes.

Output: results (tables, summaries, "written" lines) go to stdout; every error, refusal and
warning goes to stderr, and the warnings (and errors) also to Python's logging, logger
"jaxest" (which has only a NullHandler unless the application configures logging).

Ctrl-C during ``jaxest filter``: the batch runs in a worker thread while the main thread
waits for it, so that SIGINT is handled at once even while the worker is inside a long XLA
compilation or computation. The worker is asked to stop (:class:`jaxest.batch.Stop`) and
does so at its next safe point; after at most :data:`STOP_GRACE_S` (a worker still inside
XLA is abandoned; a second Ctrl-C ends the wait early) the temporary file of any output
being written is removed and the process ends with ``os._exit(130)``, without the
interpreter's shutdown (which aborts the process while XLA's threads are busy). Outputs
already written are complete: they are renamed into place whole.
"""

from __future__ import annotations

import functools
import logging
import os
import sys
import threading
import time
from enum import Enum
from pathlib import Path
from typing import Callable, List, Optional, TypeVar

import numpy as np
import typer

EXIT_CODES_HELP = """\
Exit codes (where several apply, the highest of 4, 3, 1 wins):
  0    success
  1    a result failed its own check (a filter that diverged, a simulator
       solve that did not converge); the outputs were written and say so
  2    bad usage (unknown option, bad value, outputs that would collide or
       replace inputs)
  3    one or more input files were refused; the others were done
  4    one or more logs failed for another reason (filtering, writing);
       the others were done
  130  interrupted (Ctrl-C); the outputs written so far are complete, a
       rerun resumes

Results go to stdout; errors, refusals and warnings to stderr."""
"""The end of ``jaxest --help``: the module docstring's exit codes, short."""

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="Differentiable, batched EKF state estimation for biped robot logs (JAX, float64).",
    epilog=EXIT_CODES_HELP,
)

EXIT_CHECK_FAILED = 1
EXIT_BAD_INPUT = 3
EXIT_FAILED = 4
EXIT_INTERRUPTED = 130

STOP_GRACE_S = 1.0
"""After Ctrl-C, how long [s] ``jaxest filter`` waits for its batch to stop at a safe point
before it ends the process (module docstring)."""

INTERRUPTED_MESSAGE = ("interrupted: the outputs written so far are complete; rerun the same "
                       "command to resume")

logger = logging.getLogger("jaxest")


def _warn(text: str) -> None:
    """A warning: on stderr, and to the "jaxest" logger."""
    typer.echo(text, err=True)
    logger.warning(text.removeprefix("warning: "))


def _error(text: str) -> None:
    """An error or refusal that does not end the command by itself: on stderr, and to the
    "jaxest" logger."""
    typer.echo(text, err=True)
    logger.error(text.removeprefix("error: "))


def _version(value: bool) -> None:
    if not value:
        return
    from importlib.metadata import PackageNotFoundError, version

    try:
        v = version("jaxest")
    except PackageNotFoundError:  # a source tree that is not installed
        from jaxest import __version__ as v
    typer.echo(v)
    raise typer.Exit()


class ModelChoice(str, Enum):
    KON = "KON"
    KMS = "KMS"


class MeasChoice(str, Enum):
    IMU = "IMU"
    FULL = "FULL"
    ACC = "ACC"


class SolverChoice(str, Enum):
    newton = "newton"
    linear = "linear"


SOLVER_HELP = ("Solver of the implicit step: newton (iterated to convergence, with a line "
               "search; both estimators' default) or linear (one Newton iteration, the "
               "linearly implicit method: compiles and runs 1.5-1.8x faster, the same "
               "estimates on flat ground, worse horizontal velocity on uneven ground; README, "
               "'Compile time and the linearly implicit solver').")


class EstimatorChoice(str, Enum):
    robust = "robust"
    thesis = "thesis"


class ImuModeChoice(str, Enum):
    hold = "hold"
    mask = "mask"


ESTIMATOR_HELP = ("robust: jaxest's default (IMU measurement model, terrain, external force, "
                  "notches); thesis: the thesis's own configuration (KON, z_full, tables "
                  "F.5-F.7), which reproduces its findings. Default: the --params file's, "
                  "else robust. The options below change single settings of it.")


class PresetChoice(str, Enum):
    SIM = "SIM"
    REAL = "REAL"


class ObjectiveChoice(str, Enum):  # tuning.cli.OBJECTIVES
    nll = "nll"
    nll_all = "nll_all"
    truth = "truth"
    rate = "rate"


class ExportChoice(str, Enum):  # jaxest.tables.EXPORT_FORMATS
    csv = "csv"
    parquet = "parquet"


class KindChoice(str, Enum):  # tuning.params.biped_parameterization's kinds
    diag = "diag"
    cholesky = "cholesky"


@app.callback()
def _main(
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                 help="Print jaxest's version and exit."),
) -> None:
    """jaxest: filter, smooth and tune state estimators on robot logs."""
    _enable_compilation_cache()


def _enable_compilation_cache() -> None:
    """Every command keeps its compilations in JAX's persistent cache (:mod:`jaxest.cache`:
    the user's cache folder, ``JAXEST_CACHE_DIR`` to move it, ``JAXEST_CACHE_DIR=off`` to turn
    it off), so that a program compiles once per machine, not once per run."""
    from jaxest.cache import enable_compilation_cache

    try:
        enable_compilation_cache()
    except OSError as exc:  # an unwritable folder costs speed, not the run
        _warn(f"warning: no compilation cache ({exc}); set JAXEST_CACHE_DIR to a writable "
              "folder, or to 'off'")


def _progress():
    from rich.progress import (BarColumn, Progress, TextColumn, TimeElapsedColumn,
                               TimeRemainingColumn)

    # on a terminal the display prints stdout's lines above itself, and stderr's only where
    # they reach that terminal anyway: a redirected stderr (2>file) keeps its lines
    return Progress(TextColumn("{task.description}"), BarColumn(),
                    TextColumn("{task.completed}/{task.total}"), TimeElapsedColumn(),
                    TimeRemainingColumn(), transient=True,
                    redirect_stderr=_stderr_on_the_same_terminal())


def _stderr_on_the_same_terminal() -> bool:
    try:
        return os.isatty(1) and os.isatty(2) and os.ttyname(1) == os.ttyname(2)
    except OSError:
        return False


def _ctrl_c_exits_130(command):
    """A command whose Ctrl-C outside :func:`_interruptible` (while it starts: imports,
    reading its options' files) ends it with the message and exit code 130, not click's
    "Aborted!" and 1."""
    @functools.wraps(command)
    def run(*args, **kwargs):
        try:
            return command(*args, **kwargs)
        except KeyboardInterrupt:
            typer.echo(INTERRUPTED_MESSAGE, err=True)
            raise typer.Exit(EXIT_INTERRUPTED)

    return run


T = TypeVar("T")


def _interruptible(work: Callable[[], T], stop, on_interrupt: Callable[[], None]) -> T:
    """``work()`` in a worker thread, the main thread waiting for it and taking Ctrl-C.

    Returns what ``work`` returns and raises what it raises (a KeyboardInterrupt raised
    inside ``work`` too). On Ctrl-C (SIGINT: KeyboardInterrupt in the main thread; a shell's
    background job ignores SIGINT, and then so does this) it sets ``stop`` (a
    :class:`jaxest.batch.Stop`) and waits up to :data:`STOP_GRACE_S` for the worker to stop
    at a safe point (a second Ctrl-C ends the wait); then ``stop``'s temporary files are
    removed (a worker still inside XLA is abandoned with its write), ``on_interrupt()`` runs
    (the progress display, the message) and the process ends with ``os._exit(130)``: a
    normal interpreter shutdown, with XLA's threads busy or a worker thread inside XLA,
    aborted the process (SIGABRT, SIGSEGV) instead of exiting with 130.
    """
    box: dict = {}
    # not Thread.join: a join interrupted by KeyboardInterrupt marks the thread as stopped
    # while it still runs (CPython 3.11, bpo-45274's fix)
    done = threading.Event()

    def run() -> None:
        try:
            box["result"] = work()
        except BaseException as exc:  # noqa: BLE001  (handed to the main thread)
            box["error"] = exc
        finally:
            done.set()

    threading.Thread(target=run, name="jaxest-batch", daemon=True).start()
    try:
        while not done.wait(0.1):
            pass
    except KeyboardInterrupt:
        stop.set()
        try:
            done.wait(STOP_GRACE_S)
        except KeyboardInterrupt:  # a second Ctrl-C: no more waiting
            pass
        stop.remove_temporaries()
        # should the display or a flush hang (a lock the abandoned worker holds), end anyway
        watchdog = threading.Timer(2.0, os._exit, (EXIT_INTERRUPTED,))
        watchdog.daemon = True
        watchdog.start()
        try:
            on_interrupt()
            sys.stdout.flush()
            sys.stderr.flush()
        finally:
            stop.remove_temporaries()  # a write that got further meanwhile
            os._exit(EXIT_INTERRUPTED)
    if "error" in box:
        raise box.pop("error")
    return box["result"]


def _estimator_config(estimator: "EstimatorChoice | None", tuned: dict | None, *,
                      model: "ModelChoice | None" = None, meas: "MeasChoice | None" = None,
                      theta: float | None = None, solver: "SolverChoice | None" = None,
                      imu_mode: "ImuModeChoice | None" = None,
                      imu_notch: str | None = None, external_force: bool | None = None,
                      reset: bool | None = None, params_path: Path | None = None):
    """The estimator a command runs (:func:`jaxest.pipeline.estimator_config`: the named
    ``estimator``, else the tuned file's own configuration, else ``robust``; then every option
    that was given). Warns when the options change what the file was fitted with."""
    from jaxest import pipeline

    try:
        config = pipeline.estimator_config(
            estimator.value if estimator is not None else None, tuned,
            model=model.value if model else None, meas=meas.value if meas else None,
            theta=theta, solver=solver.value if solver else None,
            imu_mode=imu_mode.value if imu_mode else None, imu_notch=imu_notch,
            external_force=external_force, reset=reset)
    except pipeline.SettingError as exc:
        hint: dict[str | None, str] = {"params": "--params", "imu_notch": "--imu-notch",
                                       "estimator": "--estimator"}
        message = f"{params_path}: its config: {exc}" if exc.option == "params" else str(exc)
        raise typer.BadParameter(message, param_hint=hint.get(exc.option))
    for name, was, now in pipeline.fitted_differences(config, tuned):
        _warn(f"warning: {params_path} was fitted with {name}={was!r}, this run uses {now!r}")
    return config


def _load_params(params: Path | None) -> dict | None:
    """A tuned-parameter file's contents, checked (usage error naming the entry)."""
    if params is None:
        return None
    from jaxest import tuned as tuned_file

    try:
        tuned = tuned_file.read(params)
    except (OSError, ValueError) as exc:
        raise typer.BadParameter(str(exc), param_hint="--params")
    return tuned


@app.command("filter")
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
    reset: bool = typer.Option(False, help="Reset x and P when the COM height becomes implausible (thesis ch. 5 extension) or the filter diverges (non-finite state, covariance not positive definite)."),
    chunk: int = typer.Option(2048, help="Steps per compiled chunk (memory per log ~ chunk x 12 x 12 floats)."),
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
                               external_force=external_force, reset=reset, params_path=params)
    settings = batch.Settings(config=config, preset=preset.value if preset else None,
                              tuned=tuned, smooth=smooth, chunk=chunk, batch_size=batch_size,
                              export=export.value if export else None)
    t0 = time.perf_counter()
    try:
        batch.plan_outputs(logs, out)
    except ValueError as exc:
        raise typer.BadParameter(str(exc), param_hint="--out")
    stop = batch.Stop()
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


@app.command()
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


@app.command()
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
                               external_force=external_force, params_path=params)
    loaded = []
    for path in logs:
        try:
            loaded.append(io.read_log(path, require_ft=config.model == "KMS", require_truth=True))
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


def _describe(config) -> dict:
    """The settings worth printing: the named estimator it equals or derives from, and what
    differs from it."""
    from jaxest.biped import estimator as E

    d = E.config_to_dict(config)
    base = E.config_to_dict(E.ESTIMATORS[d["estimator"]])
    return {"estimator": d["estimator"], **{k: v for k, v in d.items() if base.get(k) != v}}


@app.command()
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
    remat_chunk: Optional[int] = typer.Option(None, help="Rematerialise the backward pass in chunks of this many steps (bounded memory for long logs)."),
    theta: Optional[float] = typer.Option(None, help="Theta method of the prediction (default implicit Euler; 0 = explicit, compiles faster)."),
    solver: Optional[SolverChoice] = typer.Option(None, help=SOLVER_HELP),
    fit_p0: bool = typer.Option(False, help="Also fit the diagonal of P0."),
    kind: KindChoice = typer.Option(KindChoice.diag, help="diag (log-diagonal) or cholesky (full covariances)."),
    model_param: Optional[List[str]] = typer.Option(None, "--model-param", help="Also fit this model parameter as a multiplier (repeatable), e.g. c_cont, d_cont, m."),
    fit_r: bool = typer.Option(True, help="Fit R too (--no-fit-r: keep the presets' R, fit Q and the rest)."),
    imu_mode: Optional[ImuModeChoice] = typer.Option(None, help="hold (each IMU sample re-used at every step until the next; the likelihood scores it once) or mask (the filter uses each sample once). Recorded in the file; `jaxest filter --params` uses it."),
    external_force: Optional[bool] = typer.Option(None, "--external-force/--no-external-force", help="The thesis's external-force states (ch. 5; on in robust): an unknown horizontal force at the COM as a random walk, whose Q is fitted too. Recorded in the file; `jaxest filter --params` uses it."),
    model_uncertainty: Optional[List[str]] = typer.Option(None, "--model-uncertainty", help="NAME=FACTOR (repeatable), e.g. theta_S=2: also filter every training log with that model parameter times FACTOR and times 1/FACTOR, so that the fit allows for model errors of that size (names as for --model-param)."),
    imu_notch: Optional[str] = typer.Option(None, help="auto (robust's), off (thesis's) or '18,31,52' [Hz]: notch the IMU's structural resonances ahead of the filter, found per log (none found: nothing changes). The likelihood cannot fit R to a resonance. Recorded in the file; `jaxest filter --params` applies it."),
) -> None:
    """Fit Q and R (and optionally P0) by gradient descent through the filter over many logs."""
    from tuning.cli import parse_uncertainty, tune_command

    try:
        uncertainty = parse_uncertainty(model_uncertainty or ())
    except ValueError as exc:
        raise typer.BadParameter(str(exc), param_hint="--model-uncertainty")
    code = tune_command(
        [str(p) for p in logs], str(out), estimator=estimator.value,
        model=model.value if model else None, meas=meas.value if meas else None,
        objective=objective.value,
        steps=steps, val=[str(p) for p in val] if val else None, lr=lr, batch_size=batch_size,
        seed=seed, resume=str(resume) if resume else None,
        checkpoint=str(checkpoint) if checkpoint else None, remat_chunk=remat_chunk,
        theta=theta, solver=solver.value if solver else None, fit_p0=fit_p0, kind=kind.value,
        model_params=tuple(model_param or ()),
        fit_r=fit_r, imu_mode=imu_mode.value if imu_mode else None, imu_notch=imu_notch,
        model_uncertainty=uncertainty, external_force=external_force)
    if code:
        raise typer.Exit(EXIT_BAD_INPUT if code == 2 else code)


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


@app.command()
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


@app.command()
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
    # compile the filter on the second core while the simulator compiles and runs
    warm = threading.Thread(target=pipeline.compile_estimator, args=(config,), daemon=True)
    warm.start()
    sim = sim_mod.simulate_scenario("walk", seed, duration)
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


@app.command()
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


@app.command("demo-core")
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


if __name__ == "__main__":
    app()
