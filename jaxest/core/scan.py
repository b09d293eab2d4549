"""The one scan driver and the one predict-then-update sequence of every filter variant.

Every whole-log filter of the core is a *step* plugged into :func:`run_steps`::

    step(belief, row) -> (posterior, StepOutput)

- :func:`jaxest.core.ekf.filter`: the EKF step (full covariances, LAPACK),
- :func:`jaxest.core.sqrt.sqrt_filter`: the square-root step (Cholesky factors, QR),
- :func:`jaxest.core.lanes.lane_filter`: the lane step (a batch of logs as the last axis),
- ``tuning.objectives.scan_filter``: the EKF step, keeping a few numbers per step and
  rematerialised in chunks (``remat_chunk``).

Each of those steps is :func:`filter_step` given its own prediction and correction, so the
model's hooks (``reset`` before the prediction, ``prepare_update`` between prediction and
correction) are applied here and nowhere else: a new hook is one edit. The host-level chunk
loop of :func:`jaxest.pipeline.estimate_steps` calls :func:`jaxest.core.ekf.filter` per chunk,
and the parallel-in-time filter (:mod:`jaxest.core.parallel`) is an associative scan of a
different algorithm, not a sequence of steps.

What :func:`run_steps` keeps of each step is ``keep(StepRecord)``: by default the posterior
and the step's :class:`StepOutput`; an objective keeps only a scalar or two, so the
covariances of all steps are never stored.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from jaxest.core.model import StateSpaceModel
from jaxest.core.types import Array, FilterResult, Gaussian, PyTree, StepOutput, Steps

#: ``lift(hook, n_args)``: the per-log hook as the step calls it (identity for one log,
#: ``jax.vmap`` over the last axis for lanes).
Lift = Callable[[Callable, int], Callable]


def _same(fn: Callable, n_args: int) -> Callable:
    return fn


def prepare_row(
    model: StateSpaceModel, params: PyTree, x_prev: Array, x_pred: Array, row: Steps,
    lift: Lift = _same,
) -> Steps:
    """Apply the model's ``prepare_update`` hook (if any) to one row of data."""
    if model.prepare_update is None:
        return row
    return lift(model.prepare_update, 4)(params, x_prev, x_pred, row)


def apply_reset(
    model: StateSpaceModel, params: PyTree, belief: PyTree, row: Steps, to_full=None,
    from_full=None, lift: Lift = _same,
) -> tuple[PyTree, Array]:
    """Apply the model's ``reset`` hook (if any) to the previous posterior.

    ``to_full``/``from_full`` convert a square-root belief to a :class:`Gaussian` and back.
    Returns ``(belief, flag ())`` (``flag (B,)`` on lanes).
    """
    if model.reset is None:  # no reset: False, for each lane where there are lanes
        return belief, jnp.zeros(jnp.shape(belief.mean)[1:], bool)
    full = belief if to_full is None else to_full(belief)
    new, flag = lift(model.reset, 3)(params, full, row)
    new = new if from_full is None else from_full(new)
    return jax.tree_util.tree_map(lambda a, b: jnp.where(flag, a, b), new, belief), flag


def filter_step(
    model: StateSpaceModel,
    params: PyTree,
    belief: PyTree,
    row: Steps,
    predict: Callable[[PyTree, Steps], tuple[PyTree, Array, PyTree]],
    correct: Callable[[PyTree, Steps], tuple[PyTree, Array, Array, Array, Array]],
    *,
    to_full=None,
    from_full=None,
    lift: Lift = _same,
) -> tuple[PyTree, StepOutput]:
    """One filter step, the same for every variant: the model's reset, ``predict`` into step
    k with ``row.u``, the model's ``prepare_update``, then ``correct`` with ``row.z``.

    predict(belief, row) -> (predicted, A (n, n), aux);
    correct(predicted, row) -> (posterior, innovation (m,), S (m, m), log_likelihood (),
    num_observed ()). ``to_full``/``from_full``: see :func:`apply_reset`; ``lift``: how the
    per-log hooks are called (see :data:`Lift`). ``A`` is zeroed on a reset step (the
    smoother must not run back through it). Returns the posterior and the step's
    :class:`StepOutput`.
    """
    belief, was_reset = apply_reset(model, params, belief, row, to_full, from_full, lift)
    predicted, A, aux = predict(belief, row)
    row = prepare_row(model, params, belief.mean, predicted.mean, row, lift)
    posterior, e, S, ll, nobs = correct(predicted, row)
    A = jnp.where(was_reset, 0.0, A)
    return posterior, StepOutput(predicted, A, e, S, ll, nobs, aux, was_reset)


