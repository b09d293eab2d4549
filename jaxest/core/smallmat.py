"""Small-matrix algebra as fused elementwise loops, with an optional trailing "lane" axis.

On CPU, a filter step on n x n matrices with n ~ 6..14 is dominated by per-operation
overhead: every ``@`` becomes a separate ``dot`` call and every Cholesky factorisation or
triangular solve a LAPACK custom call, none of which XLA can fuse with its neighbours. Written
as broadcast products and sums, with the m x m factorisation unrolled over the static m, the
same arithmetic compiles to a few dozen fused loops per step. The same code, given a trailing
axis B, processes B independent problems in SIMD lanes (see :mod:`jaxest.core.lanes`).

Conventions: every array carries a trailing lane axis ``L`` (1 for one problem): a matrix is
(i, j, L), a vector (i, L), a scalar (L,). The results agree with ``jnp.linalg`` to rounding
(the order of the floating-point sums differs).
"""

from __future__ import annotations

import math
from typing import cast

import jax.numpy as jnp

from jaxest.core.types import Array

LOG_2PI = math.log(2.0 * math.pi)


def mm(a: Array, b: Array) -> Array:
    """(i, k, L) x (k, j, L) -> (i, j, L): one matrix product per lane."""
    return jnp.sum(a[:, :, None, :] * b[None, :, :, :], axis=1)


def mv(a: Array, v: Array) -> Array:
    """(i, k, L) x (k, L) -> (i, L)."""
    return jnp.sum(a * v[None, :, :], axis=1)


def tr(a: Array) -> Array:
    """Transpose of every lane's matrix: (i, j, L) -> (j, i, L)."""
    return jnp.swapaxes(a, 0, 1)


def sym(P: Array) -> Array:
    """(P + P^T) / 2 per lane (exact for an already symmetric P)."""
    return 0.5 * (P + tr(P))


def eye(n: int, dtype) -> Array:
    """(n, n, 1) identity."""
    return jnp.eye(n, dtype=dtype)[..., None]


def cholesky(S: Array) -> list[list[Array | None]]:
    """Lower Cholesky factor of every lane's (m, m) matrix, unrolled over the static m.

    Returns ``L`` as nested lists: ``L[i][j]`` (L,) for j <= i, None above the diagonal.
    """
    m = S.shape[0]
    L: list[list[Array | None]] = [[None] * m for _ in range(m)]
    for j in range(m):
        d = S[j, j]
        for k in range(j):  # entries on and below the diagonal are set (not None)
            d = d - cast(Array, L[j][k]) * cast(Array, L[j][k])
        L[j][j] = jnp.sqrt(d)
        for i in range(j + 1, m):
            s = S[i, j]
            for k in range(j):
                s = s - cast(Array, L[i][k]) * cast(Array, L[j][k])
            L[i][j] = s / L[j][j]
    return L


def forward(L, b: list[Array]) -> list[Array]:
    """Solve L y = b per lane; ``b`` a list of m arrays of any shape (..., L)."""
    y: list[Array] = []
    for i in range(len(b)):
        s = b[i]
        for k in range(i):
            s = s - L[i][k] * y[k]
        y.append(s / L[i][i])
    return y


def backward(L, y: list[Array]) -> list[Array]:
    """Solve L^T x = y per lane."""
    m = len(y)
    x: list[Array | None] = [None] * m
    for i in reversed(range(m)):
        s = y[i]
        for k in range(i + 1, m):
            s = s - L[k][i] * x[k]
        x[i] = s / L[i][i]
    return x


def cho_solve_rows(L, B: Array) -> Array:
    """S^-1 B per lane for S = L L^T: B (m, c, L) -> (m, c, L)."""
    m = B.shape[0]
    return jnp.stack(backward(L, forward(L, [B[i] for i in range(m)])), axis=0)


def masked_measurement(z: Array, z_hat: Array, Z: Array, R: Array, observed: Array):
    """Innovation (m, L), Jacobian (m, n, L) and noise covariance (m, m, L) with unobserved
    components neutralised: zero innovation and Z row, identity in R's row and column."""
    m = z.shape[0]
    e = jnp.where(observed, jnp.where(observed, z, 0.0) - z_hat, 0.0)
    Z = jnp.where(observed[:, None, :], Z, 0.0)
    both = observed[:, None, :] & observed[None, :, :]
    R = jnp.where(both, R, 0.0) + eye(m, R.dtype) * jnp.where(observed, 0.0, 1.0)[None, :, :]
    return e, Z, R


def predict_cov(A: Array, P: Array, Q: Array) -> Array:
    """sym(A P A^T + Q): A, P (n, n, L), Q (n, n, L or 1)."""
    return sym(mm(mm(A, P), tr(A)) + Q)


def joseph_update(x: Array, P: Array, e: Array, Z: Array, R: Array, num_observed: Array):
    """Kalman update in Joseph form per lane (eq. 3.18).

    x (n, L), P (n, n, L), e (m, L) innovation, Z (m, n, L), R (m, m, L) (already masked).
    Returns ``(x_post (n, L), P_post (n, n, L), S (m, m, L), log_likelihood (L,))``.
    """
    n, m = x.shape[0], e.shape[0]
    PZt = mm(P, tr(Z))  # (n, m, L)
    S = sym(mm(Z, PZt) + R)  # (m, m, L)
    L = cholesky(S)
    Kt = cho_solve_rows(L, tr(PZt))  # (m, n, L) = S^-1 Z P
    K = tr(Kt)  # (n, m, L)
    x_post = x + mv(K, e)
    IKZ = eye(n, x.dtype) - mm(K, Z)
    P_post = sym(mm(mm(IKZ, P), tr(IKZ)) + mm(mm(K, R), Kt))
    alpha = forward(L, [e[i] for i in range(m)])
    quad = sum(a * a for a in alpha)
    logdet = 2.0 * sum(jnp.log(jnp.abs(cast(Array, L[i][i]))) for i in range(m))
    ll = -0.5 * (quad + logdet + num_observed * LOG_2PI)
    return x_post, P_post, S, ll
