"""The likelihood objective: gradient against finite differences, and a small fit."""

import jax
import jax.numpy as jnp
import numpy as np
import optax

from jaxest import examples as ex
from jaxest.core import Gaussian
from tuning import DiagonalNoise, diagonal_from_noise, negative_log_likelihood


def test_diagonal_round_trip():
    q = DiagonalNoise(jnp.log(jnp.array([1.0, 2.0])), jnp.log(jnp.array([3.0])))
    np.testing.assert_allclose(diagonal_from_noise(q.noise()).log_q, q.log_q)


def test_likelihood_fit_recovers_scaled_noise_on_linear_system():
    """Diagonal Q, R scaled away from the truth by 10x are pulled back by Adam."""
    key = jax.random.PRNGKey(0)
    params, noise, prior = ex.random_linear_system(key, n=2, m=2, p=1)
    noise = noise._replace(Q=jnp.diag(jnp.array([0.05, 0.02])), R=jnp.diag(jnp.array([0.3, 0.1])))
    sims = [ex.simulate_linear(k, params, noise, prior, 400)
            for k in jax.random.split(jax.random.PRNGKey(1), 16)]
    steps = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *[s[0] for s in sims])
    init = Gaussian(jnp.broadcast_to(prior.mean, (16, 2)), jnp.broadcast_to(prior.cov, (16, 2, 2)))

    true = diagonal_from_noise(noise)
    theta = DiagonalNoise(true.log_q + jnp.log(10.0), true.log_r - jnp.log(10.0))
    loss = jax.jit(lambda th: negative_log_likelihood(th, ex.LINEAR_MODEL, params, init, steps))
    grad = jax.jit(jax.grad(lambda th: negative_log_likelihood(th, ex.LINEAR_MODEL, params,
                                                               init, steps)))
    g = grad(theta)
    eps = 1e-5
    d = DiagonalNoise(jnp.array([eps, 0.0]), jnp.zeros(2))
    fd = (loss(jax.tree_util.tree_map(jnp.add, theta, d))
          - loss(jax.tree_util.tree_map(jnp.subtract, theta, d))) / (2 * eps)
    np.testing.assert_allclose(g.log_q[0], fd, rtol=1e-5)

    opt = optax.adam(0.1)
    state = opt.init(theta)
    for _ in range(150):
        updates, state = opt.update(grad(theta), state)
        theta = optax.apply_updates(theta, updates)
    # within a factor 1.6 of the truth (the data set is finite)
    assert np.all(np.abs(np.asarray(theta.log_q - true.log_q)) < np.log(1.6))
    assert np.all(np.abs(np.asarray(theta.log_r - true.log_r)) < np.log(1.6))
    assert loss(theta) < loss(DiagonalNoise(true.log_q + jnp.log(10.0), true.log_r - jnp.log(10.0)))
