"""Autodiff linearisation against finite differences, and masking semantics."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxest import examples as ex
from jaxest.core import (
    Gaussian,
    Noise,
    StateSpaceModel,
    ThetaConfig,
    filter,
    linearize,
    make_steps,
    predict,
    sample_and_hold,
    stack_steps,
    update,
)
from jaxest.core.data import (StepRows, map_rows_host, map_rows_lazy, stack_steps_host,
                              steps_length, window_steps_host)


def central_jacobian(fun, x, eps=1e-6):
    x = np.asarray(x, dtype=float)
    cols = []
    for i in range(x.size):
        d = np.zeros_like(x)
        d[i] = eps
        cols.append((np.asarray(fun(x + d)) - np.asarray(fun(x - d))) / (2 * eps))
    return np.stack(cols, axis=-1)


# A nonlinear model with non-additive noise in both equations (W, V are not identities).
def f_general(p, x, u, t, dt, w):
    a, b = p
    return jnp.stack(
        [
            x[0] + dt * x[1] * (1.0 + w[0]),
            x[1] + dt * (-a * jnp.sin(x[0]) - b * x[1] ** 3 + u[0]) + jnp.tanh(x[2]) * w[1],
            0.9 * x[2] + 0.1 * jnp.cos(x[0] * x[1]) + w[0] * w[1] + 0.3 * w[1],
        ]
    )


def h_general(p, x, u, t, v):
    return jnp.stack([jnp.sin(x[0]) * jnp.exp(v[0]), x[1] * x[2] + v[1] * (1 + x[0] ** 2)])


GENERAL = StateSpaceModel(f_general, h_general, False, False)
P_GEN = (jnp.asarray(9.81), jnp.asarray(0.3))


def test_linearize_matches_finite_differences_general_noise():
    rng = np.random.default_rng(0)
    for _ in range(5):
        x = rng.normal(size=3)
        u = jnp.asarray(rng.normal(size=1))
        lin = linearize(GENERAL, P_GEN, jnp.asarray(x), u, 0.0, 0.01, nw=2, nv=2)
        w0, v0 = np.zeros(2), np.zeros(2)
        A = central_jacobian(lambda x_: f_general(P_GEN, x_, u, 0.0, 0.01, w0), x)
        W = central_jacobian(lambda w_: f_general(P_GEN, x, u, 0.0, 0.01, w_), w0)
        Z = central_jacobian(lambda x_: h_general(P_GEN, x_, u, 0.0, v0), x)
        V = central_jacobian(lambda v_: h_general(P_GEN, x, u, 0.0, v_), v0)
        for got, want in ((lin.A, A), (lin.W, W), (lin.Z, Z), (lin.V, V)):
            np.testing.assert_allclose(got, want, rtol=1e-7, atol=1e-8)


def test_general_noise_prediction_uses_W_Q_W():
    x = jnp.array([0.3, -0.2, 0.5])
    P = jnp.diag(jnp.array([0.1, 0.2, 0.3]))
    Q = jnp.array([[0.04, 0.01], [0.01, 0.09]])
    noise = Noise(Q, jnp.eye(2) * 0.01)
    u = jnp.array([0.1])
    pred, A, _ = predict(GENERAL, P_GEN, noise, Gaussian(x, P), u, 0.0, 0.01)
    lin = linearize(GENERAL, P_GEN, x, u, 0.0, 0.01, nw=2, nv=2)
    want = lin.A @ P @ lin.A.T + lin.W @ Q @ lin.W.T
    np.testing.assert_allclose(pred.cov, want, rtol=1e-14, atol=1e-16)
    np.testing.assert_allclose(pred.mean, f_general(P_GEN, x, u, 0.0, 0.01, jnp.zeros(2)))


@pytest.mark.parametrize("linearization", ["implicit", "unrolled", "explicit"])
def test_body_transition_jacobian_matches_finite_differences(linearization):
    """The EKF's A for the implicit (theta = 1, Newton) body step is the derivative of the
    step actually taken (implicit/unrolled) or, for 'explicit', I + dt df/dx (eq. 3.21)."""
    cfg = ThetaConfig(theta=1.0, solver="newton", tol=1e-13, max_iter=40,
                      linearization=linearization)
    model = ex.body_model(cfg)
    p = ex.BODY_PARAMS
    x = ex.body_equilibrium() + jnp.array([0.01, -0.0005, 0.0, 0.05, -0.02, 0.03])
    u = jnp.array([20.0, -10.0])
    dt = 0.002
    lin = linearize(model, p, x, u, 0.0, dt)
    if linearization == "explicit":
        J = central_jacobian(lambda x_: ex.body_dynamics(p, x_, u, 0.0), np.asarray(x))
        want = np.eye(6) + dt * J
    else:
        want = central_jacobian(lambda x_: model.transition(p, x_, u, 0.0, dt), np.asarray(x))
    np.testing.assert_allclose(lin.A, want, rtol=1e-5, atol=1e-6)


def test_masked_step_is_exactly_a_prediction():
    params, noise, prior = ex.random_linear_system(jax.random.PRNGKey(0), n=4, m=3, p=2)
    u = jnp.array([0.3, -1.0])
    pred, _, _ = jax.jit(predict, static_argnums=0)(
        ex.LINEAR_MODEL, params, noise, prior, u, 0.0, 0.002
    )
    z = jnp.array([jnp.nan, 1.0, 2.0])  # masked entries may hold anything
    post, e, S, ll, nobs = jax.jit(update, static_argnums=0)(
        ex.LINEAR_MODEL, params, noise, pred, z, jnp.zeros(3, bool), u, 0.002
    )
    assert np.array_equal(np.asarray(post.mean), np.asarray(pred.mean))
    assert np.array_equal(np.asarray(post.cov), np.asarray(pred.cov))
    assert float(ll) == 0.0 and int(nobs) == 0
    assert np.all(np.asarray(e) == 0.0)


def test_fully_masked_log_is_a_pure_prediction_run():
    params, noise, prior = ex.random_linear_system(jax.random.PRNGKey(1), n=4, m=3, p=2)
    steps, _ = ex.simulate_linear(jax.random.PRNGKey(2), params, noise, prior, T=50)
    res = jax.jit(filter)(ex.LINEAR_MODEL, params, noise, prior,
                          steps._replace(mask=jnp.zeros_like(steps.mask)))
    x, P = np.asarray(prior.mean), np.asarray(prior.cov)
    F, B = np.asarray(params.F), np.asarray(params.B)
    for k in range(50):
        x = F @ x + B @ np.asarray(steps.u[k])
        P = F @ P @ F.T + np.asarray(noise.Q)
    np.testing.assert_allclose(res.filtered.mean[-1], x, rtol=1e-12)
    np.testing.assert_allclose(res.filtered.cov[-1], P, rtol=1e-12)
    assert np.array_equal(np.asarray(res.filtered.mean), np.asarray(res.predicted.mean))
    assert float(res.total_log_likelihood) == 0.0


def test_nonfinite_samples_are_skipped():
    params, noise, prior = ex.random_linear_system(jax.random.PRNGKey(5), n=4, m=3, p=2)
    steps, _ = ex.simulate_linear(jax.random.PRNGKey(6), params, noise, prior, T=40)
    z = np.asarray(steps.z).copy()
    z[5, 1] = np.nan
    z[9, :] = np.inf
    mask = np.ones(z.shape, bool)
    mask[5, 1] = False
    mask[9, :] = False
    a = filter(ex.LINEAR_MODEL, params, noise, prior, steps._replace(z=jnp.asarray(z)))
    b = filter(ex.LINEAR_MODEL, params, noise, prior,
               steps._replace(mask=jnp.asarray(mask)))
    np.testing.assert_array_equal(a.filtered.mean, b.filtered.mean)
    assert int(a.num_observed[5]) == 2 and int(a.num_observed[9]) == 0
    assert np.all(np.isfinite(np.asarray(a.filtered.mean)))


def test_sample_and_hold_repeats_last_sample():
    z = jnp.array([[1.0, 10.0], [2.0, 20.0], [3.0, 30.0], [4.0, 40.0]])
    mask = jnp.array([[False, True], [True, False], [False, False], [True, True]])
    held = sample_and_hold(make_steps(z, mask=mask))
    np.testing.assert_array_equal(held.mask, [[False, True], [True, True], [True, True],
                                              [True, True]])
    np.testing.assert_array_equal(held.z[1:], [[2.0, 10.0], [2.0, 10.0], [4.0, 40.0]])


def test_stack_steps_padding_changes_nothing():
    params, noise, prior = ex.random_linear_system(jax.random.PRNGKey(7), n=4, m=3, p=2)
    logs = [ex.simulate_linear(jax.random.PRNGKey(10 + i), params, noise, prior, T=T)[0]
            for i, T in enumerate((30, 45, 20))]
    batch, lengths = stack_steps(logs, length=50)
    assert batch.z.shape == (3, 50, 3)
    for i, s in enumerate(logs):  # each log, then its last row repeated with no measurement
        T = s.z.shape[0]
        for got, want in zip(jax.tree_util.tree_leaves(batch), jax.tree_util.tree_leaves(s)):
            np.testing.assert_array_equal(got[i, :T], want)
            np.testing.assert_array_equal(got[i, T:], np.broadcast_to(want[-1], got[i, T:].shape)
                                          if got.dtype != bool else np.zeros_like(got[i, T:]))
    res = jax.vmap(filter, in_axes=(None, None, None, None, 0))(
        ex.LINEAR_MODEL, params, noise, prior, batch)
    for i, s in enumerate(logs):
        single = filter(ex.LINEAR_MODEL, params, noise, prior, s)
        T = int(lengths[i])
        np.testing.assert_allclose(res.filtered.mean[i, :T], single.filtered.mean, rtol=1e-12)
        np.testing.assert_allclose(res.total_log_likelihood[i], single.total_log_likelihood,
                                   rtol=1e-12)


def test_windows_of_a_batch_are_its_chunks():
    """``window_steps_host`` (one time chunk of a padded batch, as the pipeline builds its
    chunks) gives the chunks of ``stack_steps_host``'s padded batch, windows past a log's end
    included."""
    params, noise, prior = ex.random_linear_system(jax.random.PRNGKey(7), n=4, m=3, p=2)
    logs = [ex.simulate_linear(jax.random.PRNGKey(10 + i), params, noise, prior, T=T)[0]
            for i, T in enumerate((30, 45, 20))]
    whole, _ = stack_steps_host(logs, length=64)
    for start in range(0, 64, 16):
        window = window_steps_host(logs, start, 16)
        for got, want in zip(jax.tree_util.tree_leaves(window), jax.tree_util.tree_leaves(whole)):
            assert got.shape == want[:, start:start + 16].shape
            np.testing.assert_array_equal(got, want[:, start:start + 16])


def test_row_blocks_give_the_whole_result_and_share_constant_leaves():
    """``map_rows_host`` in blocks (the last one padded) equals one call on all rows; a leaf
    that is the same at every row is a stride-0 view of one row, one that changes in a later
    block only is not, and the program compiles once for every long input."""
    T = 1000
    rng = np.random.default_rng(0)
    x = rng.normal(size=(T, 3))
    x[:, 2] = 5.0  # the same at every row
    late = np.zeros(T)
    late[700] = 1.0  # changes in the third block only
    traced = []

    @jax.jit
    def program(rows):
        traced.append(rows[0].shape)
        a, b = rows
        return {"sin": jnp.sin(a[:, :2]), "const": a[:, 2:] * 2.0, "late": b, "empty": a[:, :0]}

    def rows(s, e):
        return x[s:e], late[s:e]

    whole = jax.device_get(program((x, late)))
    blocked = map_rows_host(program, rows, T, multiple=8, block=256)
    assert traced.count((256, 3)) == 1  # four blocks, one program
    for k in whole:
        assert blocked[k].shape == whole[k].shape
        np.testing.assert_array_equal(blocked[k], whole[k])
    assert blocked["const"].strides[0] == 0 and not blocked["const"].flags.writeable
    assert blocked["late"].strides[0] != 0 and blocked["sin"].strides[0] != 0
    short = map_rows_host(program, rows, 100, multiple=8, block=256)
    assert (104, 3) in traced  # a short input: one call, padded to a multiple of 8
    np.testing.assert_array_equal(short["sin"], whole["sin"][:100])


def test_rows_on_demand_are_the_blocks_rows_one_block_at_a_time():
    """``map_rows_lazy`` gives any window of ``map_rows_host``'s result, bit for bit (windows
    inside a block, across blocks, at the end), calling the program once per block when the
    windows move forward and holding nothing once the last row has been given (a window
    after it computes its block again); :class:`StepRows` windows of a batch equal the whole
    Steps'."""
    T = 1000
    x = np.random.default_rng(1).normal(size=(T, 3))
    calls = []

    @jax.jit
    def program(rows):
        return {"sin": jnp.sin(rows[:, :2]), "sum": rows.sum(axis=1)}

    def rows(s, e):
        calls.append((s, e))
        return x[s:e]

    whole = map_rows_host(program, rows, T, multiple=8, block=256)
    calls.clear()
    window = map_rows_lazy(program, rows, T, multiple=8, block=256)
    for s, e in ((0, 100), (100, 256), (250, 600), (600, 1000), (999, 1000)):
        got = window(s, e)
        for k in whole:
            np.testing.assert_array_equal(got[k], whole[k][s:e])
    # each block once, and the last one again after the end released it
    assert calls == [(0, 256), (256, 512), (512, 768), (768, 1000), (768, 1000)]
    with pytest.raises(ValueError, match="rows 5 .. 5 of 1000"):
        window(5, 5)

    params, noise, prior = ex.random_linear_system(jax.random.PRNGKey(7), n=4, m=3, p=2)
    logs = [ex.simulate_linear(jax.random.PRNGKey(10 + i), params, noise, prior, T=T)[0]
            for i, T in enumerate((30, 45))]
    lazy = [StepRows(steps_length(s), lambda a, b, s=s: jax.tree_util.tree_map(
        lambda v: np.asarray(v)[a:b], s)) for s in logs]
    for start in (0, 16, 32, 48):
        for got, want in zip(jax.tree_util.tree_leaves(window_steps_host(lazy, start, 16)),
                             jax.tree_util.tree_leaves(window_steps_host(logs, start, 16))):
            np.testing.assert_array_equal(got, want)


