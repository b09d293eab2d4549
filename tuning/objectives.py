"""Objectives for tuning: plain functions ``objective(theta, batch) -> scalar``.

A :class:`Batch` holds B logs padded to a common length T (``stack_steps``) together with
their valid lengths; every objective takes the (B, T) validity mask
``arange(T) < lengths[:, None]`` so that padded steps never count. The factories below
(``nll_objective``, ``rmse_objective``, ``nees_objective``, ``truth_objective``,
``rate_objective``) close over the static parts (model, parameterisation, options) and return
such a plain function; any user function of the same signature can replace them in
:func:`tuning.fit.fit`.

Memory (``remat_chunk``): :func:`scan_filter` runs the filter as a scan over chunks of
``remat_chunk`` steps with ``jax.checkpoint`` around each chunk's inner scan. Reverse mode
then stores one belief per chunk plus, while it works on a chunk, that chunk's intermediates:
O(T/c + c) instead of O(T) per-step residuals. Every objective reduces each step to a few
numbers inside the scan (log-likelihood, squared error, NEES, estimated rate), so the
covariances of all steps are never kept.
"""

from __future__ import annotations

import math
from typing import Callable, Mapping, NamedTuple, Sequence

import jax
import jax.numpy as jnp
from jax.scipy.linalg import cho_factor, cho_solve

from jaxest.core import ekf
from jaxest.core import data as core_data
from jaxest.core.model import StateSpaceModel, observation_and_jacobians
from jaxest.core.scan import StepRecord, apply_reset, prepare_row, run_steps
from jaxest.core.types import Array, Gaussian, PyTree, StepOutput, Steps
from tuning.params import Parameterization, Theta

Objective = Callable[[Theta, "Batch"], Array]


# --------------------------------------------------------------------------- data
class Batch(NamedTuple):
    """B logs padded to T steps, with everything an objective needs.

    steps:   :class:`Steps` with leading axes (B, T).
    lengths: (B,) int, valid steps per log (rows beyond are padding and never count).
    params:  model params per log, leading axis B (e.g. stacked ``EstimatorParams``).
    init:    prior per log, Gaussian mean (B, n), cov (B, n, n); None: the problem's
             ``initial_belief(params, steps)`` (the biped: from the first IMU sample).
    truth:   (B, T, n_truth) true states (synthetic logs) or None; n_truth <= n, state i of
             the truth is state i of the filter.
    truth_mask: (B, T) bool, True where the truth is valid (None: all valid steps).
    score_mask: (B, T) bool, the steps whose innovations the likelihood scores (None: every
             step). For a sensor whose sample is held and re-used at the steps until the next
             one (the biped's ``imu_mode="hold"``), the steps where a new sample arrived: a
             held sample is not new data, and scoring it at every step would count it two
             or three times.
    """

    steps: Steps
    lengths: Array
    params: PyTree
    init: Gaussian | None = None
    truth: Array | None = None
    truth_mask: Array | None = None
    score_mask: Array | None = None


def make_batch(
    steps: Sequence[Steps],
    params: PyTree | Sequence[PyTree],
    *,
    init: Sequence[Gaussian] | Gaussian | None = None,
    truth: Sequence[Array] | None = None,
    truth_mask: Sequence[Array] | None = None,
    score_mask: Sequence[Array] | None = None,
    length: int | None = None,
) -> Batch:
    """Pad and stack logs of unequal length into a :class:`Batch`.

    steps: one :class:`Steps` per log (leading axis T_b). params: one params PyTree per log
    (a list) or one shared PyTree (broadcast to every log). init: per log Gaussians, one
    shared Gaussian, or None. truth: per log (T_b, n_truth) arrays; truth_mask per log (T_b,).
    score_mask: per log (T_b,) bool (see :class:`Batch`). length: pad to this T (e.g. a
    multiple of ``remat_chunk``); default the longest log.
    """
    batch_steps, lengths = core_data.stack_steps(list(steps), length=length)
    B, T = batch_steps.z.shape[:2]
    if isinstance(params, list) or (isinstance(params, tuple) and not hasattr(params, "_fields")):
        if len(params) != B:
            raise ValueError(f"got {len(params)} params for {B} logs")
        params_b = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *params)
    else:
        params_b = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (B,) + jnp.shape(a)),
                                          params)
    if init is None:
        init_b = None
    elif isinstance(init, Gaussian) and jnp.ndim(init.mean) == 1:
        init_b = Gaussian(jnp.broadcast_to(init.mean, (B,) + init.mean.shape),
                          jnp.broadcast_to(init.cov, (B,) + init.cov.shape))
    else:
        init_b = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *init)
    def pad(a, fill):
        a = jnp.asarray(a)
        return jnp.concatenate([a, jnp.full((T - a.shape[0],) + a.shape[1:], fill, a.dtype)])

    tr = tm = sm = None
    if score_mask is not None:
        if len(score_mask) != B:
            raise ValueError(f"got {len(score_mask)} score masks for {B} logs")
        sm = jnp.stack([pad(jnp.asarray(x, bool), False) for x in score_mask])
    if truth is not None:

        tr = jnp.stack([pad(jnp.asarray(x, jnp.float64), 0.0) for x in truth])
        if truth_mask is None:
            truth_mask = [jnp.ones(jnp.shape(x)[0], bool) for x in truth]
        tm = jnp.stack([pad(jnp.asarray(x, bool), False) for x in truth_mask])
    return Batch(batch_steps, lengths, params_b, init_b, tr, tm, sm)


