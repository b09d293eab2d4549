"""Ctrl-C in the ``jaxest`` commands: a command ends with the message and exit code 130
(:func:`_ctrl_c_exits_130`), and ``jaxest filter`` stops its batch at once
(:func:`_interruptible`).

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
import os
import sys
import threading
from typing import TYPE_CHECKING, Callable, TypeVar

import typer

from jaxest.cli.common import EXIT_INTERRUPTED

if TYPE_CHECKING:
    from jaxest.batch import Stop

STOP_GRACE_S = 1.0
"""After Ctrl-C, how long [s] ``jaxest filter`` waits for its batch to stop at a safe point
before it ends the process (the module docstring)."""

INTERRUPTED_MESSAGE = ("interrupted: the outputs written so far are complete; rerun the same "
                       "command to resume")

T = TypeVar("T")


def _ctrl_c_exits_130(command: Callable[..., T]) -> Callable[..., T]:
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


def _interruptible(work: Callable[[], T], stop: "Stop", on_interrupt: Callable[[], None]
                   ) -> T:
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