def test_prepare_update_builds_measurements_from_the_last_estimate():
    """A pseudo-measurement z_k = x_prev[0] + dt * x_prev[1] + noise-free increment (the
    pattern of the thesis's z_full) equals a hand-written loop that does the same."""
    params, noise, prior = ex.random_linear_system(jax.random.PRNGKey(8), n=4, m=3, p=2)
    steps, _ = ex.simulate_linear(jax.random.PRNGKey(9), params, noise, prior, T=30)

    def prep(p, x_prev, x_pred, row):
        return row._replace(z=row.z.at[0].set(x_prev[0] + 0.5 * x_pred[1]))

    model = StateSpaceModel(ex.LINEAR_MODEL.transition, ex.LINEAR_MODEL.observation,
                            prepare_update=prep)
    res = jax.jit(filter)(model, params, noise, prior, steps)
    belief = prior
    for k in range(30):
        row = jax.tree_util.tree_map(lambda a: a[k], steps)
        pred, _, _ = predict(ex.LINEAR_MODEL, params, noise, belief, row.u, row.t - row.dt,
                             row.dt)
        z = row.z.at[0].set(belief.mean[0] + 0.5 * pred.mean[1])
        belief = update(ex.LINEAR_MODEL, params, noise, pred, z, row.mask, row.u, row.t)[0]
        np.testing.assert_allclose(res.filtered.mean[k], belief.mean, rtol=1e-12, atol=1e-14)