def valid_mask(lengths: Array, T: int) -> Array:
    """(B, T) bool: step t of log b is real data (t < lengths[b])."""
    return jnp.arange(T)[None, :] < jnp.asarray(lengths)[:, None]


def take(batch: Batch, idx: Array) -> Batch:
    """The logs ``idx`` (k,) of a batch (a minibatch), inside or outside ``jit``."""
    return jax.tree_util.tree_map(lambda a: a[idx], batch)


# --------------------------------------------------------------------------- the problem
class Problem(NamedTuple):
    """The static parts every objective needs.

    model: the :class:`StateSpaceModel`.
    param: the :class:`~tuning.params.Parameterization`.
    initial_belief: ``(params, steps) -> Gaussian`` for logs whose batch has ``init=None``
        (the biped: :func:`jaxest.biped.estimator.initial_belief`); None: ``batch.init``
        is required. A fitted P0 without ``p0_path`` replaces the prior's covariance.
    log_steps: ``steps -> steps``, a log's own steps (its inputs as read) from the steps a
        batch holds, which the prior and the data-only terms of an objective (the rate
        objective's gyro) read; None: they are the same (not so for
        :func:`tuning.linearized.linearized_problem`, whose batches hold its records).
    joseph: the EKF's covariance update in Joseph form (default), or ``False``: the standard
        form, about a third cheaper (:func:`jaxest.core.ekf.update`; the affine stand-in's).
    """

    model: StateSpaceModel
    param: Parameterization
    initial_belief: Callable[[PyTree, Steps], Gaussian] | None = None
    log_steps: Callable[[Steps], Steps] | None = None
    joseph: bool = True


def log_steps(problem: Problem, steps: Steps) -> Steps:
    """``steps`` (a batch's, leading axes (B, T)) as the log's own (:attr:`Problem.log_steps`)."""
    return steps if problem.log_steps is None else problem.log_steps(steps)


def _tuned(problem: Problem, theta: Theta, batch: Batch):
    """(noise, params (B, ...), init (B, ...)) for the batch under theta."""
    noise, params = problem.param.apply(theta, batch.params)
    if batch.init is not None:
        init = batch.init
    elif problem.initial_belief is not None:
        init = jax.vmap(problem.initial_belief)(params, log_steps(problem, batch.steps))
    else:
        raise ValueError("the batch has no init and the problem no initial_belief")
    P0 = problem.param.P0(theta)
    if P0 is not None:
        init = init._replace(cov=jnp.broadcast_to(P0, init.cov.shape))
    return noise, params, init


