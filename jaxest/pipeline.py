"""From logs to estimates: the main job behind ``jaxest filter``, usable from Python too.

:func:`estimate_steps` filters a batch of logs as one ``vmap`` batch, in time chunks of a fixed
length, so that memory stays bounded for long logs and one compilation serves every chunk
(logs of unequal length are padded with masked steps). It keeps what users read: the
estimates, the covariance diagonals, the COM (eq. 3.42), the log-likelihood terms, NIS and the
integrator's iteration counts, and, with ``smooth=True``, the RTS-smoothed estimates (the
smoother runs backwards over the same chunks).
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any, Iterator, NamedTuple, Sequence, cast

import jax
import jax.numpy as jnp
import numpy as np

from jaxest import cache, io, schema
from jaxest.outputs import (  # noqa: F401  (their home is jaxest.outputs)
    health_metadata,
    health_text,
    open_outputs,
    output_topics,
    write_outputs,
)
from jaxest import tuned as tuned_file
from jaxest.biped import estimator as E
from jaxest.biped import params as bparams
from jaxest.core import data as core_data
from jaxest.core import diagnostics, ekf, notch
from jaxest.core import health as H
from jaxest.core.paths import get_path, set_path
from jaxest.core.smoother import boundary, rts_smoother
from jaxest.core.types import Gaussian, Noise, Steps



class LogEstimate(NamedTuple):
    """Per-step results for one log (numpy, leading axis T = the log's plan steps).

    mean (T, n), P_diag (T, n): filtered state and covariance diagonal (12 base states, then
    the external force if configured); com_position, com_velocity (T, 3) in I;
    log_likelihood (T,); nis (T,), dof (T,); iterations (T,) Newton iterations (larger of the
    two planes), converged (T,) bool; reset (T,) bool; smoothed_mean / smoothed_P_diag
    (T, n) or None; health (T,) int32 flags of :mod:`jaxest.core.health` (0 healthy),
    nis_ratio (T,) the windowed NIS over its degrees of freedom, health_summary the log's
    :class:`~jaxest.core.health.HealthSummary` (numpy scalars).
    """

    mean: np.ndarray
    P_diag: np.ndarray
    com_position: np.ndarray
    com_velocity: np.ndarray
    log_likelihood: np.ndarray
    nis: np.ndarray
    dof: np.ndarray
    iterations: np.ndarray
    converged: np.ndarray
    reset: np.ndarray
    smoothed_mean: np.ndarray | None
    smoothed_P_diag: np.ndarray | None
    health: np.ndarray | None = None
    nis_ratio: np.ndarray | None = None
    health_summary: H.HealthSummary | None = None


def source_preset(log: io.Log, override: str | None = None) -> str:
    """'SIM' or 'REAL': the override, else the log's ``source`` metadata, else 'SIM'."""
    if override:
        return override.upper()
    return "REAL" if (log.source or "sim").lower() == "real" else "SIM"


def steps_from_log(
    log: io.Log, config: E.EstimatorConfig, max_hold: float | None = io.DROPOUT_S
) -> Steps:
    """The :class:`Steps` of one log for the configured estimator.

    ``max_hold`` [s]: in the thesis's ``hold`` IMU mode a sample is re-used at every step
    until the next one arrives; during a dropout that would feed the filter a stale sample as
    fresh for seconds. Steps more than ``max_hold`` after the last usable IMU sample are
    therefore pure predictions (their measurement mask is False). ``None`` holds forever
    (the thesis). Default :data:`jaxest.io.DROPOUT_S`, the reader's dropout threshold.
    """
    steps = E.prepare_steps(**_prepare_arguments(log, config))
    ok = _fresh_imu(log, max_hold)
    return steps if ok is None else steps._replace(mask=np.asarray(steps.mask) & ok[:, None])


def step_rows_from_log(
    log: io.Log, config: E.EstimatorConfig, max_hold: float | None = io.DROPOUT_S
) -> core_data.StepRows:
    """:func:`steps_from_log` made a window of rows at a time
    (:class:`jaxest.core.data.StepRows`, :func:`jaxest.biped.steps.prepare_step_rows`): what
    :func:`estimate_steps` needs of a long log, one chunk at a time, without the whole log's
    steps in memory (0.3 GB for 10 minutes)."""
    rows = E.prepare_step_rows(**_prepare_arguments(log, config))
    ok = _fresh_imu(log, max_hold)
    if ok is None:
        return rows

    def masked(s: int, e: int) -> Steps:
        steps = rows.rows(s, e)
        return steps._replace(mask=np.asarray(steps.mask) & ok[s:e, None])

    return core_data.StepRows(rows.length, masked)


def _fresh_imu(log: io.Log, max_hold: float | None) -> np.ndarray | None:
    """(T,) bool: the steps at most ``max_hold`` after the last usable IMU sample (None:
    every step, ``max_hold`` None)."""
    if max_hold is None:
        return None
    m = np.asarray(log.imu_mask, bool)
    last = np.maximum.accumulate(np.where(m, np.arange(m.shape[0]), -1))
    t = np.asarray(log.t)
    age = np.where(last >= 0, t - t[np.maximum(last, 0)], np.inf)
    return age <= max_hold


def _prepare_arguments(log: io.Log, config: E.EstimatorConfig) -> dict:
    """The arguments of :func:`jaxest.biped.steps.prepare_steps` for ``log``."""
    kms = config.model == "KMS"
    return dict(
        plan=log.plan(), imu=log.imu(), imu_mask=log.imu_mask, t=log.t, dt=log.dt,
        config=config,
        ft_right={"force": log.ft_right_force, "torque": log.ft_right_torque} if kms else None,
        ft_left={"force": log.ft_left_force, "torque": log.ft_left_torque} if kms else None,
        ft_mask=(log.ft_right_mask & log.ft_left_mask) if kms else None,
        stance=_sensed_stance(log, config), g=float(log.robot.get("g", 9.81)))


def reads_force_sensors(config: E.EstimatorConfig) -> bool:
    """Whether ``config`` uses a log's ``/ft/right`` and ``/ft/left``: KMS's inputs (which
    need them), or the stance-gap rows' sensed stance (``ft_stance``, used where present)."""
    return config.model == "KMS" or (config.terrain and config.ft_stance is not None)


def read_log_for(path: str | Path, config: E.EstimatorConfig, *,
                 require_truth: bool = False) -> io.Log:
    """:func:`jaxest.io.read_log` of ``path`` as ``config`` needs it: the force sensors
    decoded where it uses them (:func:`reads_force_sensors`; required for KMS), else left
    unread. Where they serve the sensed stance only, a broken wrench message does not refuse
    the log: it is read again without them, and its warnings say so (the plan's stance then
    stands).

    Raises:
        jaxest.io.LogFormatError: the log breaks LOG_FORMAT.md where ``config`` needs it.
    """
    kms = config.model == "KMS"
    if not reads_force_sensors(config):
        return io.read_log(path, require_truth=require_truth, read_ft=False)
    try:
        return io.read_log(path, require_ft=kms, require_truth=require_truth)
    except io.LogFormatError as exc:
        if kms or exc.topic not in ("/ft/right", "/ft/left"):
            raise
        broken = exc
    log = io.read_log(path, require_truth=require_truth, read_ft=False)
    note = (f"{broken}; the force sensors are left unread, the stance-gap rows follow the "
            "plan's stance")
    return log._replace(warnings=(*log.warnings, note))


def _sensed_stance(log: io.Log, config: E.EstimatorConfig) -> np.ndarray | None:
    """The stance array of :func:`_sensed` (what the prepared steps take), or None."""
    sensed = _sensed(log, config)
    return None if sensed is None else sensed.stance


def _sensed(log: io.Log, config: E.EstimatorConfig) -> E.SensedStance | None:
    """Each foot's stance from its force sensor (:func:`jaxest.biped.steps.sensed_stance`),
    with ``config.terrain`` and ``config.ft_stance``; None without them or without any
    force-sensor sample in the log (the plan's stance)."""
    if not config.terrain or config.ft_stance is None or not (
            log.ft_right_mask.any() or log.ft_left_mask.any()):
        return None
    robot = bparams.robot_params(log.robot)
    weight = float(robot.m) * float(robot.g)
    return E.sensed_stance(
        np.stack([log.ft_right_force[:, 2], log.ft_left_force[:, 2]], -1),
        np.stack([log.ft_right_mask, log.ft_left_mask], -1),
        np.stack([log.right_foot_position[:, 2], log.left_foot_position[:, 2]], -1),
        weight=weight, fraction=config.ft_stance, swing_height=config.swing_height)


def stance_text(log: io.Log, config: E.EstimatorConfig) -> str | None:
    """Where the stance-gap rows' stance comes from, one line of text (the run's console
    line and the output's metadata): ``"force sensors (right, left)"``, or per foot what
    stood instead (e.g. ``"right: force sensor; left: plan (the sensor agrees with the plan
    on 42 % of the steps)"``), or ``"plan (no force sensors)"``, ``"plan (ft_stance off)"``;
    None for an estimator without the rows (no terrain)."""
    if not config.terrain:
        return None
    if config.ft_stance is None:
        return "plan (ft_stance off)"
    sensed = _sensed(log, config)
    if sensed is None:
        return "plan (no force sensors)"
    if sensed.source == ("sensor", "sensor"):
        return "force sensors (right, left)"
    right, left = (f"force {src}" if src.startswith("sensor")
                   else f"plan ({src.removeprefix('plan: ')})" for src in sensed.source)
    return f"right: {right}; left: {left}"


def imu_notches(log: io.Log, config: E.EstimatorConfig) -> str | None:
    """The notches ``config.imu_notch`` applies to this log's IMU, as one line of text
    (:func:`jaxest.core.notch.describe`); None without notches."""
    if config.imu_notch is None:
        return None
    return notch.describe(notch.find_imu_notches(log.imu(), log.imu_mask, log.t, config.imu_notch))


def params_from_log(
    log: io.Log, source: str, config: E.EstimatorConfig, tuned: dict | None = None
) -> E.EstimatorParams:
    """Estimator parameters: the log's robot metadata (table F.1 for missing keys), contact
    table F.2 (its stiffness, damping and friction from the robot metadata where given,
    :data:`jaxest.io.CONTACT_ROBOT_KEYS`), and, if given, a tuned parameter file's values
    (see :func:`load_params`)."""
    robot = bparams.robot_params(log.robot)
    contact = bparams.CONTACT._replace(**{k: np.float64(log.robot[k])
                                          for k in io.CONTACT_ROBOT_KEYS if k in log.robot})
    params = E.default_params(source, config, bparams.BipedParams(robot, contact))
    if not tuned:
        return params
    if "P0_diag" in tuned:
        params = params._replace(P0=jnp.diag(jnp.asarray(tuned["P0_diag"], jnp.float64)))
    paths = tuned.get("model_paths", {})
    for name, factor in tuned.get("model_multipliers", {}).items():
        if name not in paths:
            raise ValueError(f"parameter file scales {name!r} but gives no model_paths entry")
        try:
            old = get_path(params, paths[name])
        except ValueError:
            raise ValueError(f"parameter file scales {paths[name]!r}, which the estimator's "
                             "parameters do not have") from None
        params = set_path(params, paths[name], old * float(factor))
    return params


load_params = tuned_file.read
"""Read a tuned-parameter file (written by ``jaxest tune``), checked (:func:`jaxest.tuned.read`)."""


def noise_for(source: str, config: E.EstimatorConfig, tuned: dict | None = None) -> Noise:
    """The preset Q and R (tables F.5/F.6), or a tuned file's: its full matrices (``Q_full``,
    ``R_full``, Cholesky parameterisations) where present, else its diagonals."""
    if tuned is None:
        return E.noise_preset(source, config)

    def matrix(name):
        if f"{name}_full" in tuned:
            return jnp.asarray(tuned[f"{name}_full"], jnp.float64)
        return jnp.diag(jnp.asarray(tuned[f"{name}_diag"], jnp.float64))

    Q, R = matrix("Q"), matrix("R")
    if Q.shape[0] != config.n or R.shape[0] != config.m:
        raise ValueError(
            f"parameter file is for n={Q.shape[0]}, m={R.shape[0]}; the configured estimator "
            f"has n={config.n}, m={config.m} (model/meas/extension mismatch)")
    return Noise(Q, R)


def _lean(result, steps, gamma):
    """The per-step outputs users read, from a chunk's full FilterResult (one log)."""
    com = jax.vmap(lambda x, u: E.com_estimate(x, u, gamma))(result.filtered.mean, steps.u)
    q, dof = diagnostics.nis(result)
    return (
        result.filtered.mean,
        jnp.diagonal(result.filtered.cov, axis1=-2, axis2=-1),
        com[0], com[1], result.log_likelihood, q, dof,
        result.aux.iterations, result.aux.converged, result.reset,
        H.covariance_flags(result.filtered.mean, result.filtered.cov),
    )


def _batch_health(cov_flags, nis, dof, valid, config: H.HealthConfig):
    """Whole-log health of a batch: cov_flags, nis, dof, valid (B, T) numpy arrays ->
    (flags (B, T), nis_ratio (B, T), HealthSummary with (B,) leaves), in numpy on the host
    (a compiled program of its own cost more to compile or load than it runs)."""
    nis_flags, ratio = H.nis_window(nis, dof, config)
    step = H.StepHealth(cov_flags | nis_flags, ratio)
    return step.flags, ratio, H.summarize(step, valid)


CHUNK = 1024
"""Steps per compiled chunk of the filter (the default of every function here, of
:class:`jaxest.batch.Settings` and of ``jaxest filter --chunk``). Every log is padded to whole
chunks, and a padded step costs as much as a real one or more (it repeats the last row's
inputs): a 6 s log (3000 steps) runs 3072 steps in chunks of 1024 and 4096 in chunks of 2048.
Measured on 2026-12-24 (2-core machine), `jaxest filter data/walk.mcap` with its programs
compiled, the two sizes in alternation six times: 0.1-0.6 s less wall and 0.5-0.7 s less CPU
time with 1024 in every pair; on a 30,720-step log the two are level within the noise. The
estimates do not depend on it (bit-identical)."""


@functools.lru_cache(maxsize=None)
def _model(config: E.EstimatorConfig):
    """The estimator's model; with ``config.reset`` its reset hook also restarts a filter
    whose posterior went non-finite or lost positive definiteness (cached, so that jit reuses
    the compilation)."""
    model = E.make_model(config)
    return H.with_divergence_reset(model) if config.reset else model


_vmap_filter = jax.vmap(ekf.filter, in_axes=(None, 0, None, 0, 0))
_vmap_lean = jax.vmap(_lean, in_axes=(0, 0, 0))
_batch_filter = jax.jit(_vmap_filter)
_batch_lean = jax.jit(_vmap_lean)


def _filter_chunk(model, params, noise, belief, seg) -> tuple:
    """One time chunk of a batch, filtering only: the lean per-step outputs (see
    :func:`_lean`) and the last posterior's mean and covariance, as one flat tuple."""
    if seg.z.shape[0] == 1:  # one log: the same filter without vmap, half the tracing time
        params, belief, seg = jax.tree_util.tree_map(lambda a: a[0], (params, belief, seg))
        res = ekf.filter(model, params, noise, belief, seg)
        out = (*_lean(res, seg, params.gamma), res.filtered.mean[-1], res.filtered.cov[-1])
        return tuple(a[None] for a in out)
    res = _vmap_filter(model, params, noise, belief, seg)
    return (*_vmap_lean(res, seg, params.gamma), res.filtered.mean[:, -1],
            res.filtered.cov[:, -1])


_batch_chunk = jax.jit(_filter_chunk, static_argnums=0)


def chunk_program(config: E.EstimatorConfig) -> tuple[Any, str]:
    """``(fn, key)`` of the filter's chunk program for ``config``: ``fn(*args)`` is
    :func:`_filter_chunk` of ``args = (params, noise, belief, seg)`` (e.g.
    :func:`chunk_arguments`), and ``key`` names its static choices for
    :func:`jaxest.cache.stored_program`."""
    return functools.partial(_filter_chunk, _model(config)), f"pipeline.filter_chunk {config!r}"


def _chunk_program(config: E.EstimatorConfig, args: tuple) -> cache.Program:
    """:func:`_filter_chunk` of ``args = (params, noise, belief, seg)``: the program stored
    on disk when the cache is on (:func:`jaxest.cache.stored_program`: no tracing in a later
    process), else the jit-compiled one."""
    model = _model(config)
    fn, key = chunk_program(config)
    stored = cache.stored_program(fn, args, key=key)
    return stored or cache.Program(lambda *a: _batch_chunk(model, *cache.committed(a)),
                                   lambda *a: _batch_chunk.lower(model, *cache.committed(a)))


_batch_smooth_last = jax.jit(jax.vmap(lambda r: rts_smoother(r).smoothed))
_batch_smooth = jax.jit(jax.vmap(lambda r, b: rts_smoother(r, b).smoothed))
_batch_boundary = jax.jit(jax.vmap(boundary))


_batch_prior = jax.jit(jax.vmap(E.initial_belief))


def _stack_batch(steps_list, params_list, length: int):
    """The first ``length`` steps of a batch, padded (B, length) on the host (numpy), the
    stacked params and the priors (B, ...)."""
    batch = core_data.window_steps_host(list(steps_list), 0, length)
    params = jax.device_put(jax.tree_util.tree_map(lambda *a: np.stack(a), *params_list))
    return batch, params, _batch_prior(params, batch)


def chunk_arguments(config: E.EstimatorConfig, n_logs: int = 1, *, chunk: int = CHUNK,
                    source: str = "SIM") -> tuple:
    """Arguments ``(params, noise, belief, steps)`` of the filter's chunk program for a batch
    of ``n_logs`` logs, from a dummy log: the shapes and types :func:`estimate_steps` passes
    (its values do not matter to a compilation)."""
    T = 2  # any length: estimate_steps pads every log to whole chunks
    plan = {k: np.zeros((T,) + shape, bool if k == "switch" else float)
            for k, shape in schema.plan_shapes().items()}
    imu = {"orientation": np.tile([0.0, 0.0, 0.0, 1.0], (T, 1)),
           "angular_velocity": np.zeros((T, 3)), "linear_acceleration": np.zeros((T, 3))}
    ft = {"force": np.zeros((T, 3)), "torque": np.zeros((T, 3))}
    kms = config.model == "KMS"
    steps = E.prepare_steps(plan, imu, np.ones(T, bool), np.arange(T) * 0.002,
                            np.full(T, 0.002), config, ft_right=ft if kms else None,
                            ft_left=ft if kms else None,
                            ft_mask=np.ones(T, bool) if kms else None)
    params = E.default_params(source, config, bparams.BipedParams(
        bparams.LOLA, bparams.CONTACT))
    batch, params_b, belief = _stack_batch([steps] * n_logs, [params] * n_logs, chunk)
    return params_b, noise_for(source, config), belief, batch


def compile_estimator(config: E.EstimatorConfig, n_logs: int = 1, *, chunk: int = CHUNK,
                      source: str = "SIM") -> None:
    """Compile what :func:`estimate_steps` runs for a batch of ``n_logs`` logs (filtering
    only), without running it: e.g. in a thread while the logs are still being simulated or
    read, so that compilation and that work overlap. The compiled programs land in JAX's
    cache, which the later :func:`estimate_steps` call with the same batch size hits."""
    args = chunk_arguments(config, n_logs, chunk=chunk, source=source)
    _chunk_program(config, args).lower(*args).compile()


def _n_chunks(steps_list: Sequence[Steps | core_data.StepRows], chunk: int) -> int:
    """Time chunks of a batch: its longest log's steps in whole chunks (at least one)."""
    return max(1, -(-max(core_data.steps_length(s) for s in steps_list) // chunk))


class Chunk(NamedTuple):
    """One time chunk of a batch's filter (:func:`estimate_chunks`), numpy, leading axes
    (B, n) for the chunk's n steps from ``start`` (padded past a log's end).

    lean: the per-step outputs of :class:`LogEstimate` from ``mean`` to ``reset``, in its
    field order (mean, P_diag, com_position, com_velocity, log_likelihood, nis, dof,
    iterations, converged, reset); health (B, n) int32 flags and nis_ratio (B, n): the
    health of :mod:`jaxest.core.health`, as of the whole log.
    """

    start: int
    lean: tuple
    health: np.ndarray
    nis_ratio: np.ndarray

    def log(self, b: int, n: int) -> "LogEstimate":
        """Log ``b``'s first ``n`` steps of the chunk (no smoothing, no health summary)."""
        return LogEstimate._make([*(a[b, :n] for a in self.lean), None, None,
                                  self.health[b, :n], self.nis_ratio[b, :n], None])


def estimate_chunks(
    steps_list: Sequence[Steps | core_data.StepRows],
    params_list: Sequence[E.EstimatorParams],
    noise: Noise,
    config: E.EstimatorConfig,
    *,
    chunk: int = CHUNK,
    progress=None,
    health_config: H.HealthConfig = H.HealthConfig(),
) -> Iterator[Chunk]:
    """Filter a batch of prepared logs a time chunk at a time, yielding each chunk's outputs
    (:class:`Chunk`) as it is done: what :func:`estimate_steps` collects, for a caller that
    writes as the filter goes (``jaxest filter``) and so never holds the whole estimate.

    ``progress(done_chunks, total_chunks)`` is called before the first chunk (with 0) and
    after each chunk. With ``config.reset`` a diverged filter restarts from the prior.
    Memory: the padded batch is made one chunk at a time (from ``steps_list``; a
    :class:`~jaxest.core.data.StepRows` log, :func:`step_rows_from_log`, makes only that
    chunk's steps), the filter holds one chunk of full covariances per log (chunk x n^2
    floats). The next chunk's steps are made on the host while the current chunk runs, and
    the next chunk is queued before the current one's outputs are yielded, so that it runs
    while the caller handles them (writes them).
    """
    n_chunks = _n_chunks(steps_list, chunk)
    first, params, belief = _stack_batch(steps_list, params_list, chunk)
    if progress is not None:  # before the first chunk, which compiles on first use
        progress(0, n_chunks)
    run = _chunk_program(config, (params, noise, belief, first))
    carry = H.nis_carry((len(steps_list),), health_config)
    running = run(params, noise, belief, first)  # one chunk of the padded batch at a time
    for c in range(n_chunks):
        *out, last_mean, last_cov = running
        if c + 1 < n_chunks:  # the next chunk: its steps made on the host while this one
            seg = core_data.window_steps_host(steps_list, (c + 1) * chunk, chunk)  # runs,
            running = run(params, noise, Gaussian(last_mean, last_cov), seg)  # then queued
        *lean, cov_flags = jax.device_get(tuple(out))  # so it runs while the caller works
        carry, nis_flags, ratio = H.nis_window_chunk(carry, lean[5], lean[6], health_config)
        yield Chunk(c * chunk, tuple(lean), cov_flags | nis_flags, ratio)
        if progress is not None:
            progress(c + 1, n_chunks)


def estimate_steps(
    steps_list: Sequence[Steps | core_data.StepRows],
    params_list: Sequence[E.EstimatorParams],
    noise: Noise,
    config: E.EstimatorConfig,
    *,
    chunk: int = CHUNK,
    smooth: bool = False,
    progress=None,
    health_config: H.HealthConfig = H.HealthConfig(),
) -> list[LogEstimate]:
    """Filter (and optionally smooth) a batch of prepared logs in time chunks.

    ``progress(done_chunks, total_chunks)`` is called before the first chunk (with 0) and
    after each chunk if given. Every log
    gets per-step health flags and a summary (:mod:`jaxest.core.health`, thresholds
    ``health_config``); with ``config.reset`` a diverged filter restarts from the prior.
    Memory: as :func:`estimate_chunks`, whose chunks this collects, plus the whole
    estimate; smoothing keeps every chunk's full result on the host until the backward pass.
    """
    if smooth:
        return _estimate_smoothed(steps_list, params_list, noise, config, chunk=chunk,
                                  progress=progress, health_config=health_config)
    B = len(steps_list)
    lengths = [core_data.steps_length(s) for s in steps_list]
    total = _n_chunks(steps_list, chunk) * chunk
    cols: list[np.ndarray] = []  # lean, health, nis_ratio (B, total, ...), filled per chunk
    for ch in estimate_chunks(steps_list, params_list, noise, config, chunk=chunk,
                              progress=progress, health_config=health_config):
        parts = (*ch.lean, ch.health, ch.nis_ratio)
        if not cols:
            cols = [np.empty((B, total) + a.shape[2:], a.dtype) for a in parts]
        for col, a in zip(cols, parts):
            col[:, ch.start:ch.start + a.shape[1]] = a
    *lean, flags, ratio = cols
    valid = np.arange(total)[None, :] < np.asarray(lengths)[:, None]
    summary = H.summarize(H.StepHealth(flags, ratio), valid)
    return _results(lean, flags, ratio, summary, lengths)


def _results(lean, flags, ratio, summary, lengths, sm_mean=None, sm_diag=None
             ) -> list[LogEstimate]:
    """One :class:`LogEstimate` per log from the batch's (B, T_padded, ...) columns."""
    results = []
    for b, T in enumerate(lengths):
        # mypy: *args of unknown length might also fill the fields given by keyword below
        results.append(LogEstimate(  # type: ignore[misc]
            *(col[b, :T] for col in lean),
            smoothed_mean=None if sm_mean is None else sm_mean[b, :T],
            smoothed_P_diag=None if sm_diag is None else sm_diag[b, :T],
            health=flags[b, :T],
            nis_ratio=ratio[b, :T],
            health_summary=H.HealthSummary(*(np.asarray(v[b]) for v in summary)),
        ))
    return results


def _estimate_smoothed(steps_list, params_list, noise, config, *, chunk, progress,
                       health_config) -> list[LogEstimate]:
    """:func:`estimate_steps` with the RTS smoother: every chunk's full result kept on the
    host, then the backward pass chunk by chunk."""
    model = _model(config)
    B = len(steps_list)
    lengths = [core_data.steps_length(s) for s in steps_list]
    n_chunks = _n_chunks(steps_list, chunk)
    first, params, belief = _stack_batch(steps_list, params_list, chunk)
    cols: list[np.ndarray] = []  # the lean outputs (B, n_chunks * chunk, ...), filled per chunk
    fulls = []
    if progress is not None:
        progress(0, 2 * n_chunks)
    seg = first
    for c in range(n_chunks):
        res = _batch_filter(model, *cache.committed((params, noise, belief, seg)))
        belief = Gaussian(res.filtered.mean[:, -1], res.filtered.cov[:, -1])
        running = _batch_lean(res, seg, params.gamma)
        if c + 1 < n_chunks:  # the next chunk's steps, made on the host while this one runs
            seg = core_data.window_steps_host(steps_list, (c + 1) * chunk, chunk)
        lean = jax.device_get(running)
        fulls.append(jax.device_get(res))
        if not cols:
            cols = [np.empty((B, n_chunks * chunk) + a.shape[2:], a.dtype) for a in lean]
        for col, a in zip(cols, lean):
            col[:, c * chunk:(c + 1) * chunk] = a
        if progress is not None:
            progress(c + 1, 2 * n_chunks)

    parts: list[Any] = [None] * n_chunks  # (mean, P_diag) per chunk, filled below
    nxt = None
    for c in reversed(range(n_chunks)):
        res = fulls[c]
        sm = _batch_smooth_last(res) if nxt is None else _batch_smooth(res, nxt)
        nxt = _batch_boundary(res, sm)
        parts[c] = (np.asarray(sm.mean), np.asarray(jnp.diagonal(sm.cov, axis1=-2, axis2=-1)))
        fulls[c] = None
        if progress is not None:
            progress(n_chunks + (n_chunks - c), 2 * n_chunks)
    sm_mean = np.concatenate([p[0] for p in parts], axis=1)
    sm_diag = np.concatenate([p[1] for p in parts], axis=1)

    cov_flags = cols.pop()
    valid = np.arange(cov_flags.shape[1])[None, :] < np.asarray(lengths)[:, None]
    flags, ratio, summary = _batch_health(cov_flags, cols[5], cols[6], valid, health_config)
    return _results(cols, flags, ratio, summary, lengths, sm_mean, sm_diag)


class Errors(NamedTuple):
    """Errors versus truth (:func:`truth_errors`).

    filter, reference: RMSE per state of :data:`jaxest.evaluation.STATES` (``phi_V``,
    ``z_V``, ``y_V``, ``dphi_V``, ``dz_V``, ``dy_V``, the same for S, ``com_x`` ..
    ``vcom_z``) of the estimate and of the trivial reference (raw IMU, zero or the plan,
    :data:`jaxest.evaluation.REFERENCES`). table: the full comparison
    (:func:`jaxest.evaluation.compare`: peaks, truth RMS, the rates' lags).
    """

    filter: dict
    reference: dict
    table: dict


SUMMARY_STATES = ("phi_V", "phi_S", "dphi_V", "dphi_S", "z_V", "z_S", "dz_V", "dz_S",
                  "dy_V", "dx_S")
"""The states of the one-line summary (:func:`format_errors`)."""


def format_errors(errs: dict) -> str:
    """One line of an :class:`Errors` dict: ``phi_V=... phi_S=... ... dx_S=...``."""
    return "  ".join(f"{k}={errs[k]:.2e}" for k in SUMMARY_STATES)


def truth_errors(est: LogEstimate, steps: Steps | None, log: io.Log) -> Errors | None:
    """Every state's RMSE versus ``/truth`` for the estimate and for the trivial reference
    (:mod:`jaxest.evaluation`), or None without truth. ``steps`` is not needed (kept for
    the callers' convenience)."""
    from jaxest import evaluation

    table = evaluation.compare(log, est.mean, est.com_position, est.com_velocity)
    if table is None:
        return None
    return Errors({k: v["rmse"] for k, v in table.items()},
                  {k: v["reference_rmse"] for k, v in table.items()}, table)


read_topics = io.read_topics  # its home was here


def base_config(estimator: str | None, tuned: dict | None = None) -> E.EstimatorConfig:
    """The estimator a run starts from: the named one ("robust", "thesis"), else the tuned
    file's own configuration (what it was fitted with), else robust. Raises ``ValueError``
    for an unknown name or a tuned file's bad configuration."""
    if estimator is not None:
        if estimator not in E.ESTIMATORS:
            raise ValueError(f"estimator must be one of {sorted(E.ESTIMATORS)}, got {estimator!r}")
        return E.ESTIMATORS[estimator]
    fitted = (tuned or {}).get("config")
    if fitted is not None:
        try:
            return E.config_from_dict(fitted)
        except TypeError as exc:
            raise ValueError(str(exc)) from exc
    return E.ESTIMATORS["robust"]


class SettingError(ValueError):
    """A setting :func:`estimator_config` refuses; ``option`` names it (``"estimator"``,
    ``"params"``, ``"imu_notch"`` or None for a combination of settings)."""

    def __init__(self, message: str, option: str | None = None):
        super().__init__(message)
        self.option = option


def estimator_config(
    estimator: str | None = None,
    tuned: dict | None = None,
    *,
    model: str | None = None,
    meas: str | None = None,
    theta: float | None = None,
    solver: str | None = None,
    imu_mode: str | None = None,
    imu_notch: str | None = None,
    external_force: bool | None = None,
    reset: bool | None = None,
    ft_stance: bool | None = None,
) -> E.EstimatorConfig:
    """The estimator a run uses, from the options every command shares (``jaxest filter``,
    ``evaluate``, ``tune``, the study): :func:`base_config` of ``estimator`` and ``tuned``,
    then every setting that is not None, in the command line's spellings: ``model`` KON|KMS,
    ``meas`` IMU|FULL|ACC (either case), ``theta`` the theta method's parameter, ``solver``
    newton|linear, ``imu_mode`` hold|mask, ``imu_notch`` off|auto|frequencies
    (:func:`jaxest.core.notch.parse_notch`), ``ft_stance`` on (the default estimator's
    fraction, :class:`~jaxest.biped.config.EstimatorConfig`) or off (None: the plan's stance).

    Raises:
        SettingError: naming the option (an unknown estimator, a bad notch, the tuned file's
            unreadable configuration, or settings that do not go together).
    """
    import dataclasses

    from jaxest.core.theta import Solver, with_settings

    try:
        base = base_config(estimator, tuned)
    except ValueError as exc:
        raise SettingError(str(exc), "estimator" if estimator is not None else "params") from None
    kw: dict = {}
    if model is not None:
        kw["model"] = model.upper()
    if meas is not None:
        kw["meas"] = meas.upper()
    if theta is not None or solver is not None:
        kw["theta"] = with_settings(base.theta, theta, cast("Solver | None", solver))
    if imu_mode is not None:
        kw["imu_mode"] = imu_mode
    if imu_notch is not None:
        try:
            kw["imu_notch"] = notch.parse_notch(imu_notch)
        except ValueError as exc:
            raise SettingError(str(exc), "imu_notch") from None
    if external_force is not None:
        kw["external_force"] = bool(external_force)
    if ft_stance is not None:
        kw["ft_stance"] = (base.ft_stance or E.EstimatorConfig().ft_stance) if ft_stance else None
    if reset is not None:
        kw["reset"] = bool(reset)
    try:
        return dataclasses.replace(base, **kw)
    except ValueError as exc:
        raise SettingError(str(exc)) from None


def fitted_differences(config: E.EstimatorConfig,
                       tuned: dict | None) -> list[tuple[str, object, object]]:
    """``(setting, fitted, used)`` for each setting of ``config`` other than the one the tuned
    file was fitted with (its ``config``; ``reset`` does not count): a fit's noise is right
    for its own estimator only, so the commands warn about each."""
    import dataclasses

    fitted = (tuned or {}).get("config")
    if fitted is None:
        return []
    was = E.config_from_dict(fitted)
    return [(f.name, getattr(was, f.name), getattr(config, f.name))
            for f in dataclasses.fields(config)
            if f.name != "reset" and getattr(was, f.name) != getattr(config, f.name)]


class Filtered(NamedTuple):
    """What :func:`filter_log` returns: the log read, its estimate, the estimator run."""

    log: io.Log
    estimate: LogEstimate
    config: E.EstimatorConfig

    def frame(self):
        """The estimate as a pandas DataFrame (:mod:`jaxest.tables`' columns)."""
        from jaxest import tables

        return tables.estimate_frame(self.log.t_ns, self.estimate, self.config)


def filter_log(
    path: str | Path,
    out: str | Path | None = None,
    *,
    estimator: str | E.EstimatorConfig | None = None,
    params: str | Path | dict | None = None,
    preset: str | None = None,
    smooth: bool = False,
    chunk: int = CHUNK,
    compilation_cache: bool = True,
    **settings,
) -> Filtered:
    """Filter one log file in one call, as ``jaxest filter LOG -o OUT`` does.

    ``estimator``: "robust" (the default), "thesis" or an :class:`EstimatorConfig`; None takes
    the tuned file's own configuration if ``params`` is given, else robust. ``settings``
    replace single fields of it (``model="KMS"``, ``meas="FULL"``, ``imu_notch=...``).
    ``params``: a tuned-parameter file of ``jaxest tune`` (path or its dict). ``preset``:
    "SIM" or "REAL" (default: the log's source). With ``out``, also writes the estimate file
    (:func:`write_outputs`). ``compilation_cache``: turn on jaxest's compilation cache and
    stored programs (:func:`jaxest.cache.enable_compilation_cache`, as every command does)
    unless a cache folder is already set, so that a later call, in this process or the next,
    does not compile again. The log is read as the commands read it (:func:`read_log_for`:
    the force sensors where the estimator uses them). Raises
    :class:`jaxest.io.LogFormatError` for a refused log and ``ValueError`` for a bad
    parameter file or setting.
    """
    import dataclasses

    if (compilation_cache and cache.programs_dir() is None
            and not cast(Any, jax.config).jax_compilation_cache_dir):  # not in jax's stubs
        cache.enable_compilation_cache()

    tuned = load_params(params) if isinstance(params, (str, Path)) else (
        None if params is None else tuned_file.check(params, "params"))
    config = estimator if isinstance(estimator, E.EstimatorConfig) else \
        base_config(estimator, tuned)
    config = dataclasses.replace(config, **settings)
    log = read_log_for(path, config)
    source = source_preset(log, preset)
    steps = steps_from_log(log, config)
    est = estimate_steps([steps], [params_from_log(log, source, config, tuned)],
                         noise_for(source, config, tuned), config, chunk=chunk,
                         smooth=smooth)[0]
    if out is not None:
        write_outputs(out, log, est, config=config)
    return Filtered(log, est, config)
