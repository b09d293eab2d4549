"""The EKF for a batch of logs with the batch as the innermost, vectorised axis ("lanes").

``jax.vmap(filter)`` keeps every log's n x n matrices contiguous: each matrix product of a
step becomes a batched ``dot_general`` of B tiny products, and each Cholesky factorisation a
loop of B LAPACK calls. On CPU that is dominated by per-call overhead, so batching 256 logs
gained only about 3x over one log. Here every array of a step carries the batch as its last
axis (mean (n, B), covariance (n, n, B)) and the matrix algebra is written as broadcast
products and sums over that layout, with the m x m Cholesky factorisation and the triangular
solves unrolled over the (static) measurement dimension. Every operation of a step is then
one fused, SIMD-vectorised loop over the B logs, and the per-step overhead is paid once for
the whole batch instead of once per log and matrix.

The mathematics is exactly :func:`jaxest.core.filter`'s (Joseph-form update, symmetrised
covariances, masks that make an unobserved component contribute nothing, the model's reset
and prepare hooks); only the order of floating-point operations differs, so results agree
with ``jax.vmap(filter)`` to rounding (about 1e-12 relative on the tests). The model's
functions are the ordinary per-log ones: they are mapped over the lanes with ``jax.vmap``
(``in_axes=-1``), their Jacobians still come from ``jax.jacfwd``.

Use :func:`lane_filter` instead of :func:`jaxest.core.batch_filter` when B is large (tens of
logs and more); it takes and returns the same batch-leading layout, and composes with
``jit``, ``grad`` and :mod:`jaxest.core.sharding`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxest.core import smallmat as sm
from jaxest.core.data import pad_batch
from jaxest.core.model import StateSpaceModel, observation_and_jacobians, transition_and_jacobians
from jaxest.core.scan import filter_step, run_steps, stack_result
from jaxest.core.types import FilterResult, Gaussian, Noise, PyTree, StepOutput, Steps

# --------------------------------------------------------------------------- filter
def _lanes(fn, in_axes):
    """``fn`` mapped over the last axis of its mapped arguments, outputs lane-last."""
    return jax.vmap(fn, in_axes=in_axes, out_axes=-1)


def _lane_step(model: StateSpaceModel, params: PyTree, p_ax, noise: Noise, belief: Gaussian,
               row: Steps) -> tuple[Gaussian, StepOutput]:
    """One filter step on all lanes: belief mean (n, B), cov (n, n, B); row leaves (..., B)."""
    nw, nv = noise.Q.shape[-1], noise.R.shape[-1]

    def lift(fn, n_args):  # a per-log hook (params first) mapped over the lanes
        return _lanes(fn, (p_ax,) + (-1,) * (n_args - 1))

    def predict(b: Gaussian, r: Steps):
        x_pred, A, W, aux = _lanes(
            lambda p, x_, u_, t_, dt_: transition_and_jacobians(model, p, x_, u_, t_, dt_, nw),
            (p_ax, -1, -1, -1, -1),
        )(params, b.mean, r.u, r.t - r.dt, r.dt)
        Q = noise.Q[..., None] if W is None else sm.mm(sm.mm(W, noise.Q[..., None]), sm.tr(W))
        return Gaussian(x_pred, sm.predict_cov(A, b.cov, Q)), A, aux

    def correct(predicted: Gaussian, r: Steps):
        x_pred, P_pred = predicted
        z_hat, Z, V = _lanes(
            lambda p, x_, u_, t_: observation_and_jacobians(model, p, x_, u_, t_, nv),
            (p_ax, -1, -1, -1),
        )(params, x_pred, r.u, r.t)
        R = noise.R[..., None] if V is None else sm.mm(sm.mm(V, noise.R[..., None]), sm.tr(V))
        obs = jnp.logical_and(jnp.asarray(r.mask, bool), jnp.isfinite(r.z))  # (m, B)
        e, Z, R = sm.masked_measurement(r.z, z_hat, Z, R, obs)
        nobs = jnp.sum(obs, axis=0)
        x_post, P_post, S, ll = sm.joseph_update(x_pred, P_pred, e, Z, R, nobs)
        return Gaussian(x_post, P_post), e, S, ll, nobs

    return filter_step(model, params, belief, row, predict, correct, lift=lift)


def _to_lanes(tree: PyTree, axis: int) -> PyTree:
    return jax.tree_util.tree_map(lambda a: jnp.moveaxis(jnp.asarray(a), axis, -1), tree)


def _lane_filter_block(
    model: StateSpaceModel,
    params: PyTree,
    noise: Noise,
    init: Gaussian,
    steps: Steps,
    params_batched: bool,
) -> FilterResult:
    """One lane block: every log of the block in one lane (see :func:`lane_filter`)."""
    p_ax = -1 if params_batched else None
    lp = _to_lanes(params, 0) if params_batched else params
    x0 = jnp.moveaxis(init.mean, 0, -1)  # (n, B)
    P0 = jnp.moveaxis(init.cov, 0, -1)  # (n, n, B)
    # (B, T, ...) -> (T, ..., B): the scan runs over T, every leaf keeps the batch last
    xs = jax.tree_util.tree_map(lambda a: jnp.moveaxis(a, 0, -1), steps)

    filtered, out = run_steps(lambda b, r: _lane_step(model, lp, p_ax, noise, b, r),
                              Gaussian(x0, P0), xs)
    # (T, ..., B) -> (B, T, ...)
    back = lambda a: jnp.moveaxis(a, -1, 0)  # noqa: E731
    return stack_result(*jax.tree_util.tree_map(back, (filtered, out)))


def lane_filter(
    model: StateSpaceModel,
    params: PyTree,
    noise: Noise,
    init: Gaussian,
    steps: Steps,
    *,
    params_batched: bool = False,
    width: int = 32,
) -> FilterResult:
    """:func:`jaxest.core.batch_filter` computed with the batch as the innermost axis.

    init: Gaussian with mean (B, n), cov (B, n, n). steps: :class:`Steps` with leading axes
    (B, T) on every leaf. params: shared PyTree, or with a leading axis B on every leaf when
    ``params_batched``. noise: shared Q (nw, nw), R (nv, nv).
    width: logs per lane block (static). The batch is cut into blocks of ``width`` logs
    (the last one padded by repeating a log), and the blocks run one after the other, each
    over the whole log: a block's working set stays in cache. 16 to 64 is best on CPU.
    Returns the :class:`FilterResult` of ``jax.vmap(filter)``: leading axes (B, T). Under
    ``jit`` only the outputs that are used are computed (e.g. ``total_log_likelihood``).
    """
    B = init.mean.shape[0]
    w = max(1, min(int(width), B))
    nb = -(-B // w)
    padded, _ = pad_batch((init, steps, params) if params_batched else (init, steps), w)
    args = jax.tree_util.tree_map(
        lambda a: jnp.asarray(a).reshape((nb, w) + jnp.shape(a)[1:]), padded)
    if params_batched:
        run = lambda a: _lane_filter_block(model, a[2], noise, a[0], a[1], True)  # noqa: E731
    else:
        run = lambda a: _lane_filter_block(model, params, noise, a[0], a[1], False)  # noqa: E731
    out = jax.lax.map(run, args) if nb > 1 else jax.tree_util.tree_map(
        lambda a: a[None], run(jax.tree_util.tree_map(lambda a: a[0], args)))
    return jax.tree_util.tree_map(lambda a: a.reshape((nb * w,) + a.shape[2:])[:B], out)


def batch_filter(
    model: StateSpaceModel,
    params: PyTree,
    noise: Noise,
    init: Gaussian,
    steps: Steps,
) -> FilterResult:
    """:func:`jaxest.core.filter` over a batch of logs: ``init`` and ``steps`` carry a
    leading batch axis B (logs of unequal length are padded with masked rows, see
    :func:`jaxest.core.data.stack_steps`); ``params`` and ``noise`` are shared.

    Computed by :func:`jaxest.core.lanes.lane_filter` (the batch as the innermost axis), which
    gives the numbers of ``jax.vmap(filter, in_axes=(None, None, None, 0, 0))`` to rounding and is
    several times faster for large batches."""
    return lane_filter(model, params, noise, init, steps)
