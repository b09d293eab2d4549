"""Square-root (Cholesky) EKF: the same filter, propagating ``chol`` with ``cov = chol chol^T``.

Prediction and update are QR "array algorithms": the posterior factor comes out of one QR
decomposition of a block matrix built from the prior factor, the noise factors and the
Jacobians, so the covariance stays positive semi-definite by construction even when a
covariance update in full form would lose it to rounding. The result of :func:`sqrt_filter`
has the same type and meaning as :func:`jaxest.core.ekf.filter`'s (full covariances, formed
once at the end), so the two can be swapped.

A measurement noise that enters through a Jacobian V (``additive_measurement_noise=False``)
may make ``V R V^T`` singular at some states (a multiplicative noise at zero); its factor is
then taken by QR, which needs no positive definiteness. (A Cholesky factorisation of it
returned NaN there and spoiled every later step.)
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxest.core.ekf import gaussian_log_likelihood, masked_measurement, observed_mask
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
    SqrtGaussian,
    Steps,
)


def tria(M: Array) -> Array:
    """Lower-triangular ``L`` (p, p) with ``L L^T = M M^T`` for M (p, q), q >= p (via QR)."""
    _, r = jnp.linalg.qr(M.T, mode="reduced")
    return r.T


def chol_outer(L: Array) -> Array:
    """L L^T over the last two axes."""
    return L @ jnp.swapaxes(L, -1, -2)


def sqrt_predict(
    model: StateSpaceModel,
    params: PyTree,
    noise_chol: Noise,
    belief: SqrtGaussian,
    u: PyTree,
    t: Array,
    dt: Array,
) -> tuple[SqrtGaussian, Array, PyTree]:
    """Prediction with factors: ``chol_pred = tria([A chol, W chol_Q])``.

    ``noise_chol`` holds lower Cholesky factors of Q and R (see :func:`noise_cholesky`).
    Returns ``(SqrtGaussian, A, aux)``.
    """
    x, L = belief
    x_pred, A, W, aux = transition_and_jacobians(
        model, params, x, u, t, dt, noise_chol.Q.shape[-1]
    )
    LQ = noise_chol.Q if W is None else W @ noise_chol.Q
    return SqrtGaussian(x_pred, tria(jnp.concatenate([A @ L, LQ], axis=1))), A, aux


def sqrt_update(
    model: StateSpaceModel,
    params: PyTree,
    noise_chol: Noise,
    predicted: SqrtGaussian,
    z: Array,
    mask: Array,
    u: PyTree,
    t: Array,
) -> tuple[SqrtGaussian, Array, Array, Array, Array]:
    """Correction with factors, masks as in :func:`jaxest.core.ekf.update`.

    QR of the pre-array ``[[chol_R, Z chol_P], [0, chol_P]]`` gives ``[[chol_S, 0],
    [K chol_S, chol_post]]``. A step with nothing observed returns the prediction unchanged.
    Returns ``(posterior, innovation (m,), S (m, m), log_likelihood (), num_observed ())``.
    """
    x_pred, L = predicted
    n = x_pred.shape[-1]
    z_hat, Z, V = observation_and_jacobians(
        model, params, x_pred, u, t, noise_chol.R.shape[-1]
    )
    observed = observed_mask(z, mask)
    if V is None:  # additive noise: R is positive definite, its factor a Cholesky one
        e, Z, Rk = masked_measurement(z, z_hat, Z, chol_outer(noise_chol.R), observed)
        LR = jnp.linalg.cholesky(Rk)
    else:  # V R V^T may be singular where V is (e.g. a multiplicative noise at 0): by QR
        LV = V @ noise_chol.R
        e, Z, _ = masked_measurement(z, z_hat, Z, chol_outer(LV), observed)
        LR = tria(jnp.concatenate([jnp.where(observed[:, None], LV, 0.0),
                                   jnp.diag(jnp.where(observed, 0.0, 1.0))], axis=1))
    m = e.shape[-1]

    pre = jnp.block([[LR, Z @ L], [jnp.zeros((n, m), L.dtype), L]])
    post = tria(pre)
    LS, KLS, L_post = post[:m, :m], post[m:, :m], post[m:, m:]
    x_post = x_pred + KLS @ jax.scipy.linalg.solve_triangular(LS, e, lower=True)

    num_observed = jnp.sum(observed)
    any_obs = num_observed > 0
    posterior = SqrtGaussian(
        jnp.where(any_obs, x_post, x_pred), jnp.where(any_obs, L_post, L)
    )
    ll = gaussian_log_likelihood(e, LS, num_observed)
    return posterior, e, chol_outer(LS), ll, num_observed


def noise_cholesky(noise: Noise) -> Noise:
    """Lower Cholesky factors of Q and R."""
    return Noise(jnp.linalg.cholesky(noise.Q), jnp.linalg.cholesky(noise.R))


def sqrt_filter(
    model: StateSpaceModel,
    params: PyTree,
    noise: Noise,
    init: Gaussian,
    steps: Steps,
) -> FilterResult:
    """Square-root EKF over a whole log; arguments and result as in
    :func:`jaxest.core.ekf.filter` (covariances are returned in full form)."""
    noise_chol = noise_cholesky(noise)
    init_sqrt = SqrtGaussian(init.mean, jnp.linalg.cholesky(init.cov))

    def to_full(b):
        return Gaussian(b.mean, chol_outer(b.chol))

    def from_full(g):
        return SqrtGaussian(g.mean, jnp.linalg.cholesky(g.cov))

    def step(belief, row):
        return filter_step(
            model, params, belief, row,
            lambda b, r: sqrt_predict(model, params, noise_chol, b, r.u, r.t - r.dt, r.dt),
            lambda p, r: sqrt_update(model, params, noise_chol, p, r.z, r.mask, r.u, r.t),
            to_full=to_full, from_full=from_full,
        )

    filtered, out = run_steps(step, init_sqrt, steps)
    return stack_result(to_full(filtered), out._replace(predicted=to_full(out.predicted)))
