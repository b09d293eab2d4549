"""The one scan driver (jaxest.core.scan): every variant runs the same step sequence, and
rematerialising the scan in chunks changes neither the result nor its gradient."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxest.core import filter, sqrt_filter
from jaxest.core.scan import StepRecord, run_steps
from jaxest.core.ekf import step
from tests.core.test_lanes import MODEL, NOISE, batch


def _one_log():
    steps, init, params = batch(B=1, T=40)
    take = lambda tree: jax.tree_util.tree_map(lambda a: a[0], tree)  # noqa: E731
    return take(steps), take(init), take(params)


@pytest.mark.parametrize("chunk", [7, 10, 40])
def test_remat_chunks_give_the_same_filter_and_gradient(chunk):
    steps, init, params = _one_log()
    run = jax.jit(filter, static_argnums=0, static_argnames="remat_chunk")
    ref, got = run(MODEL, params, NOISE, init, steps), run(MODEL, params, NOISE, init, steps,
                                                          remat_chunk=chunk)
    assert bool(jnp.any(ref.reset))  # the reset hook fired, so it is in both
    for a, b in zip(jax.tree_util.tree_leaves(ref), jax.tree_util.tree_leaves(got)):
        np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-13, atol=1e-15)

    def loglik(log_q, c):
        noise = NOISE._replace(Q=jnp.diag(jnp.exp(log_q)))
        return jnp.sum(filter(MODEL, params, noise, init, steps, remat_chunk=c).log_likelihood)

    q0 = jnp.log(jnp.diagonal(NOISE.Q))
    g_ref = jax.grad(loglik)(q0, None)
    g_got = jax.jit(jax.grad(loglik), static_argnums=1)(q0, chunk)
    np.testing.assert_allclose(np.asarray(g_got), np.asarray(g_ref), rtol=1e-10)
    assert float(jnp.max(jnp.abs(g_ref))) > 0.0


def test_keep_sees_the_prior_row_posterior_and_extra_of_each_step():
    steps, init, params = _one_log()
    extra = jnp.arange(40.0)
    ref = filter(MODEL, params, NOISE, init, steps)

    def keep(r: StepRecord):
        return r.prior.mean, r.row.z, r.posterior.mean, r.out.log_likelihood, r.extra

    prior, z, post, ll, ex = run_steps(lambda b, row: step(MODEL, params, NOISE, b, row), init,
                                       steps, keep=keep, extra=extra)
    np.testing.assert_array_equal(np.asarray(post), np.asarray(ref.filtered.mean))
    np.testing.assert_array_equal(np.asarray(ll), np.asarray(ref.log_likelihood))
    np.testing.assert_array_equal(np.asarray(prior[0]), np.asarray(init.mean))
    np.testing.assert_array_equal(np.asarray(prior[1:]), np.asarray(ref.filtered.mean[:-1]))
    # the row before the model's prepare_update, which changes z[1]
    np.testing.assert_array_equal(np.asarray(z), np.asarray(steps.z))
    np.testing.assert_array_equal(np.asarray(ex), np.asarray(extra))


def test_the_square_root_step_runs_the_same_hooks():
    """The hooks (reset, prepare_update) live in filter_step only, so the square-root filter
    resets on the same steps and agrees with the EKF."""
    steps, init, params = _one_log()
    ref = filter(MODEL, params, NOISE, init, steps)
    got = sqrt_filter(MODEL, params, NOISE, init, steps)
    np.testing.assert_array_equal(np.asarray(got.reset), np.asarray(ref.reset))
    np.testing.assert_allclose(np.asarray(got.filtered.mean), np.asarray(ref.filtered.mean),
                               rtol=1e-9, atol=1e-11)
    np.testing.assert_allclose(np.asarray(got.log_likelihood), np.asarray(ref.log_likelihood),
                               rtol=1e-9, atol=1e-11)
