"""Extended Rauch-Tung-Striebel smoother for offline logs.

It runs backwards over a :class:`~jaxest.core.types.FilterResult` and reuses the filter's own
linearisation (``transition_jacobian``) and predictions, so masks, multi-rate data and batching
carry over unchanged: smooth a batch with ``jax.vmap(rts_smoother)``.

    G_k     = P_k A_{k+1}^T P_pred,{k+1}^{-1}
    m_k|T   = m_k + G_k (m_{k+1}|T - m_pred,{k+1})
    P_k|T   = P_k + G_k (P_{k+1}|T - P_pred,{k+1}) G_k^T
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.scipy.linalg import cho_factor, cho_solve

from jaxest.core.ekf import symmetrize
from jaxest.core.types import Array, FilterResult, Gaussian, SmootherResult


class SmootherBoundary(NamedTuple):
    """What the backward pass needs from the step after a segment, to smooth a long log in
    segments (newest first): that step's smoothed Gaussian, its prediction and its A."""

    smoothed: Gaussian
    predicted: Gaussian
    transition_jacobian: Array


def boundary(result: FilterResult, smoothed: Gaussian) -> SmootherBoundary:
    """The :class:`SmootherBoundary` at the first step of a smoothed segment."""
    first = lambda a: a[0]  # noqa: E731
    return SmootherBoundary(
        jax.tree_util.tree_map(first, smoothed),
        jax.tree_util.tree_map(first, result.predicted),
        result.transition_jacobian[0],
    )


def _backward_step(carry, inputs):
    m_next, P_next = carry
    m, P, m_pred, P_pred, A = inputs
    G = cho_solve(cho_factor(P_pred, lower=True), A @ P).T  # P A^T P_pred^-1
    m_s = m + G @ (m_next - m_pred)
    P_s = symmetrize(P + G @ (P_next - P_pred) @ G.T)
    return (m_s, P_s), (m_s, P_s, G)


def rts_smoother(result: FilterResult, terminal: SmootherBoundary | None = None) -> SmootherResult:
    """Smoothed Gaussians x_k | z_1..z_T for every step of a filtered log.

    result: output of :func:`jaxest.core.filter` (or ``sqrt_filter``), leading axis T.
    terminal: for a log filtered and smoothed in segments, the boundary of the following
    segment (see :func:`boundary`); ``None`` for the end of the log.
    Returns :class:`SmootherResult` with mean (T, n), cov (T, n, n) and gains (T, n, n).
    """
    filt = result.filtered
    if terminal is not None:
        cat = lambda a, b: jnp.concatenate([a[1:], b[None]], axis=0)  # noqa: E731
        xs = (
            filt.mean,
            filt.cov,
            cat(result.predicted.mean, terminal.predicted.mean),
            cat(result.predicted.cov, terminal.predicted.cov),
            cat(result.transition_jacobian, terminal.transition_jacobian),
        )
        _, (means, covs, gains) = jax.lax.scan(
            _backward_step, (terminal.smoothed.mean, terminal.smoothed.cov), xs, reverse=True
        )
        return SmootherResult(Gaussian(means, covs), gains)
    # Step k pairs with the prediction into step k+1 and its Jacobian A_{k+1}.
    xs = (
        filt.mean[:-1],
        filt.cov[:-1],
        result.predicted.mean[1:],
        result.predicted.cov[1:],
        result.transition_jacobian[1:],
    )

    last = (filt.mean[-1], filt.cov[-1])
    _, (means, covs, gains) = jax.lax.scan(_backward_step, last, xs, reverse=True)
    n = filt.mean.shape[-1]
    smoothed = Gaussian(
        jnp.concatenate([means, filt.mean[-1:]], axis=0),
        jnp.concatenate([covs, filt.cov[-1:]], axis=0),
    )
    gains = jnp.concatenate([gains, jnp.zeros((1, n, n), gains.dtype)], axis=0)
    return SmootherResult(smoothed, gains)
