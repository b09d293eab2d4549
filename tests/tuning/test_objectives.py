"""The likelihood objective: the filter's own likelihood, its gradient against finite
differences, and the score mask."""

import jax
import jax.numpy as jnp
import numpy as np

from jaxest import examples as ex
from jaxest.core import Gaussian, Noise, ekf
from tuning import Problem, make_batch, nll_objective, parameterization


def test_likelihood_is_the_filters_and_its_gradient_matches_finite_differences():
    """nll_objective over a batch of four logs equals the filter's own log-likelihood per
    observed component, and jax.grad of it equals central differences in every entry."""
    key = jax.random.PRNGKey(0)
    params, noise, prior = ex.random_linear_system(key, n=2, m=2, p=1)
    noise = noise._replace(Q=jnp.diag(jnp.array([0.05, 0.02])), R=jnp.diag(jnp.array([0.3, 0.1])))
    logs = [ex.simulate_linear(k, params, noise, prior, 200)[0]
            for k in jax.random.split(jax.random.PRNGKey(1), 4)]
    start = Noise(noise.Q * 10.0, noise.R / 10.0)  # away from the truth: a non-zero gradient
    param = parameterization(start)
    obj = jax.jit(nll_objective(Problem(ex.LINEAR_MODEL, param)))
    batch = make_batch(logs, params, init=prior)
    theta = param.init()
    runs = [ekf.filter(ex.LINEAR_MODEL, params, start, prior, s) for s in logs]
    want = -sum(float(jnp.sum(r.log_likelihood)) for r in runs) / sum(
        float(jnp.sum(r.num_observed)) for r in runs)
    np.testing.assert_allclose(obj(theta, batch), want, rtol=1e-12)

    grad = jax.grad(obj)(theta, batch)
    leaves, tree = jax.tree_util.tree_flatten(theta)
    g_leaves = jax.tree_util.tree_leaves(grad)
    eps, checked = 1e-5, 0
    for k, leaf in enumerate(leaves):
        for i in range(leaf.size):
            def at(sign):
                moved = [lf.ravel().at[i].add(sign * eps).reshape(lf.shape) if j == k else lf
                         for j, lf in enumerate(leaves)]
                return obj(jax.tree_util.tree_unflatten(tree, moved), batch)

            fd = (at(1.0) - at(-1.0)) / (2 * eps)
            np.testing.assert_allclose(g_leaves[k].ravel()[i], fd, rtol=1e-5, atol=1e-9)
            checked += 1
    assert checked == 4 and max(abs(float(g.max())) for g in g_leaves) > 1e-3


def test_a_batch_of_one_log_gives_the_batched_objective_and_gradient():
    """A batch of one log is filtered without vmap (half the tracing): the same likelihood
    and gradient as that log batched twice (the objective is per observed component)."""
    params, noise, prior = ex.random_linear_system(jax.random.PRNGKey(5), n=2, m=2, p=1)
    noise = noise._replace(Q=jnp.diag(jnp.diag(noise.Q)), R=jnp.diag(jnp.diag(noise.R)))
    log = ex.simulate_linear(jax.random.PRNGKey(6), params, noise, prior, 150)[0]
    param = parameterization(Noise(noise.Q * 3.0, noise.R / 2.0))
    obj = jax.jit(jax.value_and_grad(nll_objective(Problem(ex.LINEAR_MODEL, param))))
    one = obj(param.init(), make_batch([log], params, init=prior))
    two = obj(param.init(), make_batch([log, log], params, init=prior))
    for a, b in zip(jax.tree_util.tree_leaves(one), jax.tree_util.tree_leaves(two)):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-15)
    assert max(float(jnp.max(jnp.abs(g))) for g in jax.tree_util.tree_leaves(one[1])) > 1e-3


