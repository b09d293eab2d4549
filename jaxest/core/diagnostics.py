"""Filter diagnostics: NIS, NEES, trace(P) (thesis eq. 4.1) and observability (thesis 4.1).

All functions are pure and work on one log (leading axis T) or, with ``vmap``, on a batch.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.scipy.linalg import cho_factor, cho_solve

from jaxest.core.types import Array, FilterResult, Gaussian


def _quadratic_form(e: Array, S: Array) -> Array:
    """e^T S^-1 e over leading axes; e (..., m), S (..., m, m)."""

    def one(e1, S1):
        return jnp.dot(e1, cho_solve(cho_factor(S1, lower=True), e1))

    flat_e = e.reshape((-1, e.shape[-1]))
    flat_S = S.reshape((-1,) + S.shape[-2:])
    return jax.vmap(one)(flat_e, flat_S).reshape(e.shape[:-1])


def nis(result: FilterResult) -> tuple[Array, Array]:
    """Normalised innovation squared per step, ``e^T S^-1 e`` over the observed components.

    Returns ``(nis (T,), dof (T,))``; for a consistent filter ``nis`` is chi-square
    distributed with ``dof`` degrees of freedom (0 on steps without measurements).
    """
    return _quadratic_form(result.innovation, result.innovation_cov), result.num_observed


def nees(estimate: Gaussian, truth: Array) -> Array:
    """Normalised estimation error squared per step, ``(x - x_true)^T P^-1 (x - x_true)``.

    estimate: Gaussian with mean (T, n), cov (T, n, n); truth: (T, n). Returns (T,);
    chi-square with n degrees of freedom for a consistent filter.
    """
    return _quadratic_form(estimate.mean - truth, estimate.cov)


def trace_cov(estimate: Gaussian) -> Array:
    """trace(P_k) per step (thesis eq. 3.14/4.1: the expected squared estimation error)."""
    return jnp.trace(estimate.cov, axis1=-2, axis2=-1)


def observability_matrix(A: Array, Z: Array) -> Array:
    """Kalman observability matrix ``[Z; Z A; ...; Z A^{n-1}]`` of shape (n m, n)."""
    n = A.shape[-1]

    def body(ZA, _):
        return ZA @ A, ZA

    _, blocks = jax.lax.scan(body, Z, None, length=n)
    return blocks.reshape((-1, n))


def observability_rank(A: Array, Z: Array, rtol: float | None = None) -> Array:
    """Numerical rank of the observability matrix of the pair (A, Z) (Kalman criterion).

    The state is scaled first (columns of the observability matrix to unit norm) so that
    states in different units do not decide the rank; singular values below
    ``rtol * s_max`` count as zero (default ``rtol = n m * eps``).
    Returns a () int array; ``n`` means the linearised system is fully observable.
    """
    obs = observability_matrix(A, Z)
    obs = obs / jnp.maximum(jnp.linalg.norm(obs, axis=0, keepdims=True),
                            jnp.finfo(obs.dtype).tiny)
    s = jnp.linalg.svd(obs, compute_uv=False)
    if rtol is None:
        rtol = max(obs.shape) * float(jnp.finfo(obs.dtype).eps)
    return jnp.sum(s > rtol * s[0])
