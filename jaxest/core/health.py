"""Filter health: divergence detection as status values, pure and usable inside ``jit``.

Nothing here raises. Every step gets a bit field of flags (int32), a whole log a
:class:`HealthSummary`; programs branch on the values, people read :func:`describe`.

======================  ====  =================================================================
flag                    bit   the step's filtered estimate ...
======================  ====  =================================================================
``NONFINITE``           1     has a non-finite entry in its mean or covariance
``NOT_SPD``             2     has a finite covariance that is not symmetric positive definite
                              (a pivot of its L D L^T factorisation is not positive,
                              or P - P^T exceeds ``sym_rtol`` max|P|)
``NIS_HIGH``            4     follows innovations far outside their covariance for long: over
                              the last ``window`` steps the sum of the NIS exceeds
                              ``nis_factor`` times the sum of its degrees of freedom (counted
                              once the window holds ``min_dof`` of them), or the step's NIS is
                              not finite although it observed something
======================  ====  =================================================================

For a consistent filter the windowed NIS sum is chi-square distributed with the window's
degrees of freedom k, so its ratio to k is 1 +- sqrt(2/k); the default threshold of 10 over at
least 30 degrees of freedom is exceeded by chance with probability below 1e-40
(P(chi2_30 > 300)), so a flag means a filter whose covariance no longer describes its errors.

``with_divergence_reset`` adds the thesis's remedy (ch. 4.3/5, restart the filter when its
estimate has become implausible) for the first two flags: the model's reset hook fires when the
previous posterior is non-finite or not SPD.
"""

from __future__ import annotations

import dataclasses
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxest.core.diagnostics import nis as _nis
from jaxest.core.model import StateSpaceModel
from jaxest.core.types import Array, FilterResult, Gaussian, PyTree, Steps

NONFINITE = 1
NOT_SPD = 2
NIS_HIGH = 4
FLAGS = (NONFINITE, NOT_SPD, NIS_HIGH)
FLAG_NAMES = {
    NONFINITE: "non-finite state",
    NOT_SPD: "covariance not symmetric positive definite",
    NIS_HIGH: "innovations far outside their covariance",
}


class HealthConfig(NamedTuple):
    """Thresholds of the health flags (static Python numbers).

    window:     steps of the sliding NIS window (250 = 0.5 s at LOLA's 500 Hz).
    nis_factor: flag when the windowed NIS exceeds this multiple of its degrees of freedom.
    min_dof:    degrees of freedom the window must hold before it can flag.
    sym_rtol:   tolerated asymmetry max|P - P^T| relative to max|P|.
    """

    window: int = 250
    nis_factor: float = 10.0
    min_dof: float = 30.0
    sym_rtol: float = 1e-9


class StepHealth(NamedTuple):
    """Per-step health (leading axis T, or B x T for a batch).

    flags:     (T,) int32 bit field of :data:`NONFINITE`, :data:`NOT_SPD`, :data:`NIS_HIGH`.
    nis_ratio: (T,) windowed NIS divided by its degrees of freedom (NaN while the window holds
               fewer than ``min_dof``); about 1 for a consistent filter.
    """

    flags: Array
    nis_ratio: Array


class HealthSummary(NamedTuple):
    """Per-log health (scalars, or (B,) leaves for a batch; from :func:`summarize`).

    flags:         () int32, OR of every step's flags (0: healthy throughout).
    final_flags:   () int32, the last valid step's flags (0: the log ends healthy, e.g.
                   after a reset).
    count:         (3,) int32, steps carrying each flag, in the order of :data:`FLAGS`.
    first:         (3,) int32, first step carrying each flag (-1: never).
    max_nis_ratio: () largest windowed NIS ratio (NaN if the window never filled).
    """

    flags: Array
    final_flags: Array
    count: Array
    first: Array
    max_nis_ratio: Array


def covariance_flags(mean: Array, cov: Array, sym_rtol: float = 1e-9) -> Array:
    """:data:`NONFINITE` / :data:`NOT_SPD` flags of Gaussians.

    mean (..., n), cov (..., n, n) -> (...,) int32.
    """
    finite = jnp.all(jnp.isfinite(mean), axis=-1) & jnp.all(jnp.isfinite(cov), axis=(-2, -1))
    safe = jnp.where(finite[..., None, None], cov, jnp.eye(cov.shape[-1], dtype=cov.dtype))
    chol_ok = jnp.all(elimination_pivots(0.5 * (safe + jnp.swapaxes(safe, -1, -2))) > 0, -1)
    asym = jnp.max(jnp.abs(safe - jnp.swapaxes(safe, -1, -2)), axis=(-2, -1))
    sym_ok = asym <= sym_rtol * jnp.max(jnp.abs(safe), axis=(-2, -1))
    return jnp.where(
        finite, jnp.where(chol_ok & sym_ok, 0, NOT_SPD), NONFINITE
    ).astype(jnp.int32)


