"""NIS / NEES consistency on a linear system, trace(P), and the Kalman observability rank."""

import jax
import jax.numpy as jnp
import numpy as np
from scipy import stats

from jaxest import examples as ex
from jaxest.core import (
    filter,
    nees,
    nis,
    observability_matrix,
    observability_rank,
    rts_smoother,
    trace_cov,
)


def test_nees_and_nis_are_chi_square_on_a_consistent_filter():
    params, noise, prior = ex.random_linear_system(jax.random.PRNGKey(21), n=4, m=3, p=1)
    B, T = 40, 200
    sims = [ex.simulate_linear(k, params, noise, prior, T) for k in
            jax.random.split(jax.random.PRNGKey(22), B)]
    steps = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *[s[0] for s in sims])
    truth = jnp.stack([s[1] for s in sims])
    res = jax.jit(jax.vmap(filter, in_axes=(None, None, None, None, 0)))(
        ex.LINEAR_MODEL, params, noise, prior, steps)
    e = jax.vmap(nees)(res.filtered, truth)
    q, dof = jax.vmap(nis)(res)
    # averages over B*T draws: mean n (resp. m) within a 99.9% interval of the chi-square mean
    N = B * T
    for value, k in ((float(jnp.mean(e)), 4), (float(jnp.mean(q)), 3)):
        lo, hi = stats.chi2.ppf([0.0005, 0.9995], N * k) / N
        assert lo < value < hi, (value, k, lo, hi)
    assert int(dof.min()) == 3
    # smoothing never increases the uncertainty
    sm = jax.vmap(rts_smoother)(res)
    assert bool(jnp.all(trace_cov(sm.smoothed) <= trace_cov(res.filtered) + 1e-12))


def test_trace_cov():
    P = jnp.stack([jnp.diag(jnp.array([1.0, 2.0])), jnp.diag(jnp.array([3.0, 4.0]))])
    from jaxest.core import Gaussian

    np.testing.assert_allclose(trace_cov(Gaussian(jnp.zeros((2, 2)), P)), [3.0, 7.0])


def test_observability_rank_kalman_criterion():
    dt = 0.01
    A = jnp.array([[1.0, dt], [0.0, 1.0]])  # double integrator
    assert int(observability_rank(A, jnp.array([[1.0, 0.0]]))) == 2  # position: observable
    assert int(observability_rank(A, jnp.array([[0.0, 1.0]]))) == 1  # velocity only: drift
    obs = observability_matrix(A, jnp.array([[1.0, 0.0]]))
    np.testing.assert_allclose(obs, [[1.0, 0.0], [1.0, dt]])
    # poorly scaled states do not fool the rank
    S = jnp.diag(jnp.array([1e-6, 1e6]))
    assert int(observability_rank(jnp.linalg.inv(S) @ A @ S, jnp.array([[1.0, 0.0]]) @ S)) == 2