# --------------------------------------------------------------------------- the scan
def scan_filter(
    model: StateSpaceModel,
    params: PyTree,
    noise,
    init: Gaussian,
    steps: Steps,
    per_step: Callable[..., PyTree],
    extra: PyTree = None,
    remat_chunk: int | None = None,
    context: bool = False,
    joseph: bool = True,
) -> PyTree:
    """Run the EKF over one log, keeping only ``per_step(posterior, out, extra_row)``
    (with ``context``: ``per_step(posterior, out, extra_row, StepContext(...))``; ``joseph``:
    :func:`jaxest.core.ekf.update`'s).

    steps: Steps with leading axis T; extra: PyTree with leading axis T (e.g. the truth) or
    None. Returns the stacked per-step outputs (leading axis T). ``remat_chunk``: see
    :func:`jaxest.core.scan.run_steps` (the result does not depend on it).
    """

    def keep(r: StepRecord) -> PyTree:
        if context:
            return per_step(r.posterior, r.out, r.extra,
                            StepContext(model, params, noise, r.prior, r.row))
        return per_step(r.posterior, r.out, r.extra)

    return run_steps(lambda b, row: ekf.step(model, params, noise, b, row, joseph=joseph),
                     init, steps, keep=keep, extra=extra, remat_chunk=remat_chunk)


class StepContext(NamedTuple):
    """What a per-step function may need besides the step's outputs: the model, its params
    and noise, the previous posterior (``prior``) and the step's data row (before the model's
    ``prepare_update``)."""

    model: StateSpaceModel
    params: PyTree
    noise: PyTree
    prior: Gaussian
    row: Steps


def _batch_scan(problem: Problem, theta: Theta, batch: Batch, per_step, extra,
                remat_chunk: int | None, context: bool = False):
    noise, params, init = _tuned(problem, theta, batch)
    run = lambda p, i, s, e: scan_filter(problem.model, p, noise, i, s, per_step, e,  # noqa
                                         remat_chunk, context, problem.joseph)
    args = (params, init, batch.steps, extra)
    if batch.steps.z.shape[0] == 1:  # one log: the same scan without vmap, half the tracing
        out = run(*jax.tree_util.tree_map(lambda a: a[0], args))
        return jax.tree_util.tree_map(lambda a: a[None], out)
    return jax.vmap(run)(*args)


# --------------------------------------------------------------------------- (1) NLL
def _ll_per_step(posterior: Gaussian, out: StepOutput, _) -> tuple[Array, Array]:
    return out.log_likelihood, out.num_observed


def _marginal_ll(e: Array, S: Array, mask_row: Array, c: Array) -> tuple[Array, Array]:
    """log N(e[c]; 0, S[c, c]) over the observed components among ``c``, and their number."""
    obs = mask_row[c]
    e = jnp.where(obs, e[c], 0.0)
    keep = obs[:, None] & obs[None, :]
    S = jnp.where(keep, S[c][:, c], jnp.eye(c.shape[0]))
    n = jnp.sum(obs)
    return ekf.gaussian_log_likelihood(e, jnp.linalg.cholesky(S), n), n


def _ll_components(components: Sequence[int]):
    c = jnp.asarray(components)

    def per_step(posterior: Gaussian, out: StepOutput, mask_row: Array):
        return _marginal_ll(out.innovation, out.innovation_cov, mask_row, c)

    return per_step


def estimate_aware_innovation_cov(out: StepOutput, ctx: StepContext) -> Array:
    """(m, m) covariance of the innovation given the past when z is built from the previous
    estimate (a model with ``prepare_update``, e.g. the biped's z_full).

    With ``G = dz/dx_prev`` (autodiff of ``prepare_update``), ``A`` the transition Jacobian,
    ``H`` the observation Jacobian and ``P`` the previous posterior covariance, the innovation
    is ``e = (G - H A) d + H w + v`` for the previous estimate's error ``d ~ N(0, P)``, so

        S* = (G - H A) P (G - H A)^T + H (P_pred - A P A^T) H^T + R.

    For a sensor, ``G = 0`` and ``S*`` is the filter's ``H P_pred H^T + R``. For z_full's
    heights and velocities, which are the previous estimate plus integrated IMU
    accelerations, the previous estimate's error cancels (``G ~ H A``), and ``S*`` is what
    the new accelerometer samples and the model's error over the step add, not the filter's
    ``H P_pred H^T + R``. Rows of unobserved components are left as they are (the caller
    masks them).
    """
    model, params, noise, prior, row = ctx
    prior, _ = apply_reset(model, params, prior, row)
    x_pred, P_pred = out.predicted

    def prepared(x_prev):
        r = prepare_row(model, params, x_prev, x_pred, row)
        return r.z, r.u

    G, u = jax.jacfwd(prepared, has_aux=True)(prior.mean)
    _, H, V = observation_and_jacobians(model, params, x_pred, u, row.t, noise.R.shape[-1])
    Rk = noise.R if V is None else V @ noise.R @ V.T
    A = out.transition_jacobian
    M = G - H @ A
    W = P_pred - A @ prior.cov @ A.T  # the process noise as the prediction added it
    S = M @ prior.cov @ M.T + H @ W @ H.T + Rk
    return 0.5 * (S + S.T)