def elimination_pivots(P: Array) -> Array:
    """(..., n) pivots of Gaussian elimination without pivoting of P (..., n, n), i.e. the
    diagonal of D in P = L D L^T; a symmetric P is positive definite exactly when all of them
    are positive (the squares of the Cholesky diagonal).

    Written with plain array operations (n unrolled rank-1 updates), not LAPACK: on jax 0.10's
    CPU backend a program with this check as a second LAPACK Cholesky next to the NIS's hung
    (all threads waiting) on its second execution inside the pipeline. For the n <= ~30
    states of a filter the cost is negligible next to the filter step.
    """
    n = P.shape[-1]
    A = P
    pivots = []
    for k in range(n):
        d = A[..., k, k]
        pivots.append(d)
        col = A[..., :, k] / jnp.where(d == 0, 1.0, d)[..., None]
        A = A - col[..., :, None] * A[..., k, None, :]
    return jnp.stack(pivots, axis=-1)


def belief_is_healthy(belief: Gaussian) -> Array:
    """() bool: the belief's mean and covariance are finite and the covariance is SPD."""
    return covariance_flags(belief.mean, belief.cov) == 0


def _namespace(*arrays):
    """numpy where every argument is a numpy array (or scalar), else jax.numpy."""
    return np if all(isinstance(a, (np.ndarray, np.generic, int, float, bool)) for a in arrays) \
        else jnp


def nis_window(
    nis: Array, dof: Array, config: HealthConfig = HealthConfig()
) -> tuple[Array, Array]:
    """:data:`NIS_HIGH` flags and the windowed NIS ratio along the last axis (time).

    nis (..., T) NIS per step (0 where nothing was observed), dof (..., T) its degrees of
    freedom. Returns ``(flags (..., T) int32, ratio (..., T))``. Causal: step k looks at
    steps k - window + 1 .. k only, so padding at the end of a log changes nothing before it.
    numpy arrays in, numpy out (on the host, no compiled program); jax arrays in, jax out.
    """
    xp = _namespace(nis, dof)
    nis = xp.asarray(nis)
    dof = xp.asarray(dof, nis.dtype)
    bad = (dof > 0) & ~xp.isfinite(nis)
    good = xp.where(bad | (dof <= 0), 0.0, nis)
    W = int(config.window)

    def windowed(x):  # sum over the last W steps: c[k] - c[k - W] (c[j < 0] = 0)
        c = xp.cumsum(x, axis=-1)
        T = x.shape[-1]
        if T <= W:
            return c
        lagged = xp.concatenate([xp.zeros(x.shape[:-1] + (W,), x.dtype), c[..., : T - W]], -1)
        return c - lagged

    s_nis, s_dof = windowed(good), windowed(xp.where(bad, 0.0, dof))
    filled = s_dof >= config.min_dof
    ratio = xp.where(filled, s_nis / xp.where(filled, s_dof, 1.0), np.nan)
    high = filled & (s_nis > config.nis_factor * s_dof)
    return xp.where(high | bad, NIS_HIGH, 0).astype(np.int32), ratio


class NisCarry(NamedTuple):
    """What :func:`nis_window_chunk` carries from one time chunk to the next: the last
    ``window`` running sums (..., W) of the NIS and of its degrees of freedom (0 before the
    log's start), and whether the log has started (a chunk before)."""

    nis: np.ndarray
    dof: np.ndarray
    started: bool


def nis_carry(batch: tuple[int, ...], config: HealthConfig = HealthConfig()) -> NisCarry:
    """The :class:`NisCarry` at a log's start for logs of shape ``batch`` (e.g. (B,))."""
    zeros = np.zeros(tuple(batch) + (int(config.window),))
    return NisCarry(zeros, zeros.copy(), False)


def nis_window_chunk(carry: NisCarry, nis: np.ndarray, dof: np.ndarray,
                     config: HealthConfig = HealthConfig()
                     ) -> tuple[NisCarry, np.ndarray, np.ndarray]:
    """:func:`nis_window` of a log a time chunk at a time, on the host: ``(carry, flags,
    ratio)`` of the chunk's steps ``nis``, ``dof`` (..., n), bit for bit those of the whole
    log's steps (the running sums are added in the same order; a test holds them equal)."""
    nis, dof = np.asarray(nis), np.asarray(dof, np.asarray(nis).dtype)
    bad = (dof > 0) & ~np.isfinite(nis)
    good = np.where(bad | (dof <= 0), 0.0, nis)
    W = int(config.window)

    def windowed(x, tail):  # the sums over the last W steps, and the new tail
        if carry.started:  # continue the running sum: the same additions as the whole log's
            c = np.cumsum(np.concatenate([tail[..., -1:], x], -1), axis=-1)[..., 1:]
        else:
            c = np.cumsum(x, axis=-1)
        both = np.concatenate([tail, c], -1)
        return c - both[..., : c.shape[-1]], both[..., -W:]

    (s_nis, t_nis), (s_dof, t_dof) = windowed(good, carry.nis), windowed(
        np.where(bad, 0.0, dof), carry.dof)
    filled = s_dof >= config.min_dof
    ratio = np.where(filled, s_nis / np.where(filled, s_dof, 1.0), np.nan)
    high = filled & (s_nis > config.nis_factor * s_dof)
    flags = np.where(high | bad, NIS_HIGH, 0).astype(np.int32)
    return NisCarry(t_nis, t_dof, True), flags, ratio


