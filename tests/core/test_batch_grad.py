"""Batching with jit(vmap) and gradients of the log-likelihood."""

import jax
import jax.numpy as jnp
import numpy as np

from jaxest import examples as ex
from jaxest.core import Gaussian, Noise, ThetaConfig, batch_filter, filter, sqrt_filter


def body_batch(B=4, T=150):
    keys = jax.random.split(jax.random.PRNGKey(0), B)
    sims = [ex.simulate_body(k, T=T, every=5) for k in keys]
    steps = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *[s[0] for s in sims])
    truth = jnp.stack([s[1] for s in sims])
    noise = sims[0][2]
    x0 = ex.body_equilibrium()
    P0 = jnp.diag(jnp.array([1e-4, 1e-6, 1e-6, 1e-2, 1e-2, 1e-2]))
    init = Gaussian(jnp.broadcast_to(x0, (B, 6)), jnp.broadcast_to(P0, (B, 6, 6)))
    return steps, truth, noise, init


def test_jit_vmap_equals_python_loop():
    steps, _, noise, init = body_batch()
    model = ex.body_model(ThetaConfig(theta=1.0))
    batched = jax.jit(batch_filter)(model, ex.BODY_PARAMS, noise, init, steps)
    for i in range(steps.z.shape[0]):
        one = jax.tree_util.tree_map(lambda a: a[i], (init, steps))
        single = filter(model, ex.BODY_PARAMS, noise, *one)
        np.testing.assert_allclose(batched.filtered.mean[i], single.filtered.mean,
                                   rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(batched.filtered.cov[i], single.filtered.cov,
                                   rtol=1e-10, atol=1e-16)
        np.testing.assert_allclose(batched.total_log_likelihood[i],
                                   single.total_log_likelihood, rtol=1e-10)


def _loglik_fn(model, run, steps, init):
    def total(log_q, log_r):
        noise = Noise(jnp.diag(jnp.exp(log_q)), jnp.diag(jnp.exp(log_r)))
        res = jax.vmap(run, in_axes=(None, None, None, 0, 0))(
            model, ex.BODY_PARAMS, noise, init, steps)
        return jnp.sum(res.total_log_likelihood)

    return total


def test_grad_of_loglik_wrt_log_diag_noise_matches_finite_differences():
    steps, _, noise, init = body_batch(B=2, T=100)
    model = ex.body_model(ThetaConfig(theta=1.0, tol=1e-12))
    log_q = jnp.log(jnp.diag(noise.Q)) + 0.5
    log_r = jnp.log(jnp.diag(noise.R)) - 0.3
    for run in (filter, sqrt_filter):
        total = jax.jit(_loglik_fn(model, run, steps, init))
        gq, gr = jax.jit(jax.grad(total, argnums=(0, 1)))(log_q, log_r)
        eps = 1e-5
        for i in (0, 3, 5):
            d = jnp.zeros(6).at[i].set(eps)
            fd = (total(log_q + d, log_r) - total(log_q - d, log_r)) / (2 * eps)
            np.testing.assert_allclose(gq[i], fd, rtol=1e-5, atol=1e-6)
        for i in (0, 2):
            d = jnp.zeros(4).at[i].set(eps)
            fd = (total(log_q, log_r + d) - total(log_q, log_r - d)) / (2 * eps)
            np.testing.assert_allclose(gr[i], fd, rtol=1e-5, atol=1e-6)


def test_grad_wrt_model_params_through_implicit_step():
    """d loglik / d stiffness through the Newton solve (implicit-function theorem)."""
    steps, _, noise, init = body_batch(B=1, T=80)
    model = ex.body_model(ThetaConfig(theta=1.0, tol=1e-13, max_iter=40))
    one = jax.tree_util.tree_map(lambda a: a[0], (init, steps))

    def total(log_k):
        p = ex.BODY_PARAMS._replace(stiffness=jnp.exp(log_k))
        return filter(model, p, noise, *one).total_log_likelihood

    lk = jnp.log(ex.BODY_PARAMS.stiffness)
    g = jax.jit(jax.grad(total))(lk)
    eps = 1e-5
    fd = (jax.jit(total)(lk + eps) - jax.jit(total)(lk - eps)) / (2 * eps)
    np.testing.assert_allclose(g, fd, rtol=1e-4)
