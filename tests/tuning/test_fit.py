"""Fitting on a linear-Gaussian system: identifiability of Q and R, frozen entries and bounds,
padding invariance of every objective, rematerialisation, checkpoint/resume, minibatches and
early stopping."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxest import examples as ex
from jaxest.core import Noise, batch_filter, ekf
from tuning import (Bounds, FitConfig, Problem, covariance, fit, make_batch, make_optimizer,
                    minibatch_indices, nees_objective, nll_objective, parameterization,
                    rate_objective, relative_rmse_objective, rmse_objective,
                    truth_objective, valid_mask)
from tuning.objectives import phase_lag, rate_penalty, zero_phase_lowpass

Q_TRUE = jnp.diag(jnp.array([0.05, 0.02]))
R_TRUE = jnp.diag(jnp.array([0.3, 0.1]))


@pytest.fixture(scope="module")
def system():
    params, _, prior = ex.random_linear_system(jax.random.PRNGKey(0), n=2, m=2, p=1)
    return params, Noise(Q_TRUE, R_TRUE), prior


@jax.jit
def _sim(keys, params, noise, prior, zeros_T):
    T = zeros_T.shape[0]
    return jax.vmap(lambda k: ex.simulate_linear(k, params, noise, prior, T))(keys)


@pytest.fixture(scope="module")
def logs(system):
    """48 logs of 300 steps from one vmapped simulation (one compilation), as lists of
    Steps and truths; the tests below use disjoint slices of them."""
    params, noise, prior = system
    keys = jax.random.split(jax.random.PRNGKey(1), 48)
    steps, truth = _sim(keys, params, noise, prior, jnp.zeros(300))
    one = lambda tree, i: jax.tree_util.tree_map(lambda a: a[i], tree)  # noqa: E731
    return [one(steps, i) for i in range(48)], [truth[i] for i in range(48)]


def simulate(logs, first, B, T):
    """Logs first..first+B-1, cut to T steps."""
    cut = lambda tree: jax.tree_util.tree_map(lambda a: a[:T], tree)  # noqa: E731
    return ([cut(s) for s in logs[0][first:first + B]],
            [t[:T] for t in logs[1][first:first + B]])


@pytest.fixture(scope="module")
def data(system, logs):
    steps, truth = simulate(logs, 0, 32, 300)
    return make_batch(steps, system[0], init=system[2], truth=truth)


def ratio(param, theta):
    n = param.noise(theta)
    return (np.diagonal(n.Q) / np.diagonal(Q_TRUE), np.diagonal(n.R) / np.diagonal(R_TRUE))


def test_likelihood_fit_recovers_diagonal_q_and_r(system, data):
    """From 8x too large Q and 8x too small R, 32 logs x 300 steps: within a factor 1.3."""
    param = parameterization(Noise(Q_TRUE * 8.0, R_TRUE / 8.0))
    obj = nll_objective(Problem(ex.LINEAR_MODEL, param))
    res = fit(obj, param.init(), data, None,
              FitConfig(steps=200, learning_rate=0.2, warmup_steps=5),
              trainable=param.trainable(), project=param.project)
    rq, rr = ratio(param, res.theta)
    assert np.all(np.abs(np.log(rq)) < np.log(1.3)), rq
    assert np.all(np.abs(np.log(rr)) < np.log(1.3)), rr
    assert res.final_train_loss < res.initial_train_loss
    assert res.train_loss.shape == (200,) and res.step_time.shape == (200,)


def test_frozen_entries_stay_and_bounds_hold_during_a_fit(system, data):
    frozen = np.array([False, True])
    q = covariance(Q_TRUE * 8.0, bounds=Bounds(1e-3, np.array([0.02, 1.0])))  # Q0 <= 0.4 truth
    r = covariance(R_TRUE / 8.0, frozen=frozen)
    param = parameterization(Noise(Q_TRUE, R_TRUE), q=q, r=r)
    obj = nll_objective(Problem(ex.LINEAR_MODEL, param))
    res = fit(obj, param.init(), data, None,
              FitConfig(steps=60, learning_rate=0.2, warmup_steps=0),
              trainable=param.trainable(), project=param.project)
    n = param.noise(res.final_theta)
    assert float(n.R[1, 1]) == pytest.approx(float(R_TRUE[1, 1]) / 8.0, rel=1e-12)
    assert float(res.final_theta.R[0][1]) == pytest.approx(float(jnp.log(R_TRUE[1, 1] / 8)))
    assert float(n.Q[0, 0]) <= 0.02 * (1 + 1e-12)
    assert float(n.Q[0, 0]) == pytest.approx(0.02, rel=1e-6)  # pushed to the bound
    assert float(n.R[0, 0]) > float(R_TRUE[0, 0]) / 8.0 * 2  # the free entry moved


def test_any_optax_optimizer_fits_and_frozen_entries_stay(system, data):
    """fit takes an optax.GradientTransformation; the default is make_optimizer(config). With
    AdamW, whose weight decay moves every parameter even at a zero gradient, the frozen entry
    still stays where it started."""
    import optax

    frozen = np.array([False, True])
    param = parameterization(Noise(Q_TRUE * 8.0, R_TRUE / 8.0),
                             r=covariance(R_TRUE / 8.0, frozen=frozen))
    obj = nll_objective(Problem(ex.LINEAR_MODEL, param))
    cfg = FitConfig(steps=25, learning_rate=0.1, warmup_steps=0)
    kw = dict(trainable=param.trainable(), project=param.project)
    default = fit(obj, param.init(), data, None, cfg, **kw)
    explicit = fit(obj, param.init(), data, None, cfg, optimizer=make_optimizer(cfg), **kw)
    np.testing.assert_array_equal(default.train_loss, explicit.train_loss)
    seen = []
    res = fit(obj, param.init(), data, None, cfg, optimizer=optax.adamw(0.1, weight_decay=0.5),
              callback=lambda s, info: seen.append(info["lr"]), **kw)
    assert res.train_loss[-1] < res.train_loss[0]  # it fits
    assert float(res.final_theta.R[0][1]) == float(param.init().R[0][1])  # frozen: unchanged
    assert float(res.final_theta.R[0][0]) != float(param.init().R[0][0])
    assert seen == [None] * 25  # its learning rate is the optimiser's own, not config's


def test_padding_does_not_change_any_objective(system, logs):
    steps, truth = simulate(logs, 32, 3, 120)
    steps = [jax.tree_util.tree_map(lambda a: a[:L], s) for s, L in zip(steps, (120, 77, 31))]
    truth = [t[:L] for t, L in zip(truth, (120, 77, 31))]
    b1 = make_batch(steps, system[0], init=system[2], truth=truth)
    b2 = make_batch(steps, system[0], init=system[2], truth=truth, length=173)
    # garbage beyond the valid length must not matter either
    b2 = b2._replace(truth=b2.truth.at[:, 125:].set(1e3))
    param = parameterization(Noise(Q_TRUE * 2, R_TRUE))
    prob = Problem(ex.LINEAR_MODEL, param)
    # (truth_objective = rmse + NEES calibration, covering rmse_objective and nees_objective)
    objs = {"nll": nll_objective(prob), "truth": truth_objective(prob, jnp.ones(2)),
            "rate": rate_objective(prob, rate_states=(0,), measured_rate=lambda s: s.z[:, :1])}
    th = param.init()
    every = jax.jit(lambda th, b: {k: f(th, b) for k, f in objs.items()})
    v1, v2 = every(th, b1), every(th, b2)
    for name in objs:
        np.testing.assert_allclose(v1[name], v2[name], rtol=1e-12, err_msg=name)
    # and the NLL is the longest log's own filter total plus the others' (masked rows add 0)
    r = jax.jit(batch_filter)(ex.LINEAR_MODEL, system[0], param.noise(th), b1.init,
                                   b1.steps)
    ll = jnp.sum(r.log_likelihood, axis=1)
    np.testing.assert_allclose(v1["nll"], -jnp.sum(ll) / (2 * (120 + 77 + 31)), rtol=1e-12)


def test_remat_gradient_equals_plain_gradient(system, logs):
    steps, truth = simulate(logs, 35, 2, 100)
    batch = make_batch(steps, system[0], init=system[2], truth=truth)
    q = covariance(Q_TRUE * 3, kind="cholesky")
    param = parameterization(Noise(Q_TRUE, R_TRUE), q=q, p0=covariance(system[2].cov))
    prob = Problem(ex.LINEAR_MODEL, param)
    th = param.init()

    def make(c):  # the NLL and the truth objective (RMSE + NEES) in one function
        nll = nll_objective(prob, remat_chunk=c)
        tru = truth_objective(prob, jnp.array([1.0, 2.0]), remat_chunk=c)
        return lambda th, b: jnp.stack([nll(th, b), tru(th, b)])

    # 100 = 6 x 16 + 4: the last chunk is padded
    g0, g1 = (jax.jit(jax.jacrev(make(c)))(th, batch) for c in (None, 16))
    for a, b in zip(jax.tree_util.tree_leaves(g0), jax.tree_util.tree_leaves(g1)):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-10)
        assert np.all(np.max(np.abs(np.asarray(a)).reshape(2, -1), axis=1) > 1e-4)


def test_truth_objectives_prefer_the_true_noise(system, data):
    param = parameterization(Noise(Q_TRUE, R_TRUE))
    prob = Problem(ex.LINEAR_MODEL, param)
    th = param.init()
    wrong = th._replace(Q=(th.Q[0] + jnp.log(20.0),), R=(th.R[0] - jnp.log(20.0),))
    rmse = jax.jit(rmse_objective(prob, jnp.ones(2)))
    nees = jax.jit(nees_objective(prob))
    assert rmse(th, data) < rmse(wrong, data)
    assert nees(th, data) < 0.01 < nees(wrong, data)


def test_relative_rmse_is_one_at_the_reference_and_lower_for_the_true_noise(system, data):
    """The truth objective of ``jaxest tune``: mean RMSE ratio to a reference filter's."""
    param = parameterization(Noise(Q_TRUE, R_TRUE))
    prob = Problem(ex.LINEAR_MODEL, param)
    th = param.init()
    wrong = th._replace(Q=(th.Q[0] + jnp.log(20.0),), R=(th.R[0] - jnp.log(20.0),))
    sq = jax.jit(lambda t: (jnp.asarray(data.truth) - jax.vmap(
        lambda i, s: ekf.filter(ex.LINEAR_MODEL, system[0], param.noise(t), i, s)
        .filtered.mean)(data.init, data.steps)) ** 2)(wrong)
    ok = np.asarray(valid_mask(data.lengths, sq.shape[1]))
    ref = {i: float(np.sqrt(np.mean(np.asarray(sq)[..., i][ok]))) for i in (0, 1)}
    rel = jax.jit(relative_rmse_objective(prob, ref))
    np.testing.assert_allclose(rel(wrong, data), 1.0, rtol=1e-10)
    assert rel(th, data) < 0.95
    only0 = jax.jit(relative_rmse_objective(prob, {0: ref[0]}, nees_weight=0.5))
    assert only0(wrong, data) > 1.0  # plus the (wrong filter's) NEES calibration term


