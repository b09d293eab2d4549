"""The lane-layout batch filter equals jax.vmap(filter), hooks, masks and gradients included."""

import jax
import jax.numpy as jnp
import numpy as np

from jaxest.core import Gaussian, Noise, StateSpaceModel, filter, make_steps
from jaxest.core.lanes import lane_filter


def f_general(p, x, u, t, dt, w):
    a, b = p
    return jnp.stack([
        x[0] + dt * x[1] * (1.0 + w[0]),
        x[1] + dt * (-a * jnp.sin(x[0]) - b * x[1] ** 3 + u[0]) + jnp.tanh(x[2]) * w[1],
        0.9 * x[2] + 0.1 * jnp.cos(x[0] * x[1]) + w[0] * w[1] + 0.3 * w[1],
    ])


def h_general(p, x, u, t, v):
    return jnp.stack([jnp.sin(x[0]) * jnp.exp(v[0]), x[1] * x[2] + v[1] * (1 + x[0] ** 2)])


def prep(p, x_prev, x_pred, row):  # a measurement built from the last estimate
    return row._replace(z=row.z.at[1].add(0.1 * x_prev[2] - 0.05 * x_pred[0]))


def reset(p, belief, row):  # restart at step 17 of every log
    flag = jnp.abs(row.t - 0.18) < 1e-9
    return Gaussian(jnp.zeros(3), 0.5 * jnp.eye(3)), flag


MODEL = StateSpaceModel(f_general, h_general, False, False, prepare_update=prep, reset=reset)
NOISE = Noise(jnp.diag(jnp.array([1e-3, 2e-3])), jnp.array([[1e-2, 2e-3], [2e-3, 3e-2]]))


def batch(B=5, T=40, seed=0):
    rng = np.random.default_rng(seed)
    z = rng.normal(size=(B, T, 2))
    z[rng.random((B, T, 2)) < 0.3] = np.nan  # random per-component missing samples
    mask = rng.random((B, T, 2)) < 0.8
    u = rng.normal(size=(B, T, 1))
    steps = jax.vmap(lambda z_, m_, u_: make_steps(z_, mask=m_, u=u_, dt=0.01))(
        jnp.asarray(z), jnp.asarray(mask), jnp.asarray(u))
    init = Gaussian(jnp.asarray(rng.normal(size=(B, 3))),
                    jnp.broadcast_to(0.3 * jnp.eye(3), (B, 3, 3)))
    params = (jnp.asarray(9.81 + rng.normal(size=B)), jnp.asarray(0.3 + 0.1 * rng.random(B)))
    return steps, init, params


def test_lane_filter_equals_vmap_filter_with_hooks_masks_and_padding():
    steps, init, params = batch()
    ref = jax.jit(jax.vmap(filter, in_axes=(None, 0, None, 0, 0)), static_argnums=0)(
        MODEL, params, NOISE, init, steps)
    for width in (2, 5):  # 3 blocks with one padded log, and one block
        got = jax.jit(lane_filter, static_argnums=0, static_argnames=("params_batched", "width"))(
            MODEL, params, NOISE, init, steps, params_batched=True, width=width)
        assert bool(jnp.any(got.reset))
        for a, b in zip(jax.tree_util.tree_leaves(ref), jax.tree_util.tree_leaves(got)):
            assert a.shape == b.shape
            np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-12, atol=1e-14)


def test_lane_filter_gradient_equals_vmap_gradient():
    steps, init, params = batch(B=3, T=25, seed=1)
    shared = (jnp.asarray(9.81), jnp.asarray(0.3))

    def loss(run, log_q):
        noise = NOISE._replace(Q=jnp.diag(jnp.exp(log_q)))
        return jnp.sum(run(noise).total_log_likelihood)

    vm = lambda n: jax.vmap(filter, in_axes=(None, None, None, 0, 0))(MODEL, shared, n, init, steps)  # noqa: E731
    ln = lambda n: lane_filter(MODEL, shared, n, init, steps, width=2)  # noqa: E731
    lq = jnp.log(jnp.array([1e-3, 2e-3]))
    g_ref = jax.jit(jax.grad(lambda q: loss(vm, q)))(lq)
    g_lane = jax.jit(jax.grad(lambda q: loss(ln, q)))(lq)
    np.testing.assert_allclose(np.asarray(g_lane), np.asarray(g_ref), rtol=1e-10)