def test_score_mask_scores_only_its_steps_while_the_filter_uses_every_step():
    """A held sensor: each sample is re-used at the next two steps. With the score mask of the
    new-sample steps, the likelihood is the sum of those steps' log-densities from the same
    filter run over the number of their components; an all-True mask changes nothing."""
    params, noise, prior = ex.random_linear_system(jax.random.PRNGKey(3), n=2, m=2, p=1)
    noise = noise._replace(Q=jnp.diag(jnp.diag(noise.Q)), R=jnp.diag(jnp.diag(noise.R)))
    steps = [ex.simulate_linear(k, params, noise, prior, 90)[0]
             for k in jax.random.split(jax.random.PRNGKey(4), 2)]
    held = [s._replace(z=jnp.repeat(s.z[::3], 3, axis=0)) for s in steps]  # new every 3rd
    new = np.zeros(90, bool)
    new[::3] = True
    param = parameterization(noise)
    obj = jax.jit(nll_objective(Problem(ex.LINEAR_MODEL, param)))
    plain = make_batch(held, params, init=prior)
    scored = make_batch(held, params, init=prior, score_mask=[new, new])
    every = make_batch(held, params, init=prior, score_mask=[np.ones(90, bool)] * 2)
    np.testing.assert_allclose(obj(param.init(), every), obj(param.init(), plain), rtol=1e-12)
    runs = [ekf.filter(ex.LINEAR_MODEL, params, noise, prior, s) for s in held]
    want = -sum(float(jnp.sum(r.log_likelihood[new])) for r in runs) / (2 * 30 * 2)
    np.testing.assert_allclose(obj(param.init(), scored), want, rtol=1e-10)
    assert abs(want - float(obj(param.init(), plain))) > 1e-3


def test_estimate_aware_likelihood_of_an_integrated_increment_sensor_is_exact():
    """A random walk x_k = x_{k-1} + w, w ~ N(0, q), observed only through a sensor of its
    increments d_k = x_k - x_{k-1} + v, v ~ N(0, r), turned into a position measurement from
    the previous estimate, z_k = x_est_{k-1} + d_k (what z_full does with the accelerometer).
    Its innovation is d_k itself, N(0, q + r) whatever P is: the estimate-aware likelihood is
    exactly that, while the filter's S = P_pred + r is not; for a model without the hook the
    estimate-aware likelihood is the plain one."""
    from jaxest.core import StateSpaceModel, make_steps
    from jaxest.core.types import Noise

    q, r, T = 0.04, 0.01, 200
    rng = np.random.default_rng(0)
    x = np.cumsum(np.sqrt(q) * rng.normal(size=T + 1))
    d = np.diff(x) + np.sqrt(r) * rng.normal(size=T)

    def prepare(p, x_prev, x_pred, row):
        return row._replace(z=x_prev + row.u)

    model = StateSpaceModel(lambda p, x, u, t, dt: x, lambda p, x, u, t: x,
                            prepare_update=prepare)
    steps = make_steps(jnp.zeros((T, 1)), u=jnp.asarray(d)[:, None], dt=1.0)
    noise = Noise(jnp.array([[q]]), jnp.array([[r]]))
    param = parameterization(noise)
    prior = Gaussian(jnp.zeros(1), jnp.eye(1))
    batch = make_batch([steps], None, init=prior)
    aware = nll_objective(Problem(model, param), estimate_aware=True)
    want = 0.5 * np.mean(d**2 / (q + r) + np.log(2 * np.pi * (q + r)))
    np.testing.assert_allclose(aware(param.init(), batch), want, rtol=1e-12)
    plain = nll_objective(Problem(model, param))
    assert abs(float(plain(param.init(), batch)) - want) > 0.01  # S = P_pred + r is wrong
    # without prepare_update (a linear system): the same number as the plain likelihood
    params, noise2, prior2 = ex.random_linear_system(jax.random.PRNGKey(5), n=2, m=2, p=1)
    noise2 = noise2._replace(Q=jnp.diag(jnp.diag(noise2.Q)), R=jnp.diag(jnp.diag(noise2.R)))
    st = ex.simulate_linear(jax.random.PRNGKey(6), params, noise2, prior2, 100)[0]
    p2 = parameterization(noise2)
    b2 = make_batch([st], params, init=prior2)
    np.testing.assert_allclose(
        nll_objective(Problem(ex.LINEAR_MODEL, p2), estimate_aware=True)(p2.init(), b2),
        nll_objective(Problem(ex.LINEAR_MODEL, p2))(p2.init(), b2), rtol=1e-10)