def _ll_estimate_aware(components: Sequence[int]):
    c = jnp.asarray(components)

    def per_step(posterior: Gaussian, out: StepOutput, mask_row: Array, ctx: StepContext):
        return _marginal_ll(out.innovation, estimate_aware_innovation_cov(out, ctx), mask_row, c)

    return per_step


def nll_objective(problem: Problem, *, components: Sequence[int] | None = None,
                  remat_chunk: int | None = None, estimate_aware: bool = False) -> Objective:
    """Innovation negative log-likelihood per observed measurement component.

    ``-sum_{b,k valid} log N(e_k; 0, S_k) / sum_{b,k valid} num_observed_k`` [nats per
    component]. Needs no truth, so it works on real logs. Steps beyond a log's length are
    excluded by the validity mask (they are masked predictions anyway, adding exactly 0).

    components: score only these measurement components (the marginal of the innovation,
    ``log N(e_k[c]; 0, S_k[c, c])``), e.g. the real sensors of a measurement vector that
    also holds pseudo-measurements computed from the filter's own last estimate (the
    biped's z_full): with the filter's ``S_k`` their innovations are not independent of the
    state, and their likelihood grows without bound as their R shrinks. None: all components.
    estimate_aware: use :func:`estimate_aware_innovation_cov` as ``S_k`` instead, the
    covariance such pseudo-measurements' innovations do have; then all of them can be scored.
    A batch with a ``score_mask`` scores only those steps (the filter still uses every
    observed step).
    """

    def objective(theta: Theta, batch: Batch) -> Array:
        m = batch.steps.z.shape[-1]
        comps = list(range(m)) if components is None else components
        if estimate_aware:
            per_step, extra = _ll_estimate_aware(comps), batch.steps.mask
        elif components is None and batch.score_mask is None:
            per_step, extra = _ll_per_step, None
        else:
            per_step, extra = _ll_components(comps), batch.steps.mask
        if extra is not None and batch.score_mask is not None:
            extra = extra & batch.score_mask[..., None]
        ll, nobs = _batch_scan(problem, theta, batch, per_step, extra, remat_chunk,
                               context=estimate_aware)
        valid = valid_mask(batch.lengths, ll.shape[1])
        return -jnp.sum(jnp.where(valid, ll, 0.0)) / jnp.maximum(
            jnp.sum(jnp.where(valid, nobs, 0)), 1)

    return objective


# --------------------------------------------------------------------------- (2) truth
def _truth_per_step(states: Sequence[int] | None):
    def per_step(posterior: Gaussian, out: StepOutput, truth_row: Array):
        k = truth_row.shape[-1]
        e = posterior.mean[:k] - truth_row
        idx = jnp.arange(k) if states is None else jnp.asarray(states)
        es = e[idx]
        Ps = posterior.cov[idx][:, idx]
        q = jnp.dot(es, cho_solve(cho_factor(Ps, lower=True), es))
        return e * e, q

    return per_step


def _truth_terms(problem, theta, batch, states, remat_chunk):
    if batch.truth is None:
        raise ValueError("this objective needs batch.truth (synthetic logs)")
    sq, q = _batch_scan(problem, theta, batch, _truth_per_step(states), batch.truth,
                        remat_chunk)
    ok = valid_mask(batch.lengths, sq.shape[1])
    if batch.truth_mask is not None:
        ok = ok & batch.truth_mask
    return sq, q, ok


def pooled_mse(sq: Array, ok: Array) -> Array:
    """(k,) mean squared error per state over all logs' steps where ``ok`` (B, T); sq
    (B, T, k) squared errors."""
    return jnp.sum(jnp.where(ok[..., None], sq, 0.0), axis=(0, 1)) / jnp.maximum(jnp.sum(ok), 1)