def test_reset_hook_restarts_from_the_prior_and_cuts_the_smoother():
    params, noise, prior = ex.random_linear_system(jax.random.PRNGKey(13), n=4, m=3, p=2)
    steps, _ = ex.simulate_linear(jax.random.PRNGKey(14), params, noise, prior, T=40)

    def reset(p, belief, row):
        flag = row.t > 0.0795  # only on the last step (t_k = 0.002 (k + 1), t_40 = 0.08 s)
        return prior, flag

    model = StateSpaceModel(ex.LINEAR_MODEL.transition, ex.LINEAR_MODEL.observation, reset=reset)
    res = jax.jit(filter)(model, params, noise, prior, steps)
    assert np.asarray(res.reset).tolist() == [False] * 39 + [True]
    # the last step predicts from the prior, exactly
    pred, _, _ = predict(ex.LINEAR_MODEL, params, noise, prior, steps.u[-1],
                         steps.t[-1] - steps.dt[-1], steps.dt[-1])
    np.testing.assert_allclose(res.predicted.mean[-1], pred.mean, rtol=1e-14)
    from jaxest.core import rts_smoother

    sm = rts_smoother(res)  # the step before the reset keeps its filtered estimate
    np.testing.assert_allclose(sm.smoothed.mean[-2], res.filtered.mean[-2], rtol=1e-14)
    plain = filter(ex.LINEAR_MODEL, params, noise, prior, steps)
    assert not bool(jnp.any(plain.reset))