def test_nll_of_selected_components_is_the_innovations_marginal(system, data):
    param = parameterization(Noise(Q_TRUE * 2, R_TRUE))
    prob = Problem(ex.LINEAR_MODEL, param)
    th = param.init()
    every = jax.jit(lambda t: (nll_objective(prob)(t, data),
                               nll_objective(prob, components=(0, 1))(t, data),
                               nll_objective(prob, components=(1,))(t, data)))
    full, both, one = every(th)
    np.testing.assert_allclose(both, full, rtol=1e-12)
    r = jax.jit(batch_filter)(ex.LINEAR_MODEL, system[0], param.noise(th), data.init,
                                   data.steps)
    ok = np.asarray(valid_mask(data.lengths, r.log_likelihood.shape[1])
                    & data.steps.mask[..., 1])
    e, S = np.asarray(r.innovation[..., 1])[ok], np.asarray(r.innovation_cov[..., 1, 1])[ok]
    manual = np.mean(0.5 * (e**2 / S + np.log(2 * np.pi * S)))
    np.testing.assert_allclose(one, manual, rtol=1e-10)


def test_rate_penalty_prefers_smooth_and_unlagged_estimates():
    T = 400
    t = jnp.arange(T) * 0.002
    trend = jnp.sin(2 * jnp.pi * 1.0 * t)
    noisy = trend + 0.2 * jax.random.normal(jax.random.PRNGKey(0), (T,))
    valid = jnp.ones((1, T), bool)
    meas = noisy[None, :, None]
    lagged = jnp.concatenate([jnp.full(15, trend[0]), trend[:-15]])
    pen = jax.jit(jax.vmap(lambda e: rate_penalty(e[None, :, None], meas, valid, tau_steps=5.0)))
    p_trend, p_noisy, p_lagged = pen(jnp.stack([trend, noisy, lagged]))
    assert p_trend < p_noisy and p_trend < p_lagged

    @jax.jit
    def lags(trend):  # the reference has no lag, a causal low-pass of equal tau has ~tau
        ref = zero_phase_lowpass(trend[:, None], valid[0], 5.0)[:, 0]
        causal = jax.lax.scan(lambda c, x: (c + (1 - np.exp(-0.2)) * (x - c),) * 2, 0.0,
                              trend)[1]
        return [phase_lag(x, trend, 30) for x in (ref, causal, lagged)]

    l_ref, l_causal, l_lagged = (int(v) for v in lags(trend))
    assert l_ref == 0 and 4 <= l_causal <= 6 and l_lagged == 15


