"""``jaxest tune``: fit Q and R (and optionally P0, model parameters) on logs.

:func:`tune_command` takes the logs, the output path and a :class:`TuneOptions` (the one
options object of the command line, the Python API and the study). It prints a summary (to
``stream``, stdout by default) and returns an exit code (0 ok, 2 bad input). Errors and
warnings go to stderr and to the "jaxest" logger.
"""

from __future__ import annotations

import dataclasses
import hashlib
import logging
import os
import sys
import time
from typing import Mapping, NamedTuple, Sequence, cast

import jax
import numpy as np

import jaxest  # noqa: F401  (float64)
from jaxest import pipeline
from jaxest.biped import estimator as E
from jaxest.core.paths import get_path, set_path
from tuning import linearized as L
from tuning import objectives as O
from tuning import output
from tuning.fit import FitConfig, fit
from tuning.biped import BIPED_MODEL_PATHS, biped_parameterization, biped_rate_objective

OBJECTIVES = ("nll", "nll_all", "truth", "rate")
LIKELIHOODS = ("nll", "nll_all")
GRADIENTS = ("auto", "exact", "frozen", "linearized")
"""How the tuning gradient treats the EKF's Jacobians: differentiated (exact), held fixed
(frozen), or the Adam steps run on the filter's affine stand-in (:mod:`tuning.linearized`);
auto: linearized where the stand-in follows the options, else exact
(:func:`resolve_gradient`)."""

SCORED_STATES: dict[str, int] = {"phi_V": 0, "z_V": 1, "dphi_V": 3, "dz_V": 4, "dy_V": 5,
                                 "phi_S": 6, "z_S": 7, "dphi_S": 9, "dz_S": 10, "dx_S": 11}
"""The states the truth objective scores (index in (x_V, x_S)): inclination, height, rate,
vertical and horizontal velocity per plane. The horizontal positions are left out: nothing
measures them under z_acc, and they drift under any Q."""

SENSOR_COMPONENTS: dict[str, tuple[int, ...]] = {"FULL": (0, 3, 6, 9), "ACC": tuple(range(8)),
                                               "IMU": tuple(range(8))}
"""Components of z the likelihood scores, per measurement model: under z_full the IMU's
inclinations and rates. z_full's heights, positions and their rates are integrated from the
filter's own last estimate (eq. 3.34-3.36), so their innovations measure the model against
itself; their likelihood only grows as their R shrinks. Their R keeps its preset value.
The eight components of z_acc and of the IMU model are all sensor data; the terrain's
stance-gap rows after them are a constraint, not a sensor, and keep their R too."""

logger = logging.getLogger("jaxest")


def _complain(text: str) -> None:
    """An ``error: ...`` or ``warning: ...`` line: on stderr and to the "jaxest" logger."""
    print(text, file=sys.stderr)
    level, _, message = text.partition(": ")
    logger.log(logging.WARNING if level == "warning" else logging.ERROR, message)


NEES_WEIGHT = 0.01
"""Weight of the NEES calibration term of the truth objective (keeps P honest without
trading accuracy for it)."""


def state_rmse(problem: O.Problem, theta, batch: O.Batch, states) -> dict[int, float]:
    """RMSE versus truth of the filter under ``theta`` on ``batch``, all logs pooled:
    ``{state index: RMSE}`` for ``states``."""
    def mse(th, b):
        sq, _, ok = O._truth_terms(problem, th, b, None, None)
        return O.pooled_mse(sq, ok)

    rmse = np.sqrt(np.asarray(jax.jit(mse)(theta, batch)))
    return {int(i): float(rmse[i]) for i in states}


def default_fit_r(objective: str, config: E.EstimatorConfig) -> bool:
    """Whether a fit frees R when the user does not say: only for a likelihood under the
    thesis's pseudo-measurements (z_full, z_acc), whose R the thesis set by hand. Under the
    IMU measurement model (the default estimator) R is the sensors' level (the presets), and
    a likelihood of one-step innovations, which sees the accelerometer's white noise rather
    than the slow model errors that R covers, trusted the accelerometer 50-1300 times more
    and lost on held-out logs; with R kept, it beats the presets (docs/tuning.md). The truth
    objective keeps R too: its RMSE cannot tell a joint scaling of Q, R and P0."""
    return objective in LIKELIHOODS and config.meas != "IMU"