class StepRecord(NamedTuple):
    """One step as :func:`run_steps` sees it: the belief before the step (``prior``), the
    step's data row (before the model's ``prepare_update``), the posterior, the step's
    :class:`StepOutput` and the step's row of ``extra`` (or None)."""

    prior: PyTree
    row: Steps
    posterior: PyTree
    out: StepOutput
    extra: PyTree


def keep_all(record: StepRecord) -> tuple[PyTree, StepOutput]:
    """The default of :func:`run_steps`: every step's posterior and output."""
    return record.posterior, record.out


def pad_rows(tree: PyTree, n_pad: int, masked_steps: bool) -> PyTree:
    """Append ``n_pad`` copies of the last row (with every mask False for :class:`Steps`)."""
    if n_pad == 0:
        return tree
    padded = jax.tree_util.tree_map(
        lambda a: jnp.concatenate([a, jnp.repeat(a[-1:], n_pad, axis=0)]), tree)
    if masked_steps:
        T = tree.mask.shape[0]
        valid = (jnp.arange(T + n_pad) < T)[:, None]
        padded = padded._replace(mask=padded.mask & valid)
    return padded


def run_steps(
    step: Callable[[PyTree, Steps], tuple[PyTree, StepOutput]],
    init: PyTree,
    steps: Steps,
    *,
    keep: Callable[[StepRecord], PyTree] = keep_all,
    extra: PyTree = None,
    remat_chunk: int | None = None,
) -> PyTree:
    """Scan ``step`` over the rows of ``steps`` (leading axis T), from the belief ``init``.

    Returns ``keep(StepRecord)`` of every step, stacked along a leading axis T. ``extra``: a
    PyTree with leading axis T (e.g. the truth) whose rows reach ``keep``, or None.

    With ``remat_chunk = c`` (static) the scan runs over ceil(T/c) chunks of c steps, each
    chunk's inner scan wrapped in ``jax.checkpoint``: reverse mode stores one belief per
    chunk plus one chunk's intermediates, O(T/c + c) instead of O(T). Padding to a multiple
    of c uses masked steps whose outputs are cut off, so the result does not depend on c.
    """

    def body(belief, xs):
        row, ex = xs
        posterior, out = step(belief, row)
        return posterior, keep(StepRecord(belief, row, posterior, out, ex))

    T = steps.z.shape[0]
    if remat_chunk is None or remat_chunk >= T:
        _, ys = jax.lax.scan(body, init, (steps, extra))
        return ys

    c = int(remat_chunk)
    n_chunks = -(-T // c)
    n_pad = n_chunks * c - T
    xs = (pad_rows(steps, n_pad, True), pad_rows(extra, n_pad, False))
    xs = jax.tree_util.tree_map(lambda a: a.reshape((n_chunks, c) + a.shape[1:]), xs)

    @jax.checkpoint
    def chunk(belief, xs_c):
        return jax.lax.scan(body, belief, xs_c)

    _, ys = jax.lax.scan(chunk, init, xs)
    return jax.tree_util.tree_map(lambda a: a.reshape((n_chunks * c,) + a.shape[2:])[:T], ys)


def stack_result(filtered: Gaussian, out: StepOutput) -> FilterResult:
    """The :class:`FilterResult` of a whole log from the stacked posteriors and outputs."""
    return FilterResult(
        filtered=filtered,
        predicted=out.predicted,
        transition_jacobian=out.transition_jacobian,
        innovation=out.innovation,
        innovation_cov=out.innovation_cov,
        log_likelihood=out.log_likelihood,
        num_observed=out.num_observed,
        aux=out.aux,
        reset=out.reset,
    )