def test_minibatches_are_deterministic_by_seed_and_cover_each_epoch():
    k0, k1 = jax.random.PRNGKey(0), jax.random.PRNGKey(1)
    a = [minibatch_indices(k0, s, 10, 3) for s in range(6)]
    b = [minibatch_indices(k0, s, 10, 3) for s in range(6)]
    c = [minibatch_indices(k1, s, 10, 3) for s in range(6)]
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    assert not all(np.array_equal(x, y) for x, y in zip(a, c))
    assert len(set(np.concatenate(a[:3]).tolist())) == 9  # one epoch: 3 disjoint batches
    assert not np.array_equal(np.sort(np.concatenate(a[:3])), np.sort(np.concatenate(a[3:])))


@pytest.fixture(scope="module")
def small(system, logs):
    steps, _ = simulate(logs, 37, 8, 80)
    vsteps, _ = simulate(logs, 45, 2, 80)
    param = parameterization(Noise(Q_TRUE * 4.0, R_TRUE / 4.0))
    obj = nll_objective(Problem(ex.LINEAR_MODEL, param))
    return (obj, param, make_batch(steps, system[0], init=system[2]),
            make_batch(vsteps, system[0], init=system[2]))


def test_checkpoint_resume_equals_an_uninterrupted_run(small, tmp_path):
    obj, param, train, val = small
    cfg = FitConfig(steps=8, learning_rate=0.1, warmup_steps=2, batch_size=3, seed=11)
    kw = dict(trainable=param.trainable(), project=param.project)
    full = fit(obj, param.init(), train, val, cfg, **kw)
    ck = str(tmp_path / "ck.npz")
    part = fit(obj, param.init(), train, val,
               cfg._replace(checkpoint=ck, stop_after=3), **kw)
    assert part.interrupted and part.step == 3
    rest = fit(obj, param.init(), train, val, cfg._replace(checkpoint=ck), resume=ck, **kw)
    assert rest.step == 8 and not rest.interrupted
    for a, b in zip(jax.tree_util.tree_leaves((full.final_theta, full.opt_state, full.theta)),
                    jax.tree_util.tree_leaves((rest.final_theta, rest.opt_state, rest.theta))):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(full.train_loss, rest.train_loss)
    np.testing.assert_array_equal(full.val_loss, rest.val_loss)
    assert full.best_step == rest.best_step
    # a different seed gives different minibatches, hence a different path
    other = fit(obj, param.init(), train, val, cfg._replace(seed=12), **kw)
    assert not np.array_equal(other.train_loss, full.train_loss)


