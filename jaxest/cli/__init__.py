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

The package: this module holds the typer :data:`app` (``--version``, the compilation cache
every command turns on) and registers the commands in the order ``jaxest --help`` lists
them; :mod:`jaxest.cli.common` what they share (exit codes, messages, the progress display,
the options' choices, the estimator from the options); :mod:`jaxest.cli.interrupt` Ctrl-C;
:mod:`jaxest.cli.commands_filter` the commands on logs and estimates (filter, plot,
evaluate, tune); :mod:`jaxest.cli.commands_sim` the ones that make logs and the demos
(simulate, demo, convert, demo-core). ``python -m jaxest.cli`` runs the app
(:mod:`jaxest.cli.__main__`), as does the installed ``jaxest`` script.
"""

from __future__ import annotations

import typer

from jaxest.cli.commands_filter import evaluate, filter_cmd, plot, tune
from jaxest.cli.commands_sim import convert, demo, demo_core, simulate
from jaxest.cli.common import EXIT_CODES_HELP, _warn

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="Differentiable, batched EKF state estimation for biped robot logs (JAX, float64).",
    epilog=EXIT_CODES_HELP,
)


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


# the commands, in the order ``jaxest --help`` lists them
app.command("filter")(filter_cmd)
app.command()(plot)
app.command()(evaluate)
app.command()(tune)
app.command()(simulate)
app.command()(demo)
app.command()(convert)
app.command("demo-core")(demo_core)