def step_health(
    mean: Array, cov: Array, nis: Array, dof: Array, config: HealthConfig = HealthConfig()
) -> StepHealth:
    """Every flag per step from filtered means (T, n), covariances (T, n, n), NIS (T,) and
    its degrees of freedom (T,)."""
    nis_flags, ratio = nis_window(nis, dof, config)
    return StepHealth(covariance_flags(mean, cov, config.sym_rtol) | nis_flags, ratio)


def filter_health(result: FilterResult, config: HealthConfig = HealthConfig()) -> StepHealth:
    """:func:`step_health` of a :class:`FilterResult` (one log, leading axis T)."""
    q, dof = _nis(result)
    return step_health(result.filtered.mean, result.filtered.cov, q, dof, config)


def summarize(health: StepHealth, valid: Array | None = None) -> HealthSummary:
    """Per-log summary of per-step health along the last axis; ``valid`` (..., T) bool masks
    out padded steps (default: all valid). numpy arrays in, numpy out; jax arrays in, jax out."""
    xp = _namespace(health.flags, health.nis_ratio, *(() if valid is None else (valid,)))
    flags = xp.asarray(health.flags)
    T = flags.shape[-1]
    valid = xp.ones(flags.shape, bool) if valid is None else xp.asarray(valid, bool)
    flags = xp.where(valid, flags, 0)
    each = xp.stack([(flags & f) != 0 for f in FLAGS], axis=-2)  # (..., 3, T)
    steps = xp.arange(T)
    first = xp.min(xp.where(each, steps, T), axis=-1)
    last_valid = xp.max(xp.where(valid, steps, -1), axis=-1)
    final = xp.take_along_axis(flags, xp.maximum(last_valid, 0)[..., None], axis=-1)[..., 0]
    ratio = xp.where(valid, health.nis_ratio, np.nan)
    any_ratio = xp.any(xp.isfinite(ratio), axis=-1)
    max_ratio = xp.where(any_ratio, xp.nanmax(xp.where(any_ratio[..., None], ratio, 0.0),
                                                 axis=-1), np.nan)
    return HealthSummary(
        flags=xp.bitwise_or.reduce(flags, axis=-1).astype(np.int32),
        final_flags=xp.where(last_valid >= 0, final, 0).astype(np.int32),
        count=xp.sum(each, axis=-1).astype(np.int32),
        first=xp.where(first < T, first, -1).astype(np.int32),
        max_nis_ratio=max_ratio,
    )


def describe(summary: HealthSummary, t: np.ndarray | None = None, resets: int = 0) -> str:
    """One line for people (host side, one log): ``"ok"`` or ``"DIVERGED: ..."`` naming each
    flag's first step (and its time [s] from ``t`` (T,), if given) and how many steps it
    covered."""
    flags = int(summary.flags)
    if flags == 0:
        return "ok" + (f" ({resets} resets)" if resets else "")
    parts = []
    for j, f in enumerate(FLAGS):
        if flags & f:
            k = int(summary.first[j])
            when = f" (t = {float(t[k]):.3f} s)" if t is not None else ""
            parts.append(f"{FLAG_NAMES[f]} from step {k}{when}, {int(summary.count[j])} steps")
    end = "recovered by the end" if int(summary.final_flags) == 0 else "still at the end"
    extra = f", {resets} resets" if resets else ""
    return f"DIVERGED: {'; '.join(parts)} ({end}{extra})"


def with_divergence_reset(
    model: StateSpaceModel,
    target: Callable[[PyTree, Gaussian, Steps], Gaussian] | None = None,
) -> StateSpaceModel:
    """A copy of ``model`` whose reset hook also fires when the previous posterior is not
    healthy (non-finite, or a covariance that is not SPD), so a diverged filter restarts
    instead of carrying NaN to the end of the log.

    target(params, belief, row) -> Gaussian: where to restart; default the belief that the
    model's own reset hook proposes (which must then exist). The model's own reset condition
    keeps working as before; ``FilterResult.reset`` reports either.
    """
    inner = model.reset
    if inner is None and target is None:
        raise ValueError("with_divergence_reset: the model has no reset hook; pass a target")

    def reset(params: PyTree, belief: Gaussian, row: Steps):
        healthy = belief_is_healthy(belief)
        if inner is not None:
            proposal, flag = inner(params, belief, row)
        else:
            proposal, flag = belief, jnp.asarray(False)
        fallback = proposal if target is None else target(params, belief, row)
        new = jax.tree_util.tree_map(
            lambda a, b: jnp.where(healthy, a, b), proposal, fallback
        )
        return new, flag | ~healthy

    return dataclasses.replace(model, reset=reset)
