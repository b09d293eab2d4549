"""Batch filtering of many logs (``jaxest filter a.mcap b.mcap ...``): one bad log never stops
the others, and an interrupted run resumes where it stopped.

* **Per-log outcomes.** Every log ends as one :class:`Outcome`:

  ======================  ==========================================================  ========
  status                  meaning                                                       output
  ======================  ==========================================================  ========
  ``done``                filtered, written, healthy                                    written
  ``diverged``            filtered and written, but the health flags fired
                          (:mod:`jaxest.core.health`); the output says so in
                          ``jaxest.health`` and in ``/filter_health``                   written
  ``up to date``          an earlier run wrote a complete output with the same
                          input and settings (see resume); counted as done or
                          diverged by its recorded health                               kept
  ``refused``             the input breaks LOG_FORMAT.md (:class:`LogFormatError`)
                          or cannot be opened                                           none
  ``failed``              an error while preparing, filtering or writing (a full
                          disk, memory, a bug); the message names the exception         none
  ======================  ==========================================================  ========

  Nothing is ever half-written: outputs go through :func:`jaxest.io.atomic_path`.
* **Memory.** Logs are read, filtered and written ``batch_size`` at a time (one ``vmap``
  batch), so thousands of logs need the memory of one batch. Without smoothing, each output
  is written a time chunk at a time as the filter goes (:func:`jaxest.outputs.open_outputs`),
  so no log's whole estimate is held, only its health and the fields of its summary line
  (and its state and COM where the log has truth, for the errors against it). A last,
  smaller batch is padded with copies of its last log so that every batch reuses one
  compiled program.
* **Resume.** Each output records a fingerprint in its ``jaxest.estimate`` metadata: the input's
  size and modification time, and a hash of every setting that changes the result (model,
  measurement, preset, theta, IMU mode, extensions, smoothing, the parameter file's contents,
  the health thresholds, the IMU hold limit, the jaxest version). A log is skipped when its
  output exists, is a complete MCAP file (summary present, as many ``/estimate`` messages as it
  records steps) and carries the same fingerprint; otherwise it is filtered again. So a rerun
  after an interruption redoes only what is missing, a changed setting or input redoes what it
  affects, and ``overwrite=True`` redoes everything.
* **Stopping.** A :class:`Stop` passed to :func:`run_batch` asks it, from another thread, to
  stop: it raises :class:`KeyboardInterrupt` at the next safe point (before a log is read,
  before and after every time chunk, before an output is completed or the report is
  written), so the outputs written so far are complete and a rerun resumes. A thread that
  cannot reach a safe point soon (inside one long XLA compilation or computation) can be
  abandoned by ending the process, after :meth:`Stop.remove_temporaries` has removed the
  temporary files of the outputs being written (the command line's Ctrl-C,
  :mod:`jaxest.cli`).
"""

from __future__ import annotations

import contextlib
import ctypes
import hashlib
import json
import os
import threading
import time
from pathlib import Path
from typing import Any, Callable, Iterator, NamedTuple, Sequence

import numpy as np

import jaxest
from jaxest import io, pipeline
from jaxest.biped import estimator as E
from jaxest.core import health as H
from jaxest.core import data as core_data
from jaxest.core.data import StepRows

FORMAT = "jaxest.estimate/1"
STATUSES = ("done", "diverged", "up to date", "refused", "failed")


class Outcome(NamedTuple):
    """What became of one log. ``status`` is one of :data:`STATUSES`; ``reason`` the error
    (refused, failed) or the health description (done, diverged, up to date); ``health`` "ok"
    or "diverged" ("" when there is no output); ``steps`` the filter steps (0 when none)."""

    log: str
    output: str
    status: str
    reason: str
    health: str
    steps: int
    skipped_samples: int = 0  # non-finite IMU samples skipped
    implausible_samples: int = 0  # IMU samples beyond io.SENSOR_LIMITS, skipped