def weighted_rmse(sq: Array, ok: Array, weights: Array) -> Array:
    """sqrt(sum_i w_i MSE_i / sum_i w_i), MSE_i over the steps where ``ok`` (B, T).

    sq: (B, T, k) squared errors; weights (k,) (e.g. 1/scale_i^2 to make units comparable).
    """
    mse = pooled_mse(sq, ok)
    w = jnp.asarray(weights, sq.dtype)
    return jnp.sqrt(jnp.sum(w * mse) / jnp.sum(w))


def nees_calibration(q: Array, ok: Array, dof: int) -> Array:
    """(log mean NEES - log dof)^2 over the steps where ``ok``: 0 for a consistent filter,
    symmetric in over- and under-confidence by a factor."""
    mean = jnp.sum(jnp.where(ok, q, 0.0)) / jnp.maximum(jnp.sum(ok), 1)
    return (jnp.log(mean) - math.log(dof)) ** 2


def rmse_objective(
    problem: Problem, weights: Array, *, remat_chunk: int | None = None
) -> Objective:
    """Weighted state RMSE against the truth (:func:`weighted_rmse`), weights (n_truth,)."""

    def objective(theta: Theta, batch: Batch) -> Array:
        sq, _, ok = _truth_terms(problem, theta, batch, None, remat_chunk)
        return weighted_rmse(sq, ok, weights)

    return objective


def nees_objective(
    problem: Problem, *, states: Sequence[int] | None = None, remat_chunk: int | None = None
) -> Objective:
    """NEES calibration (:func:`nees_calibration`) of the marginal on ``states`` (default all
    states with truth)."""

    def objective(theta: Theta, batch: Batch) -> Array:
        sq, q, ok = _truth_terms(problem, theta, batch, states, remat_chunk)
        dof = sq.shape[-1] if states is None else len(states)
        return nees_calibration(q, ok, dof)

    return objective


def truth_objective(
    problem: Problem,
    weights: Array,
    *,
    nees_weight: float = 1.0,
    states: Sequence[int] | None = None,
    remat_chunk: int | None = None,
) -> Objective:
    """``weighted_rmse + nees_weight * nees_calibration`` from one filter pass."""

    def objective(theta: Theta, batch: Batch) -> Array:
        sq, q, ok = _truth_terms(problem, theta, batch, states, remat_chunk)
        dof = sq.shape[-1] if states is None else len(states)
        return weighted_rmse(sq, ok, weights) + nees_weight * nees_calibration(q, ok, dof)

    return objective


def relative_rmse_objective(
    problem: Problem,
    reference: Mapping[int, float],
    *,
    nees_weight: float = 0.0,
    remat_chunk: int | None = None,
) -> Objective:
    """Mean over the states ``i`` of ``reference`` of ``RMSE_i / reference[i]`` (plus
    ``nees_weight`` times the NEES calibration of their marginal).

    reference: ``{state index: RMSE of a reference filter}`` in the state's units, e.g. the
    hand-tuned presets' errors: the objective is 1 for a filter as good as the reference
    in every state, and each state counts alike whatever its units.
    """
    idx = sorted(reference)
    ref = jnp.asarray([reference[i] for i in idx], jnp.float64)

    def objective(theta: Theta, batch: Batch) -> Array:
        sq, q, ok = _truth_terms(problem, theta, batch, idx, remat_chunk)
        loss = jnp.mean(jnp.sqrt(pooled_mse(sq[..., jnp.asarray(idx)], ok)) / ref)
        if nees_weight:
            loss = loss + nees_weight * nees_calibration(q, ok, len(idx))
        return loss

    return objective


# --------------------------------------------------------------------------- (3) the rate
def zero_phase_lowpass(y: Array, valid: Array, tau_steps: float) -> Array:
    """Forward-backward first-order low-pass of one log, zero phase lag.

    y: (T, k) signal; valid: (T,) bool (a prefix: padding at the end); tau_steps: time
    constant in steps. Invalid steps are replaced by the last valid sample first, so the
    result on the valid steps does not depend on the padding.
    """
    a = 1.0 - math.exp(-1.0 / float(tau_steps))
    last = jnp.maximum(jnp.sum(valid) - 1, 0)
    y = jnp.where(valid[:, None], y, y[last])

    def run(sig):
        def body(s, x):
            s = s + a * (x - s)
            return s, s

        return jax.lax.scan(body, sig[0], sig)[1]

    fwd = run(y)
    fwd = jnp.where(valid[:, None], fwd, fwd[last])  # constant extension: padding-proof
    return run(fwd[::-1])[::-1]