def test_early_stopping_stops_and_keeps_the_best(small):
    obj, param, train, val = small
    seen = []
    res = fit(obj, param.init(), train, val,
              FitConfig(steps=50, learning_rate=0.1, warmup_steps=0, patience=3,
                        min_delta=1e9, batch_size=3),
              callback=lambda s, info: seen.append((s, info["val_loss"])) and None)
    assert res.stopped_early and res.step == 4 and len(seen) == 4
    # insignificant improvements do not reset the patience, but the best is still kept
    k = int(np.argmin(res.val_loss))
    assert res.best_loss == res.val_loss[k] and res.best_step == res.val_step[k]
    assert float(jax.jit(obj)(res.theta, val)) == pytest.approx(res.best_loss, rel=1e-12)
    # with a real patience the validation loss improves while Q, R move towards the truth
    res = fit(obj, param.init(), train, val,
              FitConfig(steps=30, learning_rate=0.1, warmup_steps=0, patience=5, batch_size=3))
    assert res.best_loss < res.val_loss[0]


def test_without_validation_minibatch_losses_do_not_pick_the_result(small):
    """Minibatch losses of different logs are not comparable: the lowest one marks the easiest
    minibatch, not the best theta. Without a validation set the result is the end point; with
    all logs in every step it is the lowest training loss."""
    obj, param, train, _ = small
    kw = dict(trainable=param.trainable(), project=param.project)
    cfg = FitConfig(steps=12, learning_rate=0.3, warmup_steps=0, batch_size=2, seed=3,
                    patience=1)
    res = fit(obj, param.init(), train, None, cfg, **kw)
    assert not res.stopped_early and res.step == 12  # patience needs comparable losses
    assert res.best_step == 12 and int(np.argmin(res.train_loss)) != 11
    for a, b in zip(jax.tree_util.tree_leaves(res.theta),
                    jax.tree_util.tree_leaves(res.final_theta)):
        np.testing.assert_array_equal(a, b)
    part = fit(obj, param.init(), train, None, cfg._replace(stop_after=5), **kw)
    assert part.interrupted and part.best_step == 5  # an interrupted run keeps where it got
    for a, b in zip(jax.tree_util.tree_leaves(part.theta),
                    jax.tree_util.tree_leaves(part.final_theta)):
        np.testing.assert_array_equal(a, b)
    full = fit(obj, param.init(), train, None, cfg._replace(batch_size=None, patience=None),
               **kw)
    assert full.best_loss == pytest.approx(min(np.min(full.train_loss), full.final_train_loss))