def frozen_r_mask(m: int, components: Sequence[int] | None, fit_r: bool) -> np.ndarray | None:
    """(m,) bool, True for the entries of R the fit keeps: all without ``fit_r``; else those
    outside the scored ``components`` (None: all scored, nothing frozen)."""
    if not fit_r:
        return np.ones(m, bool)
    if components is None:
        return None
    frozen = np.ones(m, bool)
    frozen[list(components)] = False
    return frozen


def read_logs(paths: Sequence[str], config: E.EstimatorConfig, source: str | None,
              need_truth: bool):
    """Read logs (LOG_FORMAT.md) for ``config``: (logs, preset names, Steps, params) per log."""
    logs = [pipeline.read_log_for(p, config, require_truth=need_truth) for p in paths]
    src = [pipeline.source_preset(lg, source) for lg in logs]
    steps = [pipeline.steps_from_log(lg, config) for lg in logs]
    params = [pipeline.params_from_log(lg, s, config) for lg, s in zip(logs, src)]
    return logs, src, steps, params


def with_model_uncertainty(logs, steps, params, uncertainty: Mapping[str, float]):
    """Each log once more per (parameter, factor f) of ``uncertainty`` and direction: filtered
    with that model parameter times f and times 1/f, so that the likelihood sees model errors
    of the stated size (one parameter at a time: 1 + 2 k copies of every log for k entries).

    uncertainty: short names of :data:`tuning.biped.BIPED_MODEL_PATHS` (or dotted paths into
    ``EstimatorParams``) to factors > 1. Returns the lists extended.

    Raises:
        ValueError: an unknown parameter or a factor that is not above 1.
    """
    out_logs, out_steps, out_params = list(logs), list(steps), list(params)
    for name, f in uncertainty.items():
        if not (np.isfinite(f) and f > 1.0):
            raise ValueError(f"model uncertainty {name}={f!r}: the factor must be above 1")
        path = BIPED_MODEL_PATHS.get(name, name)
        for lg, st, pr in zip(logs, steps, params):
            try:
                value = get_path(pr, path)
            except ValueError:
                raise ValueError(f"unknown model parameter {name!r} in the model uncertainty; "
                                 f"use one of {', '.join(BIPED_MODEL_PATHS)}") from None
            for g in (f, 1.0 / f):
                out_logs.append(lg)
                out_steps.append(st)
                out_params.append(set_path(pr, path, value * g))
    return out_logs, out_steps, out_params


def parse_uncertainty(items: Sequence[str]) -> dict[str, float]:
    """``["theta_S=2", ...]`` (the CLI's ``--model-uncertainty``) as ``{name: factor}``."""
    out = {}
    for item in items:
        name, sep, value = (part.strip() for part in item.partition("="))
        try:
            out[name] = float(value)
        except ValueError:
            sep = ""
        if not (sep and name):
            raise ValueError(f"--model-uncertainty {item!r}: expected NAME=FACTOR, e.g. "
                             "theta_S=2")
    return out