def rate_penalty(
    est: Array,
    measured: Array,
    valid: Array,
    *,
    tau_steps: float = 10.0,
    roughness_weight: float = 1.0,
    lag_weight: float = 1.0,
) -> Array:
    """The thesis's aim for the rotation rate: a smooth trend with small phase lag.

    est, measured: (B, T, k) estimated and measured rates [rad/s]; valid (B, T).

    ``J = roughness_weight * R + lag_weight * L`` with

    * roughness ``R = sum (Δ² est)² / sum (Δ² measured)²`` over steps whose neighbours are
      valid: the second-difference energy of the estimate relative to the raw measurement's
      (1 = as noisy as the gyro, -> 0 for a straight line);
    * lag ``L = sum (est - ref)² / sum (measured - mean)²`` with ``ref`` the zero-phase
      (forward-backward) low-pass of the measured rate, time constant ``tau_steps``: a trend
      with lag τ differs from the zero-phase trend by about τ·d(ref)/dt, so L grows as τ², and
      it also penalises bias. Both terms are dimensionless.
    """
    ref = jax.vmap(lambda y, v: zero_phase_lowpass(y, v, tau_steps))(measured, valid)
    v3 = valid[:, 2:] & valid[:, 1:-1] & valid[:, :-2]

    def d2(x):
        return x[:, 2:] - 2.0 * x[:, 1:-1] + x[:, :-2]

    rough = jnp.sum(jnp.where(v3[..., None], d2(est) ** 2, 0.0)) / jnp.maximum(
        jnp.sum(jnp.where(v3[..., None], d2(measured) ** 2, 0.0)), 1e-300)
    cnt = jnp.maximum(jnp.sum(valid), 1)
    mean = jnp.sum(jnp.where(valid[..., None], measured, 0.0), axis=(0, 1)) / cnt
    var = jnp.sum(jnp.where(valid[..., None], (measured - mean) ** 2, 0.0))
    lag = jnp.sum(jnp.where(valid[..., None], (est - ref) ** 2, 0.0)) / jnp.maximum(var, 1e-300)
    return roughness_weight * rough + lag_weight * lag


def phase_lag(est: Array, ref: Array, max_lag: int) -> Array:
    """Diagnostic (not differentiable): the lag in steps, 0..max_lag, maximising the
    normalised cross-correlation (Pearson, over the overlap) of ``est`` (T,) with ``ref`` (T,)
    shifted forward, i.e. est[k] ~ ref[k - lag]."""
    T = est.shape[0]

    def corr(lag):
        a, b = est[lag:], ref[:T - lag]
        a, b = a - jnp.mean(a), b - jnp.mean(b)
        return jnp.sum(a * b) / jnp.sqrt(jnp.sum(a * a) * jnp.sum(b * b) + 1e-300)

    return jnp.argmax(jnp.stack([corr(lag) for lag in range(max_lag + 1)]))


def rate_objective(
    problem: Problem,
    *,
    rate_states: Sequence[int],
    measured_rate: Callable[[Steps], Array],
    tau_steps: float = 10.0,
    roughness_weight: float = 1.0,
    lag_weight: float = 1.0,
    remat_chunk: int | None = None,
) -> Objective:
    """:func:`rate_penalty` of the filtered rates ``x[rate_states]`` against
    ``measured_rate(steps) (T, k)`` (the biped's: :func:`tuning.biped.biped_rate_objective`)."""
    idx = jnp.asarray(rate_states)

    def per_step(posterior: Gaussian, out: StepOutput, _):
        return posterior.mean[idx]

    def objective(theta: Theta, batch: Batch) -> Array:
        est = _batch_scan(problem, theta, batch, per_step, None, remat_chunk)
        measured = jax.vmap(measured_rate)(log_steps(problem, batch.steps))
        valid = valid_mask(batch.lengths, est.shape[1])
        return rate_penalty(est, measured, valid, tau_steps=tau_steps,
                            roughness_weight=roughness_weight, lag_weight=lag_weight)

    return objective
