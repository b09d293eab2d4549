"""The extended Kalman filter of eq. 3.17-3.19 as pure functions.

``predict`` and ``update`` are the building blocks, ``step`` is one of each and ``filter``
scans ``step`` over a whole log with ``lax.scan``. Nothing holds state; every function
composes with ``jit``, ``vmap`` (a batch of logs: map over ``init`` and ``steps``), ``scan`` and
``grad`` (e.g. of the total log-likelihood with respect to ``noise`` or ``params``).

Numerical care: covariances are symmetrised after every prediction and update, the update
uses the Joseph form ``(I - K Z) P (I - K Z)^T + K R K^T``, and every inverse is a Cholesky
solve. (:mod:`jaxest.core.lanes` runs the same step with the fused small-matrix algebra of
:mod:`jaxest.core.smallmat`, the batch as the innermost axis; its unrolled Cholesky makes
reverse-mode programs compile 2-3x slower, so the single-log step here keeps LAPACK.)
The square-root variant (:mod:`jaxest.core.sqrt`) propagates Cholesky factors instead.

Masks: a component whose mask is False (or whose sample is not finite) contributes nothing:
its row of Z is zeroed and its rows/columns of the innovation covariance replaced by the
identity, so the gain's column for it is exactly zero. A step with nothing observed therefore
returns the prediction bit for bit, with a log-likelihood term of exactly 0.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from jax.scipy.linalg import cho_solve, solve_triangular

from jaxest.core.model import (
    StateSpaceModel,
    observation_and_jacobians,
    transition_and_jacobians,
)
from jaxest.core.scan import filter_step, run_steps, stack_result
from jaxest.core.types import (
    Array,
    FilterResult,
    Gaussian,
    Noise,
    PyTree,
    StepOutput,
    Steps,
)

_LOG_2PI = math.log(2.0 * math.pi)


def symmetrize(P: Array) -> Array:
    """(P + P^T) / 2 over the last two axes: exact for an already symmetric P."""
    return 0.5 * (P + jnp.swapaxes(P, -1, -2))


def predict(
    model: StateSpaceModel,
    params: PyTree,
    noise: Noise,
    belief: Gaussian,
    u: PyTree,
    t: Array,
    dt: Array,
) -> tuple[Gaussian, Array, PyTree]:
    """Prediction of eq. 3.17: ``x_pred = f(x, u, 0, t)``, ``P_pred = A P A^T + W Q W^T``.

    ``t`` is the time at the start of the interval, ``dt`` its length [s].
    Returns ``(Gaussian(x_pred (n,), P_pred (n, n)), A (n, n), aux)``.
    """
    x, P = belief
    x_pred, A, W, aux = transition_and_jacobians(
        model, params, x, u, t, dt, noise.Q.shape[-1]
    )
    Qk = noise.Q if W is None else W @ noise.Q @ W.T
    P_pred = symmetrize(A @ P @ A.T + Qk)
    return Gaussian(x_pred, P_pred), A, aux


def observed_mask(z: Array, mask: Array) -> Array:
    """(m,) bool: the mask, with non-finite samples treated as missing."""
    return jnp.logical_and(jnp.asarray(mask, dtype=bool), jnp.isfinite(z))


def masked_measurement(
    z: Array, z_hat: Array, Z: Array, R: Array, observed: Array
) -> tuple[Array, Array, Array]:
    """Innovation, Jacobian and noise covariance with unobserved components neutralised.

    Returns ``(e (m,), Z (m, n), R (m, m))``: ``e`` and the rows of ``Z`` are zero where
    ``observed`` is False, and ``R`` holds the identity in those rows and columns.
    """
    e = jnp.where(observed, jnp.where(observed, z, 0.0) - z_hat, 0.0)
    Z = jnp.where(observed[:, None], Z, 0.0)
    both = observed[:, None] & observed[None, :]
    R = jnp.where(both, R, 0.0) + jnp.diag(jnp.where(observed, 0.0, 1.0))
    return e, Z, R


def gaussian_log_likelihood(e: Array, S_chol: Array, num_observed: Array) -> Array:
    """log N(e; 0, S) from the lower Cholesky factor of S, counting ``num_observed``
    dimensions (masked ones carry e = 0 and a unit diagonal, so contribute 0)."""
    alpha = jax.scipy.linalg.solve_triangular(S_chol, e, lower=True)
    logdet = 2.0 * jnp.sum(jnp.log(jnp.abs(jnp.diagonal(S_chol))))
    return -0.5 * (jnp.dot(alpha, alpha) + logdet + num_observed * _LOG_2PI)


def update(
    model: StateSpaceModel,
    params: PyTree,
    noise: Noise,
    predicted: Gaussian,
    z: Array,
    mask: Array,
    u: PyTree,
    t: Array,
    *,
    joseph: bool = True,
) -> tuple[Gaussian, Array, Array, Array, Array]:
    """Correction of eq. 3.18 in Joseph form, with a per-component mask.

    z: (m,) measurement at time t; mask: (m,) bool. ``joseph=False``: the covariance as
    ``P - W^T W`` with ``W = L^-1 Z P`` (L the Cholesky factor of S), the standard form
    ``P - K S K^T``: the same covariance in exact arithmetic, about a third cheaper, without
    the Joseph form's guarantee of a positive semi-definite result under rounding.
    Returns ``(posterior, innovation (m,), S (m, m), log_likelihood (), num_observed ())``.
    """
    x_pred, P_pred = predicted
    z_hat, Z, V = observation_and_jacobians(model, params, x_pred, u, t, noise.R.shape[-1])
    Rk = noise.R if V is None else V @ noise.R @ V.T
    observed = observed_mask(z, mask)
    e, Z, Rk = masked_measurement(z, z_hat, Z, Rk, observed)

    PZt = P_pred @ Z.T
    S = symmetrize(Z @ PZt + Rk)
    S_chol = jnp.linalg.cholesky(S)
    if joseph:
        K = cho_solve((S_chol, True), PZt.T).T  # (n, m) = P Z^T S^-1
        IKZ = jnp.eye(x_pred.shape[-1], dtype=P_pred.dtype) - K @ Z
        P_post = symmetrize(IKZ @ P_pred @ IKZ.T + K @ Rk @ K.T)
    else:
        W = solve_triangular(S_chol, PZt.T, lower=True)  # (m, n) = L^-1 Z P
        K = solve_triangular(S_chol, W, lower=True, trans=1).T  # (n, m) = P Z^T S^-1
        P_post = symmetrize(P_pred - W.T @ W)
    x_post = x_pred + K @ e

    num_observed = jnp.sum(observed)
    ll = gaussian_log_likelihood(e, S_chol, num_observed)
    return Gaussian(x_post, P_post), e, S, ll, num_observed


def step(
    model: StateSpaceModel,
    params: PyTree,
    noise: Noise,
    belief: Gaussian,
    row: Steps,
    *,
    joseph: bool = True,
) -> tuple[Gaussian, StepOutput]:
    """One filter step: predict into step k with ``row.u``, then update with ``row.z``
    (the model's hooks applied by :func:`jaxest.core.scan.filter_step`; ``joseph``: see
    :func:`update`).

    ``row`` is one row of :class:`Steps` (no time axis). Returns the posterior and the
    step's :class:`StepOutput`.
    """
    return filter_step(
        model, params, belief, row,
        lambda b, r: predict(model, params, noise, b, r.u, r.t - r.dt, r.dt),
        lambda p, r: update(model, params, noise, p, r.z, r.mask, r.u, r.t, joseph=joseph),
    )


def filter(  # noqa: A001  (the natural name; shadows the builtin only inside this module)
    model: StateSpaceModel,
    params: PyTree,
    noise: Noise,
    init: Gaussian,
    steps: Steps,
    *,
    remat_chunk: int | None = None,
) -> FilterResult:
    """Run the EKF over a whole log (:func:`jaxest.core.scan.run_steps`: ``lax.scan``).

    init: prior Gaussian of the state at step 0 (mean (n,), cov (n, n)).
    steps: :class:`Steps` with leading axis T. remat_chunk: rematerialise the reverse pass in
    chunks of this many steps (see :func:`~jaxest.core.scan.run_steps`), or None.
    Returns a :class:`FilterResult` with leading axis T. For a batch of logs use
    ``jax.vmap(filter, in_axes=(None, None, None, 0, 0))`` (see :func:`batch_filter`).
    """
    filtered, out = run_steps(lambda b, r: step(model, params, noise, b, r), init, steps,
                              remat_chunk=remat_chunk)
    return stack_result(filtered, out)