def log_batch(logs, steps, params, remat_chunk: int | None, need_truth: bool,
              new_samples_only: bool = False) -> O.Batch:
    """The padded :class:`~tuning.objectives.Batch` of read logs (T a multiple of
    ``remat_chunk``), with their truth when ``need_truth``; ``new_samples_only``: the
    likelihood scores only the steps where a new IMU sample arrived (its ``score_mask``)."""
    T = max(int(s.z.shape[0]) for s in steps)
    if remat_chunk:
        T = -(-T // remat_chunk) * remat_chunk
    truth = mask = None
    if need_truth:
        truth = [np.concatenate([lg.truth.x_V, lg.truth.x_S], axis=1) for lg in logs]
        mask = [np.asarray(lg.truth.mask, bool) for lg in logs]
    score = [np.asarray(lg.imu_mask, bool) for lg in logs] if new_samples_only else None
    return O.make_batch(steps, list(params), truth=truth, truth_mask=mask, score_mask=score,
                        length=T)


def _remat_problem(chunk) -> str | None:
    """What is wrong with a ``remat_chunk`` option ("auto", None or a number of steps), or
    None."""
    if chunk == "auto" or chunk is None:
        return None
    if isinstance(chunk, bool) or not isinstance(chunk, int) or chunk < 0:
        return f"--remat-chunk must be a number of steps (0: never), got {chunk!r}"
    return None


def _remat_chunk(o: "TuneOptions", steps: Sequence) -> int | None:
    """``o.remat_chunk`` (checked by :func:`_remat_problem`) resolved for the training logs'
    steps: "auto" by :func:`auto_remat_chunk` for one minibatch (the gradient runs over one
    at a time), 0 as None."""
    if o.remat_chunk == "auto":
        per_batch = min(o.batch_size or len(steps), len(steps))
        tape = LINEARIZED_TAPE_BYTES_PER_STEP if o.gradient == "linearized" else None
        return auto_remat_chunk(per_batch, max(int(s.z.shape[0]) for s in steps),
                                tape_bytes=tape)
    return cast("int | None", o.remat_chunk) or None  # a number after _remat_problem


class TuneOptions(NamedTuple):
    """Everything ``jaxest tune`` can be told besides its logs and output file: one object
    for the command line (``jaxest tune``), the Python API (:func:`tune_command`) and the
    tuning study (``studies.tuning_study``).

    The estimator (as :func:`jaxest.pipeline.estimator_config` takes it): estimator
    ("robust" or "thesis"); model, meas, external_force, ft_stance, theta, solver, imu_mode,
    imu_notch (None keeps the estimator's). theta: theta-method parameter of the transition (0: the
    thesis's explicit Euler, much faster to compile); solver: "newton", or "linear" (one
    Newton iteration, :mod:`jaxest.core.theta`). imu_mode: "hold" (the thesis's re-use of
    each IMU sample at every step; the likelihood scores each sample at the step it arrived)
    or "mask" (each sample once). imu_notch: "off", "auto" or "18,31,52" [Hz] (notch the
    IMU's resonances ahead of the filter, :mod:`jaxest.core.notch`); the file records it and
    ``jaxest filter --params`` applies it. source: "SIM"/"REAL" presets (None: from the log).

    What is fitted: objective, one of :data:`OBJECTIVES`: "nll" (innovation likelihood of
    the sensor components, any log), "nll_all" (of every component, with
    :func:`tuning.objectives.estimate_aware_innovation_cov`), "truth" (RMSE relative to the
    presets' + NEES calibration, synthetic logs with /truth), "rate" (smooth, low-lag
    rotation rate). kind: "diag" or "cholesky"; share_planes: one block for V and S; fit_p0:
    also diag(P0); fit_r: True fits R too, False keeps R at the presets, None (default):
    :func:`default_fit_r`; model_params: e.g. ("c_cont",
    "d_cont") multipliers (:data:`tuning.biped.BIPED_MODEL_PATHS`); model_uncertainty:
    ``{name: factor}``, every training log is also filtered with that parameter scaled by
    the factor and its inverse (:func:`with_model_uncertainty`).

    The optimiser (:class:`tuning.fit.FitConfig`): steps, lr, warmup, batch_size, seed,
    patience (early stopping on ``val``). Data and files: val (validation logs), resume /
    checkpoint (npz checkpoint to continue from / to write), remat_chunk (steps per
    rematerialised chunk of the backward pass; "auto" (default): :func:`auto_remat_chunk`;
    None or 0: never). gradient: "auto" (default: "linearized" where it follows the options,
    else "exact", :func:`resolve_gradient`), "exact", "frozen" (the EKF's Jacobians held
    fixed under differentiation, ``StateSpaceModel.differentiate_jacobians=False``: an
    approximate gradient without the model's second derivatives, docs/tuning.md), or
    "linearized" (the steps run on the EKF's affine stand-in, :mod:`tuning.linearized`,
    recorded again every ``relinearize_every`` steps; noise and P0 only).
    """

    estimator: str = "robust"
    model: str | None = None
    meas: str | None = None
    external_force: bool | None = None
    ft_stance: bool | None = None
    theta: float | None = None
    solver: str | None = None
    imu_mode: str | None = None
    imu_notch: str | None = None
    source: str | None = None
    objective: str = "nll"
    kind: str = "diag"
    share_planes: bool = False
    fit_p0: bool = False
    fit_r: bool | None = None
    model_params: Sequence[str] = ()
    model_uncertainty: Mapping[str, float] | None = None
    steps: int = 200
    lr: float = 0.05
    warmup: int = 10
    batch_size: int | None = None
    seed: int = 0
    patience: int | None = None
    val: Sequence[str] | None = None
    resume: str | None = None
    checkpoint: str | None = None
    remat_chunk: int | str | None = "auto"
    gradient: str = "auto"
    relinearize_every: int = 20


TAPE_BYTES_PER_STEP = 330e3
"""[bytes] What the gradient's tape keeps per step and log without rematerialisation (the
default estimator): `jaxest tune` on 8 logs x 3000 steps peaked at 9.2 GB, on one log at 2.4 GB
(2026-12-24, docs/tuning.md)."""

LINEARIZED_TAPE_BYTES_PER_STEP = 60e3
"""[bytes] The same for ``--gradient linearized`` (a linear Kalman filter's tape): 8 logs x
3072 steps peaked at 1.8 GB without rematerialisation (2026-12-25)."""

REMAT_CHUNK = 256
"""Steps per rematerialised chunk when :func:`auto_remat_chunk` turns it on."""


def physical_memory() -> int:
    """The machine's memory [bytes] (8 GiB where the system does not say)."""
    try:
        return int(os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (AttributeError, OSError, ValueError):
        return 8 << 30


def auto_remat_chunk(logs: int, steps: int, memory: int | None = None, *,
                     tape_bytes: float | None = None) -> int | None:
    """The remat chunk for a gradient over ``logs`` logs of ``steps`` steps at once:
    :data:`REMAT_CHUNK` where the plain tape (``tape_bytes`` per log-step, default
    :data:`TAPE_BYTES_PER_STEP`) would take more than a quarter of ``memory`` (default
    :func:`physical_memory`), else None (no rematerialisation: its program compiles 10-25 %
    faster; a step costs about the same either way, docs/tuning.md)."""
    memory = physical_memory() if memory is None else memory
    tape = TAPE_BYTES_PER_STEP if tape_bytes is None else tape_bytes
    return REMAT_CHUNK if logs * steps * tape > memory / 4 else None


def _linearized_refusal(o: TuneOptions, config: E.EstimatorConfig) -> str | None:
    """Why ``--gradient linearized`` cannot run these options, or None."""
    if o.model_params:
        return "--gradient linearized fits noise only, not --model-param"
    if config.acc_evaluation == "previous":
        return "--gradient linearized needs acc_evaluation='predicted'"
    return L.unsupported(E.make_model(config))  # resets, non-additive noise


def resolve_gradient(o: TuneOptions, config: E.EstimatorConfig) -> str:
    """``o.gradient``, with "auto" resolved: "linearized" (the Adam steps on the EKF's affine
    stand-in, about 15x faster a step than exact on the sample logs, docs/tuning.md) where
    it follows these options, else "exact" (a model parameter, resets,
    ``acc_evaluation="previous"``)."""
    if o.gradient != "auto":
        return o.gradient
    return "exact" if _linearized_refusal(o, config) else "linearized"


def _gradient_problem(o: TuneOptions, config: E.EstimatorConfig, exact: O.Problem):
    """``(problem, relinearize)`` the objective and :func:`tuning.fit.fit` take for
    ``o.gradient`` (resolved), or why ``--gradient linearized`` cannot run these options (a
    message)."""
    if o.gradient == "frozen":
        model = dataclasses.replace(exact.model, differentiate_jacobians=False)
        return exact._replace(model=model), None
    if o.gradient != "linearized":
        return exact, None
    refusal = _linearized_refusal(o, config)
    if refusal:
        return refusal
    return L.linearized_problem(exact), L.relinearizer(exact)


def tune_command(
    logs: Sequence[str],
    out: str,
    options: TuneOptions | None = None,
    *,
    progress: bool | str = True,
    stream=None,
    **changes,
) -> int:
    """Fit the biped estimator's noise on ``logs`` (MCAP logs, LOG_FORMAT.md) with
    ``options`` (:class:`TuneOptions`; keyword ``changes`` replace single fields of it, e.g.
    ``tune_command(logs, out, objective="truth", steps=50)``) and write ``out`` (the
    tuned-parameter file, :mod:`jaxest.tuned`). Prints a summary to ``stream`` (stdout by
    default), with a progress display unless ``progress`` is False. Returns the exit code:
    0, or 2 for bad input (named on stderr and the "jaxest" logger; nothing is written).
    """
    unknown = sorted(set(changes) - set(TuneOptions._fields))
    if unknown:
        raise TypeError(f"tune_command() got unknown options {unknown}; see TuneOptions")
    o = (options or TuneOptions())._replace(**changes)
    stream = sys.stdout if stream is None else stream
    choices = {"objective": OBJECTIVES, "gradient": GRADIENTS}
    wrong = [f"unknown {k} {getattr(o, k)!r}; use one of {', '.join(v)}"
             for k, v in choices.items() if getattr(o, k) not in v] + (
        [] if logs else ["no training logs given"]) + [
        m for m in [_remat_problem(o.remat_chunk)] if m]
    if wrong:
        _complain(f"error: {wrong[0]}")
        return 2
    try:
        config = pipeline.estimator_config(o.estimator, model=o.model, meas=o.meas,
                                           theta=o.theta, external_force=o.external_force,
                                           ft_stance=o.ft_stance,
                                           imu_mode=o.imu_mode, imu_notch=o.imu_notch,
                                           solver=o.solver)
        o = o._replace(gradient=resolve_gradient(o, config))
        need_truth = o.objective == "truth"
        # hold mode re-uses each IMU sample at every step until the next: the likelihood
        # scores each sample once, at the step it arrived
        new_only = o.objective in LIKELIHOODS and config.imu_mode == "hold"
        t0 = time.perf_counter()
        tr_logs, src, tr_steps, tr_params = read_logs(logs, config, o.source, need_truth)
        base_params = tr_params[0]
        if o.model_uncertainty:
            tr_logs, tr_steps, tr_params = with_model_uncertainty(
                tr_logs, tr_steps, tr_params, o.model_uncertainty)
        remat = _remat_chunk(o, tr_steps)
        train = log_batch(tr_logs, tr_steps, tr_params, remat, need_truth, new_only)
        vbatch = None
        if o.val:
            v_logs, _, v_steps, v_params = read_logs(o.val, config, o.source, need_truth)
            vbatch = log_batch(v_logs, v_steps, v_params, remat, need_truth, new_only)
        t_read = time.perf_counter() - t0
    except (OSError, ValueError) as exc:  # LogFormatError is a ValueError
        _complain(f"error: {exc}")
        return 2
    if len(set(src)) > 1:
        _complain(f"warning: logs mix presets {sorted(set(src))}; initial noise from {src[0]}")

    noise0 = E.noise_preset(src[0], config)
    components = SENSOR_COMPONENTS.get(config.meas) if o.objective == "nll" else None
    if components is not None and len(components) == config.m:
        components = None  # every component: the plain likelihood
    fit_r = default_fit_r(o.objective, config) if o.fit_r is None else o.fit_r
    frozen_r = frozen_r_mask(config.m, components, fit_r)
    try:
        param = biped_parameterization(config, noise0, base_params, kind=o.kind,
                                       share_planes=o.share_planes, fit_P0=o.fit_p0,
                                       model_params=tuple(o.model_params), frozen_r=frozen_r)
    except ValueError as exc:
        _complain(f"error: {exc}")
        return 2
    exact = O.Problem(E.make_model(config), param, E.initial_belief)
    setup = _gradient_problem(o, config, exact)
    if isinstance(setup, str):
        _complain(f"error: {setup}")
        return 2
    problem, relinearize = setup
    if o.objective in LIKELIHOODS:
        obj = O.nll_objective(problem, components=components, remat_chunk=remat,
                              estimate_aware=o.objective == "nll_all")
    elif o.objective == "truth":
        # relative to the presets' own errors on the training logs: unit-free, 1 at the start
        reference = state_rmse(exact, param.init(), train, SCORED_STATES.values())
        obj = O.relative_rmse_objective(problem, reference, nees_weight=NEES_WEIGHT,
                                        remat_chunk=remat)
    else:
        obj = biped_rate_objective(problem, remat_chunk=remat)

    # everything the objective holds as constants: the stored gradient program's key
    constants = (noise0, base_params, frozen_r, reference if o.objective == "truth" else None)
    program_key = hashlib.sha256(repr((
        E.config_to_dict(config), o.objective, o.kind, o.share_planes, o.fit_p0,
        tuple(o.model_params), remat, o.gradient, components, NEES_WEIGHT,
        SCORED_STATES)).encode() + b"".join(
        np.ascontiguousarray(np.asarray(a)).tobytes()
        for a in jax.tree_util.tree_leaves(constants))).hexdigest()
    fcfg = FitConfig(steps=int(o.steps), learning_rate=float(o.lr), warmup_steps=int(o.warmup),
                     batch_size=o.batch_size, seed=int(o.seed), patience=o.patience,
                     checkpoint=o.checkpoint, progress=progress,
                     relinearize_every=int(o.relinearize_every))
    try:
        res = fit(obj, param.init(), train, vbatch, fcfg, trainable=param.trainable(),
                  project=param.project, resume=o.resume, program_key=program_key,
                  relinearize=relinearize)
    except (OSError, ValueError) as exc:
        _complain(f"error: {exc}")
        return 2

    output.save_params(out, param, res.theta,
                       config=output.estimator_config_dict(config, src[0]),
                       train=logs, val=o.val or (), objective=o.objective, result=res,
                       extra={"remat_chunk": remat, "batch_size": o.batch_size,
                              "gradient": o.gradient,
                              "relinearize_every": o.relinearize_every
                              if o.gradient == "linearized" else None,
                              "likelihood_scores": "new IMU samples" if new_only else
                              ("every step" if o.objective in LIKELIHOODS else None),
                              "model_uncertainty": dict(o.model_uncertainty or {}),
                              "fit_r": fit_r,
                              "learning_rate": o.lr, "seed": o.seed})
    times = res.step_time
    per_step = float(np.median(times[1:])) if times.size > 1 else float(times[0])

    def fmt(a, b):
        return f"{a:.6g} -> {b:.6g}" if b is not None else f"{a:.6g}"

    copies = (f" ({len(tr_logs)} filter runs with the model uncertainty)"
              if o.model_uncertainty else "")
    print(f"tuned {len(logs)} log(s){copies}, {int(train.steps.z.shape[1])} steps each "
          "(padded), "
          f"objective {o.objective}, gradient {o.gradient}, {res.step} optimiser steps"
          + (" (stopped early)" if res.stopped_early else ""), file=stream)
    print(f"  train loss {fmt(res.initial_train_loss, res.final_train_loss)}", file=stream)
    if vbatch is not None:
        print(f"  val loss   {fmt(res.initial_val_loss, res.final_val_loss)} "
              f"(best {res.best_loss:.6g} at step {res.best_step})", file=stream)
    chunks = f", rematerialised in chunks of {remat} steps" * bool(remat)
    print(f"  time: read {t_read:.1f} s, first step {times[0]:.1f} s (compilation), "
          f"then {per_step * 1e3:.1f} ms/step{chunks}", file=stream)
    print(f"  wrote {out}", file=stream)
    return 0
