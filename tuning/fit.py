"""Gradient-descent fitting with optax through the differentiable filter.

``fit(objective, theta0, train, val, config)`` minimises ``objective(theta, batch)`` over
minibatches of logs with an optax optimizer: by default Adam, a learning-rate schedule
(linear warmup, then cosine or exponential decay) and global-norm gradient clipping
(:func:`make_optimizer`); ``fit(..., optimizer=optax.adamw(1e-2))`` takes any other.
Gradients come from ``jax.grad`` through the ``lax.scan`` filter, ``vmap``-ed over the
(padded) logs of the minibatch.

Determinism: the minibatch of step s depends only on (seed, s): epoch e = s // n_batches
uses the permutation ``jax.random.permutation(fold_in(key, e), B)``. A checkpoint (npz, written
atomically) holds theta, the optimiser state, the best theta so far, the step, the key, the
loss curves and the early-stopping counters, so a resumed run continues exactly as the
uninterrupted one would.

Two compiled functions serve the whole run: ``value_and_grad`` on a minibatch and the
(cheap) optimiser update; the validation loss is a third (the objective alone) when a
validation batch is given. Without one, the monitored loss is the training loss when every
step sees all logs. With minibatches and no validation set, the losses of different steps
are of different logs and not comparable (the lowest is the easiest minibatch, not the best
theta), so the result is the end point of the schedule and early stopping is off.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
import time
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from jaxest import cache, io
from jaxest.core.types import PyTree
from tuning.objectives import Batch, take


class FitConfig(NamedTuple):
    """Settings of :func:`fit`.

    steps: optimiser steps in total. learning_rate: peak value. warmup_steps: linear warmup
    from 0. decay: "cosine" (to ``end_lr_factor * learning_rate`` at ``steps``),
    "exponential" (by ``end_lr_factor`` over the decay steps) or "constant".
    clip_norm: global-norm gradient clipping (None: off). batch_size: logs per step (None:
    all). seed: minibatch order. eval_every: validation period in steps. patience: stop after
    this many validations without an improvement of ``min_delta`` (None: never).
    checkpoint: npz path written every ``checkpoint_every`` steps and at the end.
    stop_after: stop (as if interrupted, writing the checkpoint) once this step is reached.
    progress: False, True/"tqdm" or "rich". relinearize_every: with :func:`fit`'s
    ``relinearize``, the steps between two linearisations.
    """

    steps: int = 200
    learning_rate: float = 0.05
    warmup_steps: int = 10
    decay: str = "cosine"
    end_lr_factor: float = 0.1
    clip_norm: float | None = 1.0
    batch_size: int | None = None
    seed: int = 0
    eval_every: int = 1
    patience: int | None = None
    min_delta: float = 0.0
    checkpoint: str | None = None
    checkpoint_every: int = 10
    stop_after: int | None = None
    progress: bool | str = False
    relinearize_every: int = 20


class FitResult(NamedTuple):
    """What :func:`fit` returns.

    theta: the best parameters: lowest validation loss; without validation, lowest training
    loss when each step sees all logs, else (minibatches) the end point.
    final_theta, opt_state: the state after the last step (to continue by hand).
    step: steps done. best_step, best_loss: where and what the best monitored loss was.
    train_loss (steps,): minibatch loss before each update. val_step, val_loss (k,): the
    validation curve. step_time (steps,) [s]: wall time of each step (the first includes
    compilation). initial_train_loss, initial_val_loss, final_train_loss, final_val_loss: the
    losses at theta0 and at the end (the val ones None without validation; final_* None
    for an interrupted run). stopped_early, interrupted: bool.
    """

    theta: PyTree
    final_theta: PyTree
    opt_state: PyTree
    step: int
    best_step: int
    best_loss: float
    train_loss: np.ndarray
    val_step: np.ndarray
    val_loss: np.ndarray
    step_time: np.ndarray
    initial_train_loss: float
    initial_val_loss: float | None
    final_train_loss: float | None
    final_val_loss: float | None
    stopped_early: bool
    interrupted: bool


def schedule(config: FitConfig) -> optax.Schedule:
    """The learning-rate schedule of ``config`` (warmup, then the configured decay)."""
    lr, warm = config.learning_rate, int(config.warmup_steps)
    decay_steps = max(int(config.steps) - warm, 1)
    if config.decay == "constant":
        main = optax.constant_schedule(lr)
    elif config.decay == "cosine":
        main = optax.cosine_decay_schedule(lr, decay_steps, alpha=config.end_lr_factor)
    elif config.decay == "exponential":
        main = optax.exponential_decay(lr, decay_steps, config.end_lr_factor)
    else:
        raise ValueError(f"unknown decay {config.decay!r}: cosine, exponential or constant")
    if warm <= 0:
        return main
    return optax.join_schedules([optax.linear_schedule(0.0, lr, warm), main], [warm])


def make_optimizer(config: FitConfig) -> optax.GradientTransformation:
    """Global-norm clipping followed by Adam with :func:`schedule` (the same object for
    equal settings, so that compiled updates are reused across :func:`fit` calls)."""
    return _optimizer(config.steps, config.learning_rate, config.warmup_steps, config.decay,
                      config.end_lr_factor, config.clip_norm)


@functools.lru_cache(maxsize=64)
def _optimizer(steps, learning_rate, warmup_steps, decay, end_lr_factor, clip_norm):
    config = FitConfig(steps=steps, learning_rate=learning_rate, warmup_steps=warmup_steps,
                       decay=decay, end_lr_factor=end_lr_factor, clip_norm=clip_norm)
    parts = [] if config.clip_norm is None else [optax.clip_by_global_norm(config.clip_norm)]
    return optax.chain(*parts, optax.adam(schedule(config)))


def minibatch_indices(key: jax.Array, step: int, n_logs: int, batch_size: int) -> np.ndarray:
    """(batch_size,) indices of the logs of ``step`` (deterministic in key and step)."""
    per_epoch = max(n_logs // batch_size, 1)
    epoch, pos = divmod(int(step), per_epoch)
    perm = np.asarray(jax.random.permutation(jax.random.fold_in(key, epoch), n_logs))
    return perm[pos * batch_size:(pos + 1) * batch_size]


# --------------------------------------------------------------------------- checkpoints
def _atomic_savez(path: str, arrays: dict) -> None:
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with io.atomic_path(path) as tmp, open(tmp, "wb") as fh:
        np.savez(fh, **arrays)


def save_checkpoint(path: str, state: dict) -> None:
    """Write a checkpoint: ``state`` holds ``theta``, ``opt_state``, ``best_theta`` (PyTrees),
    ``key`` (uint32 array) and JSON-able ``meta`` (step, curves, counters)."""
    arrays: dict[str, Any] = {}
    for name in ("theta", "opt_state", "best_theta", "lin_theta"):
        for i, leaf in enumerate(jax.tree_util.tree_leaves(state.get(name, state["theta"]))):
            arrays[f"{name}/{i}"] = np.asarray(leaf)
    arrays["key"] = np.asarray(jax.random.key_data(state["key"])
                               if jnp.issubdtype(state["key"].dtype, jax.dtypes.prng_key)
                               else state["key"])
    arrays["meta"] = np.frombuffer(json.dumps(state["meta"]).encode(), np.uint8)
    _atomic_savez(path, arrays)


def load_checkpoint(path: str, theta_template: PyTree, opt_template: PyTree) -> dict:
    """Read a checkpoint written by :func:`save_checkpoint`; the templates give the PyTree
    structures (theta0 and ``optimizer.init(theta0)``)."""
    with np.load(path) as z:
        out: dict[str, Any] = {}
        for name, tmpl in (("theta", theta_template), ("opt_state", opt_template),
                           ("best_theta", theta_template), ("lin_theta", theta_template)):
            leaves, treedef = jax.tree_util.tree_flatten(tmpl)
            if f"{name}/0" not in z.files and name == "lin_theta":  # written before 2026-12-25
                out[name] = out["theta"]
                continue
            new = [jnp.asarray(z[f"{name}/{i}"], dtype=jnp.asarray(leaf).dtype)
                   for i, leaf in enumerate(leaves)]
            if f"{name}/{len(leaves)}" in z.files:
                raise ValueError(f"{path}: checkpoint does not match this problem ({name})")
            out[name] = jax.tree_util.tree_unflatten(treedef, new)
        out["key"] = jnp.asarray(z["key"])
        out["meta"] = json.loads(bytes(z["meta"]).decode())
    return out


# --------------------------------------------------------------------------- progress
class _Progress:
    """The fit's progress display: ``True``/``"rich"`` a rich bar (rich is a dependency of
    the command line), ``"tqdm"`` a tqdm bar (if installed), ``False`` none. Until the first
    step is done (which compiles the gradient) the bar says so."""

    def __init__(self, kind, total, initial):
        self.bar = None
        self.rich = None
        if kind == "tqdm":
            try:
                from tqdm.auto import tqdm
            except ImportError:
                raise ValueError("progress='tqdm' needs the tqdm package (pip install tqdm); "
                                 "progress=True uses rich") from None
            self.bar = tqdm(total=total, initial=initial, desc="tune (compiling)", leave=False)
        elif kind in (True, "rich"):
            from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn,
                                       TimeElapsedColumn, TimeRemainingColumn)

            self.rich = Progress(TextColumn("{task.description}"), BarColumn(),
                                 MofNCompleteColumn(), TimeElapsedColumn(),
                                 TimeRemainingColumn(), transient=True)
            self.rich.start()
            self.task = self.rich.add_task("tune: compiling the gradient (first step)",
                                           total=total, completed=initial)
        elif kind not in (False, None):
            raise ValueError(f"progress must be True, False, 'rich' or 'tqdm', got {kind!r}")

    def update(self, text: str) -> None:
        if self.bar is not None:
            self.bar.set_description("tune")
            self.bar.set_postfix_str(text)
            self.bar.update(1)
        elif self.rich is not None:
            self.rich.update(self.task, advance=1, description=f"tune {text}")

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
        if self.rich is not None:
            self.rich.stop()


# --------------------------------------------------------------------------- fit
# Module-level compiled functions with the objective / optimiser / projection as static
# arguments: repeated fits of the same objective on data of the same shapes compile once.
def _value_and_grad_of(objective, theta, data, idx, mask):
    loss, g = jax.value_and_grad(objective)(theta, take(data, idx))
    g = jax.tree_util.tree_map(lambda gi, m: jnp.where(m, gi, 0.0), g, mask)
    return loss, g, optax.tree.norm(g)


_value_and_grad = jax.jit(_value_and_grad_of, static_argnums=(0,))


def _stored_value_and_grad(objective, key: str, theta, data, idx, mask):
    """The minibatch gradient as a program stored on disk (:func:`jaxest.cache.stored_program`,
    keyed by ``key``, which must name everything ``objective`` holds as constants), or None
    when no program folder is turned on. Same arguments and results as :func:`_value_and_grad`
    (theta's leaves are passed flat through the stored program)."""
    treedef = jax.tree_util.tree_structure(theta)

    def flat(theta, data, idx, mask):
        loss, g, norm = _value_and_grad_of(objective, theta, data, idx, mask)
        return (loss, norm, *jax.tree_util.tree_leaves(g))

    program = cache.stored_program(flat, (theta, data, idx, mask), key=f"tuning.fit {key}")
    if program is None:
        return None

    def value_and_grad(theta, data, idx):
        loss, norm, *g = program(theta, data, idx, mask)
        return loss, jax.tree_util.tree_unflatten(treedef, g), norm

    return value_and_grad


@functools.partial(jax.jit, static_argnums=(0, 1))
def _apply(opt, project, theta, opt_state, g, mask):
    updates, opt_state = opt.update(g, opt_state, theta)
    # frozen entries stay whatever the optimiser does with a zero gradient (weight decay,
    # momentum from a resumed state): zero gradient in, zero update out
    updates = jax.tree_util.tree_map(lambda u, m: jnp.where(m, u, 0.0), updates, mask)
    return project(optax.apply_updates(theta, updates)), opt_state


@functools.partial(jax.jit, static_argnums=(0,))
def _loss(objective, theta, data):
    return objective(theta, data)


def _identity(theta):
    return theta


def fit(
    objective: Callable[[PyTree, Batch], jax.Array],
    theta0: PyTree,
    train: Batch,
    val: Batch | None = None,
    config: FitConfig = FitConfig(),
    *,
    optimizer: optax.GradientTransformation | None = None,
    trainable: PyTree | None = None,
    project: Callable[[PyTree], PyTree] | None = None,
    callback: Callable[[int, dict], bool | None] | None = None,
    resume: str | None = None,
    program_key: str | None = None,
    relinearize: Callable[[PyTree, Batch], Batch] | None = None,
) -> FitResult:
    """Minimise ``objective(theta, batch)`` from ``theta0`` (see the module docstring).

    train, val: :class:`~tuning.objectives.Batch` (val optional). optimizer: any
    ``optax.GradientTransformation`` (default :func:`make_optimizer` of ``config``: clipping,
    then Adam on :func:`schedule`; with another one, ``config``'s learning-rate settings are
    not used and the callback's ``lr`` is None). trainable: bool PyTree like theta0, element
    by element (e.g. ``Parameterization.trainable()``): False entries get a zero gradient and
    a zero update, whatever the optimiser.
    project: applied to theta after every update (e.g. ``Parameterization.project``).
    callback(step, info) with info = {"train_loss", "val_loss" (or None), "lr", "grad_norm",
    "time"}; returning True stops the run. resume: a checkpoint path to continue from
    (the same config, objective and data must be given). program_key: where the program
    cache is turned on (:func:`jaxest.cache.enable_compilation_cache`, as the command line
    does), the gradient is a stored program under this key, so that a later process does
    not trace it again. The key must name every constant ``objective`` holds (its
    configuration and any values it closed over); theta's structure and the data's
    shapes are added to it.

    relinearize: ``relinearize(theta, batch) -> batch``, the data ``objective`` takes, made
    from ``train`` (and ``val``) at theta (:func:`tuning.linearized.relinearizer`): made at
    theta0 and again every ``config.relinearize_every`` steps at the current theta, and at
    the end point, whose losses are then those of the data made there. A checkpoint records
    the theta of the last linearisation, so a resumed run continues as the uninterrupted one.
    """
    opt = make_optimizer(config) if optimizer is None else optimizer
    sched = schedule(config) if optimizer is None else None
    n_logs = int(train.lengths.shape[0])
    bs = n_logs if config.batch_size is None else min(int(config.batch_size), n_logs)
    mask = trainable if trainable is not None else jax.tree_util.tree_map(
        lambda a: jnp.ones(jnp.shape(a), bool), theta0)
    project = project if project is not None else _identity

    def value_and_grad(theta, data, idx):
        return _value_and_grad(objective, theta, data, idx, mask)

    def apply(theta, opt_state, g):
        return _apply(opt, project, theta, opt_state, g, mask)

    def val_loss_fn(theta, data):
        return _loss(objective, theta, data)

    key = jax.random.PRNGKey(config.seed)
    run = _started(theta0, opt.init(theta0), key, resume)
    meta = run.meta
    t_first = time.perf_counter()
    data, vdata = _data_at(relinearize, run.lin_theta, train, val)
    if program_key is not None:
        stored = _stored_value_and_grad(objective, program_key, theta0, data,
                                        jnp.asarray(minibatch_indices(key, 0, n_logs, bs)), mask)
        value_and_grad = stored or value_and_grad

    progress = _Progress(config.progress, config.steps, meta["step"]) if config.progress \
        else None
    stopped = interrupted = False
    start = meta["step"]
    before = time.perf_counter() - t_first  # the first step's time includes making its data
    try:
        for s in range(start, int(config.steps)):
            if s > start and config.checkpoint and s % config.checkpoint_every == 0:
                _checkpoint(run, config)
            if config.stop_after is not None and s >= config.stop_after:
                interrupted = True
                break
            t0 = time.perf_counter() - before
            before = 0.0
            if _relinearizes(relinearize, config, s):
                run.lin_theta = run.theta
                data, vdata = _data_at(relinearize, run.theta, train, val)
            idx = jnp.asarray(minibatch_indices(run.key, s, n_logs, bs))
            loss, g, gnorm = value_and_grad(run.theta, data, idx)
            theta_before = run.theta
            run.theta, run.opt_state = apply(run.theta, run.opt_state, g)
            loss = float(loss)
            jax.block_until_ready(run.theta)
            dt = time.perf_counter() - t0
            meta["train_loss"].append(loss)
            meta["step_time"].append(dt)
            vl, stop = _evaluate(run, config, s, loss, theta_before,
                                 None if vdata is None else lambda th: val_loss_fn(th, vdata),
                                 bs == n_logs)
            meta["step"] = s + 1
            if progress is not None:
                progress.update(f"loss {loss:.5g}" + ("" if vl is None else f" val {vl:.5g}"))
            if callback is not None:
                info = {"train_loss": loss, "val_loss": vl,
                        "lr": None if sched is None else float(sched(s)),
                        "grad_norm": float(gnorm), "time": dt}
                stop = bool(callback(s, info)) or stop
            if stop:
                stopped = True
                break
    finally:
        if progress is not None:
            progress.close()

    # the end point: its training loss (same compiled function) and validation loss
    final_train = final_val = None
    if not interrupted:
        data, vdata = _data_at(relinearize, run.theta, train, val)  # the end point's own
        final_train, final_val = _end_losses(
            run, config, lambda th, i: value_and_grad(th, data, i)[0],
            None if vdata is None else lambda th: val_loss_fn(th, vdata), n_logs, bs)
    if val is None and bs < n_logs:  # minibatch losses are not comparable: keep the end point
        run.best_theta, meta["best_step"] = run.theta, meta["step"]
    _checkpoint(run, config)
    return _result(run, val is not None, final_train, final_val, stopped, interrupted)


@dataclasses.dataclass
class _Run:
    """The host-side state of one :func:`fit` (the loop's bookkeeping, never traced)."""

    theta: PyTree
    opt_state: PyTree
    best_theta: PyTree
    key: jax.Array
    meta: dict
    lin_theta: PyTree  # where ``relinearize`` last made the data (theta0 without it)


def _started(theta0: PyTree, opt_state: PyTree, key: jax.Array, resume: str | None) -> _Run:
    """The state a fit starts from: theta0, or the checkpoint ``resume``."""
    if resume is not None:
        ck = load_checkpoint(resume, theta0, opt_state)
        return _Run(ck["theta"], ck["opt_state"], ck["best_theta"], ck["key"], ck["meta"],
                    ck["lin_theta"])
    return _Run(theta0, opt_state, theta0, key,
                {"step": 0, "train_loss": [], "val_step": [], "val_loss": [], "step_time": [],
                 "best_loss": None, "best_step": 0, "bad_evals": 0}, theta0)


def _relinearizes(relinearize, config: FitConfig, step: int) -> bool:
    """Whether ``step`` starts with a new linearisation (every ``relinearize_every`` steps
    after the first, whose data is made before the loop)."""
    return relinearize is not None and step > 0 and step % config.relinearize_every == 0


def _data_at(relinearize, theta: PyTree, train: Batch, val: Batch | None
             ) -> tuple[Batch, Batch | None]:
    """The objective's training and validation data at ``theta``: the batches themselves, or
    what ``relinearize`` makes of them."""
    if relinearize is None:
        return train, val
    return relinearize(theta, train), None if val is None else relinearize(theta, val)


def _checkpoint(run: _Run, config: FitConfig) -> None:
    if config.checkpoint:
        save_checkpoint(config.checkpoint, {"theta": run.theta, "opt_state": run.opt_state,
                                            "best_theta": run.best_theta, "key": run.key,
                                            "meta": run.meta, "lin_theta": run.lin_theta})


def _monitor(run: _Run, config: FitConfig, loss: float, step: int, theta: PyTree) -> bool:
    """Record a monitored loss (the best one and its theta); True when early stopping
    triggers (``config.patience`` evaluations without an improvement of ``min_delta``)."""
    meta = run.meta
    best = meta["best_loss"]
    if best is None or loss < best - config.min_delta:
        meta["best_loss"], meta["best_step"], meta["bad_evals"] = loss, step, 0
        run.best_theta = theta
    else:
        meta["bad_evals"] += 1
        if loss < best:
            meta["best_loss"], meta["best_step"] = loss, step
            run.best_theta = theta
    return config.patience is not None and meta["bad_evals"] >= config.patience


def _evaluate(run: _Run, config: FitConfig, step: int, loss: float, theta: PyTree,
              val_loss: Callable[[PyTree], Any] | None, full_batch: bool
              ) -> tuple[float | None, bool]:
    """After a step from ``theta``: the validation loss (every ``eval_every`` steps, None
    otherwise) and whether early stopping triggers. Without validation logs the training
    loss is monitored when every step sees the whole batch."""
    if val_loss is not None and step % config.eval_every == 0:
        vl = float(val_loss(theta))
        run.meta["val_step"].append(step)
        run.meta["val_loss"].append(vl)
        return vl, _monitor(run, config, vl, step, theta)
    if val_loss is None and full_batch:
        return None, _monitor(run, config, loss, step, theta)
    return None, False


def _end_losses(run: _Run, config: FitConfig, train_loss, val_loss, n_logs: int, bs: int
                ) -> tuple[float, float | None]:
    """The end point's training loss (``train_loss(theta, idx)``, the gradient's compiled
    function) and validation loss (``val_loss(theta)`` or None), recorded once."""
    idx = jnp.asarray(minibatch_indices(run.key, run.meta["step"], n_logs, bs))
    final_train = float(train_loss(run.theta, idx))
    final_val = _record_end(run, config, final_train,
                            None if val_loss is None else float(val_loss(run.theta)),
                            bs == n_logs)
    return final_train, final_val


def _record_end(run: _Run, config: FitConfig, final_train: float, final_val: float | None,
                full_batch: bool) -> float | None:
    """Monitor the end point's loss once (a resumed run does not count it twice)."""
    meta = run.meta
    if final_val is not None:
        if meta.get("final_recorded") != meta["step"]:
            meta["val_step"].append(meta["step"])
            meta["val_loss"].append(final_val)
            _monitor(run, config, final_val, meta["step"], run.theta)
    elif not full_batch:
        meta["best_loss"] = final_train
    elif meta.get("final_recorded") != meta["step"]:
        _monitor(run, config, final_train, meta["step"], run.theta)
    meta["final_recorded"] = meta["step"]
    return final_val


def _result(run: _Run, has_val: bool, final_train: float | None, final_val: float | None,
            stopped: bool, interrupted: bool) -> FitResult:
    meta = run.meta
    tl = np.asarray(meta["train_loss"], float)
    return FitResult(
        theta=run.best_theta,
        final_theta=run.theta,
        opt_state=run.opt_state,
        step=int(meta["step"]),
        best_step=int(meta["best_step"]),
        best_loss=float("nan") if meta["best_loss"] is None else float(meta["best_loss"]),
        train_loss=tl,
        val_step=np.asarray(meta["val_step"], int),
        val_loss=np.asarray(meta["val_loss"], float),
        step_time=np.asarray(meta["step_time"], float),
        initial_train_loss=float(tl[0]) if tl.size else float("nan"),
        initial_val_loss=float(meta["val_loss"][0]) if has_val and meta["val_loss"]
        else None,
        final_train_loss=final_train,
        final_val_loss=final_val,
        stopped_early=stopped,
        interrupted=interrupted,
    )