class Settings(NamedTuple):
    """Everything that changes a result (the resume fingerprint hashes it), plus how the work
    is cut up (which does not change results)."""

    config: E.EstimatorConfig
    preset: str | None = None  # "SIM" | "REAL" | None (each log's source)
    tuned: dict | None = None  # a parameter file's contents (jaxest.tuned.read)
    smooth: bool = False
    max_hold: float | None = io.DROPOUT_S
    health: H.HealthConfig = H.HealthConfig()
    chunk: int = pipeline.CHUNK  # not in the fingerprint
    batch_size: int = 8  # not in the fingerprint
    export: str | None = None  # "csv" | "parquet": a table beside each output (not in it)


def table_path(target: Path, fmt: str) -> Path:
    """Where ``--export FMT`` writes the table of the output ``target``: beside it, with the
    format's suffix (``est.mcap`` -> ``est.csv``)."""
    return Path(target).with_suffix("." + fmt)


def _export(target: Path, fmt: str, frame_of) -> None:
    from jaxest import tables

    tables.export(frame_of(), table_path(target, fmt), fmt)


def settings_fingerprint(settings: Settings) -> str:
    """sha256 (hex) of the settings that change a result."""
    c = settings.config
    desc = {
        "format": FORMAT,
        "jaxest": jaxest.__version__,
        "model": c.model, "meas": c.meas, "theta": repr(c.theta), "imu_mode": c.imu_mode,
        "external_force": c.external_force, "reset": c.reset,
        "reset_tolerance": c.reset_tolerance, "config": repr(c),
        "preset": settings.preset, "smooth": settings.smooth, "max_hold": settings.max_hold,
        "health": list(settings.health),
        "tuned": None if settings.tuned is None else hashlib.sha256(
            json.dumps(settings.tuned, sort_keys=True).encode()).hexdigest(),
    }
    return hashlib.sha256(json.dumps(desc, sort_keys=True).encode()).hexdigest()


def input_fingerprint(path: str | os.PathLike) -> dict[str, str]:
    """The input's size and modification time (ns), as strings."""
    st = os.stat(path)
    return {"input_size": str(st.st_size), "input_mtime_ns": str(st.st_mtime_ns)}


def plan_outputs(logs: Sequence[str | os.PathLike],
                 out: str | os.PathLike) -> list[tuple[Path, Path]]:
    """``[(log, output)]``: with one log and ``out`` ending in ``.mcap``, ``out`` itself; else
    ``out/<log file name>``. The same log given twice is kept once.

    Raises:
        ValueError: several logs would share one output file, or an output would replace one
            of the inputs.
    """
    out = Path(out)
    seen: dict[Path, Path] = {}
    pairs = []
    for log in map(Path, logs):
        key = log.resolve()
        if key in seen:
            continue
        target = out if (len(logs) == 1 and out.suffix == ".mcap") else out / log.name
        seen[key] = target
        pairs.append((log, target))
    by_target: dict[Path, list[Path]] = {}
    for log, target in pairs:
        by_target.setdefault(target.resolve(), []).append(log)
    clash = {t: ls for t, ls in by_target.items() if len(ls) > 1}
    if clash:
        t, ls = next(iter(clash.items()))
        raise ValueError(f"{len(ls)} logs would be written to the same output {t}: "
                         f"{', '.join(map(str, ls))} (give logs with distinct file names, or "
                         f"filter them into different folders)")
    inputs = set(seen)
    for _log, target in pairs:
        if target.resolve() in inputs:
            raise ValueError(f"the output {target} would replace an input log; choose another "
                             "--out folder")
    return pairs