def test_frozen_jacobians_give_the_gradient_of_the_linearisation_held_fixed():
    """``differentiate_jacobians=False`` filters the same numbers, and its gradient is that of a
    filter whose A, W, Z, V are the nominal run's, given as data: the reference model below
    has the same means but a custom JVP that returns those constant matrices. The exact
    gradient differs on this nonlinear model."""
    import dataclasses

    rng = np.random.default_rng(3)
    T = 40
    u = jnp.asarray(rng.normal(size=(T, 1)))
    steps = make_steps(jnp.asarray(rng.normal(size=(T, 2)) * 0.1), u=u, dt=0.05)
    init = Gaussian(jnp.array([0.3, -0.2, 0.5]), jnp.eye(3) * 0.1)
    frozen = dataclasses.replace(GENERAL, differentiate_jacobians=False)

    def noise_of(s):  # log-scales of Q and R
        return Noise(jnp.exp(s[0]) * jnp.array([[0.04, 0.01], [0.01, 0.09]]),
                     jnp.exp(s[1]) * 0.01 * jnp.eye(2))

    def ll(model, s, steps=steps):
        return filter(model, P_GEN, noise_of(s), init, steps).total_log_likelihood

    s0 = jnp.array([0.2, -0.1])
    assert ll(frozen, s0) == ll(GENERAL, s0)
    nominal = filter(GENERAL, P_GEN, noise_of(s0), init, steps)
    prev = jnp.concatenate([init.mean[None], nominal.filtered.mean[:-1]])
    np.testing.assert_allclose(nominal.predicted.mean[0],
                               f_general(P_GEN, prev[0], u[0], 0.0, 0.05, jnp.zeros(2)))
    lin = lambda x, uk: linearize(GENERAL, P_GEN, x, uk, 0.0, 0.05, nw=2, nv=2)  # noqa: E731
    A, W = (jax.vmap(lin)(prev, u)[i] for i in (0, 1))
    Z, V = (jax.vmap(lin)(nominal.predicted.mean, u)[i] for i in (2, 3))

    @jax.custom_jvp
    def f_fixed(x, w, uk, A, W):
        return f_general(P_GEN, x, uk, 0.0, 0.05, w)

    f_fixed.defjvp(lambda p, t: (f_fixed(*p), p[3] @ t[0] + p[4] @ t[1]))

    @jax.custom_jvp
    def h_fixed(x, v, uk, Z, V):
        return h_general(P_GEN, x, uk, 0.0, v)

    h_fixed.defjvp(lambda p, t: (h_fixed(*p), p[3] @ t[0] + p[4] @ t[1]))
    reference = StateSpaceModel(
        lambda p, x, u_, t, dt, w: f_fixed(x, w, u_[0], u_[1], u_[2]),
        lambda p, x, u_, t, v: h_fixed(x, v, u_[0], u_[3], u_[4]), False, False)
    ref_steps = steps._replace(u=(u, A, W, Z, V))
    assert ll(reference, s0, ref_steps) == pytest.approx(float(ll(GENERAL, s0)), rel=1e-13)

    g_frozen = jax.grad(lambda s: ll(frozen, s))(s0)
    g_reference = jax.grad(lambda s: ll(reference, s, ref_steps))(s0)
    g_exact = jax.grad(lambda s: ll(GENERAL, s))(s0)
    np.testing.assert_allclose(g_frozen, g_reference, rtol=1e-10)
    assert np.max(np.abs(g_exact - g_frozen) / np.abs(g_exact)) > 1e-4