def test_a_stored_gradient_program_gives_the_same_fit_and_is_traced_once(small, tmp_path,
                                                                          monkeypatch):
    """``fit(..., program_key=...)`` with the program cache on (what ``jaxest tune`` does):
    the same path as the jit-compiled fit, bit for bit, and a later process (a fresh set of
    loaded programs) runs it from the stored file without tracing the objective."""
    from jaxest import cache

    obj, param, train, _ = small
    traced = []

    def counting():  # a new function object each time, as in a new process: no jit reuse
        def objective(theta, batch):
            traced.append(1)
            return obj(theta, batch)
        return objective

    cfg = FitConfig(steps=4, learning_rate=0.1, warmup_steps=1, batch_size=3, seed=5)
    kw = dict(trainable=param.trainable(), project=param.project)
    monkeypatch.setattr(cache, "_programs", None)
    want = fit(counting(), param.init(), train, None, cfg, program_key="t", **kw)
    counts = []
    for _ in range(2):  # this process stores the program, the next one only loads it
        monkeypatch.setattr(cache, "_programs", tmp_path / "programs")
        monkeypatch.setattr(cache, "_loaded", {})
        n = len(traced)
        got = fit(counting(), param.init(), train, None, cfg, program_key="t", **kw)
        counts.append(len(traced) - n)
        for a, b in zip(jax.tree_util.tree_leaves((want.theta, want.final_theta)),
                        jax.tree_util.tree_leaves((got.theta, got.final_theta))):
            np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(want.train_loss, got.train_loss)
    assert counts[0] > 0 and counts[1] == 0  # stored once, then loaded without tracing
    assert len(list((tmp_path / "programs").glob("*.jaxprogram"))) == 1