def output_state(target: Path, fingerprint: dict[str, str]) -> tuple[bool, str]:
    """``(up_to_date, health)`` of an existing output: complete (an MCAP summary, as many
    ``/estimate`` messages as its recorded steps) with the same fingerprint. ``health`` is the
    recorded ``jaxest.health`` status ("ok" / "diverged")."""
    if not target.is_file():
        return False, ""
    try:
        from mcap.reader import make_reader

        with open(target, "rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            if summary is None or summary.statistics is None:
                return False, ""
            meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    except Exception:  # noqa: BLE001  (any unreadable file is simply not up to date)
        return False, ""
    est = meta.get("jaxest.estimate", {})
    if any(est.get(k) != v for k, v in fingerprint.items()):
        return False, ""
    counts = summary.statistics.channel_message_counts
    n = sum(counts.get(cid, 0) for cid, ch in summary.channels.items() if ch.topic == "/estimate")
    if str(n) != est.get("steps") or n == 0:
        return False, ""
    return True, meta.get("jaxest.health", {}).get("status", "")


class Stop:
    """A request to stop a running :func:`run_batch`, made from another thread (``set``).

    The batch checks it at its safe points and raises :class:`KeyboardInterrupt` there. It
    also knows which files the batch is writing at the moment (:meth:`writing`), so that a
    process that cannot wait for the batch to reach a safe point can remove their temporary
    files (:meth:`remove_temporaries`) before it ends.
    """

    def __init__(self) -> None:
        self._event = threading.Event()
        self._lock = threading.Lock()
        self._writing: dict[Path, float] = {}  # file being written -> time.time() it began

    def set(self) -> None:
        """Ask the batch to stop at its next safe point."""
        self._event.set()

    def is_set(self) -> bool:
        return self._event.is_set()

    def check(self) -> None:
        """A safe point: raises :class:`KeyboardInterrupt` once :meth:`set` was called."""
        if self._event.is_set():
            raise KeyboardInterrupt("the batch was asked to stop")

    @contextlib.contextmanager
    def writing(self, path: str | os.PathLike) -> Iterator[None]:
        """Around the (atomic) write of ``path``: a safe point first, then ``path`` is
        registered as being written until the block ends."""
        self.check()
        path = Path(path)
        with self._lock:
            self._writing[path] = time.time()
        try:
            yield
        finally:
            with self._lock:
                self._writing.pop(path, None)

    def remove_temporaries(self) -> list[Path]:
        """Remove the temporary files of the writes in progress and return them: the files
        :func:`jaxest.io.atomic_path` creates next to each file being written
        (``.<name>.<random>.tmp``) that were modified since its write began. For a process
        about to end without waiting for those writes (their outputs never appear; a rerun
        writes them)."""
        with self._lock:
            writing = dict(self._writing)
        removed = []
        for path, since in writing.items():
            for tmp in path.parent.glob(f".{path.name}.*.tmp"):
                try:
                    if tmp.stat().st_mtime >= since - 2.0:  # not another run's leftover
                        tmp.unlink()
                        removed.append(tmp)
                except FileNotFoundError:  # renamed into place or removed meanwhile
                    pass
        return removed


def run_batch(
    logs: Sequence[str | os.PathLike],
    out: str | os.PathLike,
    settings: Settings,
    *,
    overwrite: bool = False,
    report: str | os.PathLike | None = None,
    echo: Callable[[str], None] = print,
    warn: Callable[[str], None] | None = None,
    progress: Callable[[str, int, int], None] | None = None,
    on_outcome: Callable[[Outcome], None] | None = None,
    error: Callable[[str], None] | None = None,
    stop: Stop | None = None,
) -> list[Outcome]:
    """Filter ``logs`` into ``out`` (see the module docstring) and return one
    :class:`Outcome` per log, in input order. ``echo`` gets one line per log as it finishes
    (and the lines under it), except that a refused or failed log's line goes to ``error``
    (default ``warn``); ``warn`` gets the reader's warnings (default ``echo``; the command
    line sends both to stderr), ``progress(what, done, total)`` chunk progress (``what``
    says when the filter program is being built: the first batch compiles it, or loads it
    from the compilation cache), ``on_outcome`` each log's :class:`Outcome`. With
    ``report``, a JSON report of every outcome so far is written (atomically) after every
    batch, so it is current even when the run is interrupted. ``stop``: see :class:`Stop`.

    Raises:
        ValueError: outputs that would collide or replace inputs (before anything runs).
        KeyboardInterrupt: ``stop`` was set (raised at the next safe point; every output
            written is complete).
    """
    warn = warn or echo
    error = error or warn
    stop = stop or Stop()
    pairs = plan_outputs(logs, out)
    fp_settings = settings_fingerprint(settings)
    outcomes: dict[Path, Outcome] = {}
    started = time.time()

    def finish(o: Outcome, log: Path, more: Sequence[str] = ()) -> None:
        outcomes[log] = o
        (error if o.status in ("refused", "failed") else echo)(_line(o))
        if on_outcome is not None:
            on_outcome(o)
        for line in more:
            echo(line)

    pending: dict[str, list] = {}  # preset source -> [(log path, target, Log, steps, params, fp)]
    todo = _to_filter(pairs, fp_settings, settings, overwrite, finish, warn, stop)
    pad_to = settings.batch_size if len(todo) > settings.batch_size else None

    built: list[bool] = []  # whether a batch has run: the first one builds the program

    def flush(source: str) -> None:
        group = pending.pop(source, [])
        if not group:
            return
        _filter_group(group, source, settings, pad_to=pad_to, progress=progress, finish=finish,
                      first=not built, stop=stop)
        built.append(True)
        if report is not None:
            with stop.writing(report):
                write_report(report, pairs, outcomes, settings, started)

    while todo:
        stop.check()
        log, target, fp = todo.pop(0)
        prepared = _prepared(log, target, settings, warn)
        if isinstance(prepared, Outcome):
            finish(prepared, log)
            continue
        source, lg, steps, params = prepared
        pending.setdefault(source, []).append((log, target, lg, steps, params, fp))
        if len(pending[source]) >= settings.batch_size:
            flush(source)
    for source in list(pending):
        flush(source)
    if report is not None:
        with stop.writing(report):
            write_report(report, pairs, outcomes, settings, started)
    return [outcomes[log] for log, _t in pairs]


def _to_filter(pairs: list, fp_settings: str, settings: Settings, overwrite: bool,
               finish: Callable, warn: Callable[[str], None], stop: Stop) -> list:
    """The ``(log, target, fingerprint)`` of the logs to filter; the others (unreadable, or
    with a complete output of the same input and settings) get their outcome now."""
    todo = []
    for log, target in pairs:
        try:
            fp = {**input_fingerprint(log), "settings_sha256": fp_settings}
        except OSError as exc:
            finish(Outcome(str(log), str(target), "refused", f"{log}: {exc.strerror or exc}",
                           "", 0), log)
            continue
        if not overwrite:
            fresh, health = _fresh_output(target, fp, settings, warn, stop)
            if fresh:
                finish(Outcome(str(log), str(target), "up to date",
                               "output complete, same input and settings", health, 0), log)
                continue
        todo.append((log, target, fp))
    return todo


def _fresh_output(target: Path, fp: dict, settings: Settings, warn: Callable[[str], None],
                  stop: Stop) -> tuple[bool, str]:
    """Whether ``target`` is complete for the input and settings ``fp``, and its health line.
    A complete output that lacks the table ``settings.export`` asks for gets the table now
    (from the output); if that fails, the log is filtered again."""
    fresh, health = output_state(target, fp)
    if fresh and settings.export and not table_path(target, settings.export).exists():
        try:  # the table of an output an earlier run wrote without it
            from jaxest import tables

            with stop.writing(table_path(target, settings.export)):
                _export(target, settings.export, lambda: tables.load_estimate(target))
        except (OSError, ValueError) as exc:
            fresh = False  # filter it again
            warn(f"warning: {target}: no table from the existing output ({exc})")
    return fresh, health


def _libc() -> ctypes.CDLL | None:
    try:
        return ctypes.CDLL("libc.so.6")
    except OSError:  # not glibc
        return None


def _release_freed_memory() -> None:
    """Hand the heap memory freed so far back to the operating system (glibc's
    ``malloc_trim``; nothing elsewhere). Reading a log decodes millions of small JSON
    messages and preparing it makes temporary copies, and building the filter's program (or
    loading it from the cache) leaves about 0.05 GB behind; freed, that memory stays with the
    process unless trimmed: on a 10-minute log about 0.15 GB of its peak, for 10-20 ms each."""
    libc = _libc()
    if libc is not None:
        libc.malloc_trim(0)


def return_large_blocks() -> None:
    """Have glibc give every freed block of 128 KiB or more back to the operating system at
    once: ``mallopt(M_MMAP_THRESHOLD, 128 KiB)`` fixes the threshold, which glibc otherwise
    raises to the largest block freed so far, so that later blocks of that size come from the
    heap and the freed ones of the filter's chunks and the writer's blocks stay with the
    process. Process-wide and lasting, so the command line calls it (``jaxest filter``: 0.02-
    0.03 GB off a 10-minute log's peak RSS, for 0.4-0.9 s more reading; the 6 s walk's run
    level); a library user may. Nothing without glibc."""
    libc = _libc()
    if libc is not None:
        libc.mallopt(-3, 128 * 1024)  # M_MMAP_THRESHOLD


TRIM_EVERY = 16
"""Chunks between two heap trims (:func:`_release_freed_memory`) while a batch filters."""


def _prepared(log: Path, target: Path, settings: Settings, warn: Callable[[str], None]
              ) -> Outcome | tuple[str, io.Log, StepRows, Any]:
    """Read and prepare one log: ``(preset source, Log, StepRows, params)``, or the
    :class:`Outcome` of a refused log (bad input, named by the reader) or a failed one (a
    bug, which must not stop the batch). The reader's warnings go to ``warn``."""
    try:
        lg = pipeline.read_log_for(log, settings.config)
    except (io.LogFormatError, OSError) as exc:
        return Outcome(str(log), str(target), "refused", str(exc), "", 0)
    except Exception as exc:  # noqa: BLE001  (a reader bug must not stop the batch)
        return Outcome(str(log), str(target), "failed",
                       f"{log}: error while reading ({type(exc).__name__}: {exc})", "", 0)
    for w in lg.warnings:  # none of the force sensors' unless the estimator reads them
        warn(f"warning: {log.name}: {w}")
    _release_freed_memory()  # the decoded messages, before the steps are built
    try:
        source = pipeline.source_preset(lg, settings.preset)
        # made a chunk at a time as the filter runs: not the whole log's steps in memory
        steps = pipeline.step_rows_from_log(lg, settings.config, settings.max_hold)
        params = pipeline.params_from_log(lg, source, settings.config, settings.tuned)
    except Exception as exc:  # noqa: BLE001
        return Outcome(str(log), str(target), "failed",
                       f"{log}: error while preparing the filter input "
                       f"({type(exc).__name__}: {exc})", "", 0)
    _release_freed_memory()
    return source, lg, steps, params


def _filter_group(group: list, source: str, settings: Settings, *, pad_to: int | None,
                  progress, finish, first: bool = False, stop: Stop | None = None) -> None:
    """Filter one batch of prepared logs of one preset and write each output. ``pad_to``: pad
    a shorter batch with copies of its last log (their results are dropped), so that every
    batch of a long run reuses one compiled program; ``first``: the run's first batch,
    whose first chunk builds that program; ``stop``: checked before and after every chunk
    and before every write. Without smoothing the outputs are written as the filter goes,
    a chunk at a time (:func:`_stream_group`); a batch that fails is filtered again a log at
    a time, to find the log that fails."""
    stop = stop or Stop()
    noise = pipeline.noise_for(source, settings.config, settings.tuned)
    steps = [g[3] for g in group]
    params = [g[4] for g in group]
    pad = max(0, (pad_to or 0) - len(group))
    steps_b, params_b = steps + steps[-1:] * pad, params + params[-1:] * pad

    def report_progress(d: int, n: int) -> None:
        stop.check()  # the filter calls it before the first chunk and after each one
        if (first and d == 1) or d % TRIM_EVERY == 0:  # what building the program and the
            _release_freed_memory()  # chunks' copies freed (a trim costs 10-20 ms)
        if progress is None:
            return
        what = f"filtering {len(group)} log(s), preset {source}"
        if first and d == 0:
            what = (f"compiling the filter ({settings.config.n} states, {len(steps_b)} log(s) "
                    "at a time) or loading it from the cache")
        progress(what, d, n)

    try:
        if settings.smooth:
            ests = pipeline.estimate_steps(
                steps_b, params_b, noise, settings.config, chunk=settings.chunk, smooth=True,
                progress=report_progress, health_config=settings.health)[: len(group)]
            _release_freed_memory()  # the filter's chunks, before writing
            for g, est in zip(group, ests):
                _write_and_finish(g, est, settings, finish, stop)
            return
        _stream_group(group, steps_b, params_b, noise, settings, report_progress, finish,
                      stop)
    except Exception as exc:  # noqa: BLE001
        if len(group) == 1:
            log, target = group[0][0], group[0][1]
            finish(Outcome(str(log), str(target), "failed",
                           f"{log}: error while filtering ({type(exc).__name__}: {exc})", "", 0),
                   log)
            return
        for g in group:  # find the log that fails: one at a time
            _filter_group([g], source, settings, pad_to=pad_to, progress=progress, finish=finish,
                          stop=stop)


def _metadata(g: tuple, T: int, settings: Settings) -> dict:
    """The ``jaxest.estimate`` entries of a log's output: its fingerprint, steps, format,
    IMU notches and where the stance-gap rows' stance came from."""
    meta = {**g[5], "steps": str(T), "format": FORMAT}
    notches = pipeline.imu_notches(g[2], settings.config)
    if notches is not None:
        meta["imu_notch"] = notches
    stance = pipeline.stance_text(g[2], settings.config)
    if stance is not None:
        meta["stance"] = stance
    return meta


def _write_and_finish(g: tuple, est: pipeline.LogEstimate, settings: Settings, finish,
                      stop: Stop) -> None:
    """Write one log's whole estimate (and its table) and report its outcome."""
    target, lg = g[1], g[2]
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        with stop.writing(target):
            pipeline.write_outputs(target, lg, est, metadata=_metadata(g, len(est.mean), settings),
                                   config=settings.config)
        _write_table(target, settings, stop, lambda: _estimate_table(lg, est, settings))
    except Exception as exc:  # noqa: BLE001  (disk full, permissions, ...)
        _write_failed(g, exc, finish)
        return
    _finish_written(g, est, len(est.mean), settings, finish)


def _write_failed(g: tuple, exc: BaseException, finish) -> None:
    """The outcome of a log whose output (or table) could not be written."""
    log, target = g[0], g[1]
    finish(Outcome(str(log), str(target), "failed",
                   f"{target}: cannot write the output ({type(exc).__name__}: {exc})", "", 0),
           log)


def _estimate_table(lg: io.Log, est: pipeline.LogEstimate, settings: Settings):
    """The table of a log's whole estimate (``--export``)."""
    from jaxest import tables

    return tables.estimate_frame(lg.t_ns, est, settings.config)


def _write_table(target: Path, settings: Settings, stop: Stop, frame_of) -> None:
    """With ``--export``, the table ``frame_of()`` beside the output ``target``."""
    if settings.export:
        with stop.writing(table_path(target, settings.export)):
            _export(target, settings.export, frame_of)


_LINE_FIELDS = ("log_likelihood", "iterations", "converged", "reset")
"""The per-step fields a streamed log keeps whole for its outcome line (a few MB)."""
_KEPT = ("mean", "com_position", "com_velocity")
"""... and those it keeps only where the log has truth to compare them with."""


def _stream_group(group: list, steps_b: list, params_b: list, noise, settings: Settings,
                  report_progress, finish, stop: Stop) -> None:
    """Filter a batch and write every log's output as its chunks come
    (:func:`jaxest.pipeline.estimate_chunks`, :func:`jaxest.outputs.open_outputs`): no
    whole estimate in memory, only its health and the fields of the outcome line (and the
    state and COM, where the log has truth). A log whose output cannot be written fails
    alone; the others go on. An exception of the filter (or a stop) removes every output
    being written and is raised."""
    lengths = [core_data.steps_length(g[3]) for g in group]
    outs: list[Any] = []
    files: list[contextlib.ExitStack | None] = []
    kept: list[dict[str, list]] = []
    with contextlib.ExitStack() as every:  # an exception: every file left is removed
        for g in group:
            one = contextlib.ExitStack()
            every.push(one.__exit__)
            g[1].parent.mkdir(parents=True, exist_ok=True)
            one.enter_context(stop.writing(g[1]))
            outs.append(one.enter_context(pipeline.open_outputs(g[1], g[2], settings.config)))
            files.append(one)
            keep = _LINE_FIELDS + ("health", "nis_ratio") + (_KEPT if g[2].truth is not None
                                                              else ())
            kept.append({k: [] for k in keep})

        def fail(b: int, exc: BaseException) -> None:
            one = files[b]
            files[b] = None
            assert one is not None
            one.__exit__(type(exc), exc, exc.__traceback__)  # the file is removed
            _write_failed(group[b], exc, finish)

        for ch in pipeline.estimate_chunks(steps_b, params_b, noise, settings.config,
                                           chunk=settings.chunk, progress=report_progress,
                                           health_config=settings.health):
            for b, T in enumerate(lengths):
                n = min(T - ch.start, ch.health.shape[1])
                if files[b] is None or n <= 0:
                    continue
                rows = ch.log(b, n)
                for k, parts in kept[b].items():
                    parts.append(getattr(rows, k))
                try:
                    outs[b].add(ch.start, rows)
                except Exception as exc:  # noqa: BLE001  (disk full, permissions, ...)
                    fail(b, exc)
        for b, g in enumerate(group):
            if files[b] is None:
                continue
            whole = {k: np.concatenate(v) for k, v in kept[b].items()}
            summary = H.summarize(H.StepHealth(whole["health"], whole["nis_ratio"]))
            est = pipeline.LogEstimate._make(
                [whole.get(f) for f in pipeline.LogEstimate._fields[:-1]] + [summary])
            stop.check()  # a safe point: before an output is completed
            try:
                outs[b].finish(summary, int(np.sum(est.reset)),
                               _metadata(g, lengths[b], settings))
                complete = files[b]
                files[b] = None
                assert complete is not None
                complete.close()  # the file in place now
                _write_table(g[1], settings, stop, lambda g=g: _table_of(g[1]))
            except Exception as exc:  # noqa: BLE001
                if files[b] is not None:  # the output is removed, else its table failed
                    fail(b, exc)
                else:
                    _write_failed(g, exc, finish)
                continue
            _finish_written(g, est, lengths[b], settings, finish)


def _table_of(target: Path):
    """The table of a written output, read back from it (equal to the estimate's)."""
    from jaxest import tables

    return tables.load_estimate(target)


def _finish_written(g: tuple, est: pipeline.LogEstimate, T: int, settings: Settings,
                    finish) -> None:
    """The outcome of a log whose output is written: its line and the lines under it."""
    log, target, lg, st = g[0], g[1], g[2], g[3]
    text = pipeline.health_text(est, lg)
    assert est.health_summary is not None  # the filter sets it
    diverged = int(est.health_summary.flags) != 0
    more = [f"  preset {pipeline.source_preset(lg, settings.preset)}, Newton max "
            f"{int(est.iterations.max())} it, converged "
            f"{100 * float(np.mean(est.converged)):.1f} %, resets {int(est.reset.sum())}, "
            f"loglik {float(np.nansum(est.log_likelihood)):.1f}"]
    notches = pipeline.imu_notches(lg, settings.config)
    if notches is not None:
        more.append(f"  IMU notches: {notches}")
    stance = pipeline.stance_text(lg, settings.config)
    if stance is not None:
        more.append(f"  stance: {stance}")
    errs = None
    if est.mean is not None:
        try:
            errs = pipeline.truth_errors(est, st, lg)
        except Exception:  # noqa: BLE001  (an evaluation extra; never fails the log)
            errs = None
    if errs is not None:
        more.append(f"  RMSE vs truth, filter   : {pipeline.format_errors(errs.filter)}")
        more.append(f"  RMSE vs truth, reference: {pipeline.format_errors(errs.reference)}"
                    " (raw IMU angles and rates; zero heights and velocities)")
    finish(Outcome(str(log), str(target), "diverged" if diverged else "done", text,
                   "diverged" if diverged else "ok", T,
                   int(lg.skipped.get("/imu", 0)), int(lg.implausible.get("/imu", 0))), log,
           more)


def _line(o: Outcome) -> str:
    name = Path(o.log).name
    if o.status in ("refused", "failed"):
        return f"{name}: {o.status.upper()}: {o.reason}"
    if o.status == "up to date":
        return f"{name}: up to date, skipped ({o.health or 'health unknown'}) -> {o.output}"
    return (f"{name}: {o.steps} steps, IMU samples skipped {o.skipped_samples} non-finite + "
            f"{o.implausible_samples} implausible, health {o.reason} -> {o.output}")


def counts(outcomes: Sequence[Outcome]) -> dict[str, int]:
    """Logs per status, and ``"diverged outputs"`` (written now or earlier)."""
    c = {s: 0 for s in STATUSES}
    for o in outcomes:
        c[o.status] += 1
    c["diverged outputs"] = sum(o.health == "diverged" for o in outcomes)
    return c


def summary_lines(outcomes: Sequence[Outcome], seconds: float) -> list[str]:
    """The end-of-run summary: counts, then every refused, failed and diverged log."""
    c = counts(outcomes)
    lines = [f"summary: {len(outcomes)} logs in {seconds:.1f} s: {c['done']} done, "
             f"{c['diverged']} diverged, {c['up to date']} up to date (skipped), "
             f"{c['refused']} refused, {c['failed']} failed"]
    for o in outcomes:
        if o.status in ("refused", "failed"):
            lines.append(f"  {o.status}: {o.reason}")
        elif o.health == "diverged":
            lines.append(f"  diverged: {Path(o.log).name}: {o.reason}")
    return lines


def write_report(path: str | os.PathLike, pairs, outcomes: dict, settings: Settings,
                 started: float) -> None:
    """The JSON report (atomically): settings fingerprint, counts, and every log's outcome
    (logs not reached yet have status "pending")."""
    rows = []
    for log, target in pairs:
        o = outcomes.get(log)
        rows.append(o._asdict() if o is not None else
                    {"log": str(log), "output": str(target), "status": "pending"})
    done = [o for o in outcomes.values()]
    data = {"format": "jaxest.batch-report/1", "settings_sha256": settings_fingerprint(settings),
            "started": started, "updated": time.time(), "counts": counts(done), "logs": rows}
    with io.atomic_path(path) as tmp, open(tmp, "w") as f:
        json.dump(data, f, indent=1)
        f.write("\n")
        f.flush()
        os.fsync(f.fileno())


def exit_code(outcomes: Sequence[Outcome]) -> int:
    """4 if a log failed (not its input's fault), else 3 if an input was refused, else 1 if an
    output is flagged diverged, else 0."""
    c = counts(outcomes)
    if c["failed"]:
        return 4
    if c["refused"]:
        return 3
    if c["diverged outputs"]:
        return 1
    return 0
