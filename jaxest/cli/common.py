"""What the ``jaxest`` commands share: the exit codes, the messages (stderr and the "jaxest"
logger), the progress display, the options' choices and help texts, and the estimator a
command runs from its options and tuned file. Where the output goes and what the exit codes
mean: :mod:`jaxest.cli`.
"""

from __future__ import annotations

import logging
import os
from enum import Enum
from pathlib import Path
from typing import TYPE_CHECKING

import typer

if TYPE_CHECKING:
    from rich.progress import Progress

    from jaxest.biped.estimator import EstimatorConfig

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
"""The end of ``jaxest --help``: :mod:`jaxest.cli`'s exit codes, short."""

EXIT_CHECK_FAILED = 1
EXIT_BAD_INPUT = 3
EXIT_FAILED = 4
EXIT_INTERRUPTED = 130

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


class GradientChoice(str, Enum):
    auto = "auto"
    exact = "exact"
    frozen = "frozen"
    linearized = "linearized"


SOLVER_HELP = ("Solver of the implicit step: newton (iterated to convergence, with a line "
               "search; both estimators' default) or linear (one Newton iteration, the "
               "linearly implicit method: runs up to 1.4x faster, the same "
               "estimates on flat ground, worse horizontal velocity on uneven ground; README, "
               "'Compile time and the linearly implicit solver').")


class EstimatorChoice(str, Enum):
    robust = "robust"
    thesis = "thesis"


class ImuModeChoice(str, Enum):
    hold = "hold"
    mask = "mask"


FT_STANCE_HELP = ("Measure each foot's stance-gap rows while its force sensor (/ft/*) carries "
                  "it, where the log has them (robust's default); --no-ft-stance: during the "
                  "plan's stance.")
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


class KindChoice(str, Enum):  # tuning.biped.biped_parameterization's kinds
    diag = "diag"
    cholesky = "cholesky"


def _progress() -> "Progress":
    """The progress display of a command (rich, transient: it is gone when the command ends)."""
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


def _estimator_config(estimator: "EstimatorChoice | None", tuned: dict | None, *,
                      model: "ModelChoice | None" = None, meas: "MeasChoice | None" = None,
                      theta: float | None = None, solver: "SolverChoice | None" = None,
                      imu_mode: "ImuModeChoice | None" = None,
                      imu_notch: str | None = None, external_force: bool | None = None,
                      reset: bool | None = None, ft_stance: bool | None = None,
                      params_path: Path | None = None) -> "EstimatorConfig":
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
            external_force=external_force, reset=reset, ft_stance=ft_stance)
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
