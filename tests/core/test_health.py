"""Filter health (jaxest.core.health) and the covariance invariants it relies on.

Property tests (hypothesis): under random linear and small nonlinear models, noise levels
spanning ten decades, random masks and data, every filtered and predicted covariance of the
EKF and of the square-root filter is symmetric positive semi-definite and the health flags stay
0. One jitted function per model serves every example (fixed shapes; the draws enter as array
arguments), so hypothesis never triggers a compilation.

Deterministic tests: each flag fires where it should (a filter overflowing to inf, an
indefinite covariance, innovations 30 sigma off), its summary names the first step, and
``with_divergence_reset`` turns a NaN run into a finite one.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from jaxest import examples as ex
from jaxest.core import Gaussian, Noise, StateSpaceModel, filter, make_steps, sqrt_filter
from jaxest.core import health as H

PROPS = settings(max_examples=25, deadline=None, derandomize=True)
T, N, M = 60, 4, 2


def _spd_report(P):
    """(asymmetry relative to max|P|, smallest eigenvalue relative to max|P|) over a stack."""
    P = np.asarray(P)
    scale = np.max(np.abs(P), axis=(-2, -1))
    asym = np.max(np.abs(P - np.swapaxes(P, -1, -2)), axis=(-2, -1)) / scale
    eig = np.linalg.eigvalsh(0.5 * (P + np.swapaxes(P, -1, -2)))[..., 0] / scale
    return float(asym.max()), float(eig.min())


@jax.jit
def _linear_run(key, log_q, log_r, p_mask, z_scale):
    """A random linear system (n=4, m=2), Q and R rescaled by 10**log_q and 10**log_r, data
    simulated from it, a random mask with keep-probability p_mask and measurements scaled by
    z_scale (model mismatch); both filter forms."""
    k_sys, k_sim, k_mask = jax.random.split(key, 3)
    params, noise, prior = ex.random_linear_system(k_sys, n=N, m=M, p=1)
    noise = Noise(noise.Q * 10.0**log_q, noise.R * 10.0**log_r)
    steps, _ = ex.simulate_linear(k_sim, params, noise, prior, T)
    mask = jax.random.uniform(k_mask, (T, M)) < p_mask
    steps = steps._replace(z=steps.z * z_scale, mask=mask)
    a = filter(ex.LINEAR_MODEL, params, noise, prior, steps)
    b = sqrt_filter(ex.LINEAR_MODEL, params, noise, prior, steps)
    return a.filtered.cov, a.predicted.cov, b.filtered.cov, H.filter_health(a).flags


def _pendulum_f(p, x, u, t, dt):
    """Explicit Euler of a damped pendulum with a torque input: x = (angle, rate)."""
    return x + dt * jnp.stack([x[1], -p["g"] * jnp.sin(x[0]) - p["c"] * x[1] + u[0]])


def _pendulum_h(p, x, u, t):
    """A nonlinear sensor pair: the bob's horizontal position and the squared rate."""
    return jnp.stack([jnp.sin(x[0]), x[1] ** 2])


PENDULUM = StateSpaceModel(_pendulum_f, _pendulum_h)


@jax.jit
def _pendulum_run(key, g, c, log_q, log_r, x0):
    k_z, k_u, k_m = jax.random.split(key, 3)
    params = {"g": g, "c": c}
    noise = Noise(jnp.diag(jnp.array([1.0, 3.0])) * 10.0**log_q,
                  jnp.array([[1.0, 0.3], [0.3, 2.0]]) * 10.0**log_r)
    z = jax.random.normal(k_z, (T, 2)) * jnp.array([1.0, 5.0])  # data the model cannot explain
    steps = make_steps(z, mask=jax.random.uniform(k_m, (T, 2)) < 0.7,
                       u=jax.random.normal(k_u, (T, 1)), dt=0.01)
    prior = Gaussian(jnp.array([x0, 0.0]), jnp.diag(jnp.array([0.5, 2.0])))
    a = filter(PENDULUM, params, noise, prior, steps)
    b = sqrt_filter(PENDULUM, params, noise, prior, steps)
    return a.filtered.cov, a.predicted.cov, b.filtered.cov, H.covariance_flags(
        a.filtered.mean, a.filtered.cov)


def _check_psd(covs, flags, rtol=1e-9):
    for name, P in zip(("filtered", "predicted", "sqrt filtered"), covs):
        assert np.isfinite(np.asarray(P)).all(), name
        asym, eig = _spd_report(P)
        assert asym <= rtol, (name, asym)
        assert eig >= -1e-12, (name, eig)  # PSD up to rounding, relative to max|P|
    assert int(np.max(np.asarray(flags) & (H.NONFINITE | H.NOT_SPD))) == 0


@PROPS
@given(
    seed=st.integers(0, 2**31 - 1),
    log_q=st.floats(-6.0, 3.0),
    log_r=st.floats(-6.0, 3.0),
    p_mask=st.floats(0.0, 1.0),
    z_scale=st.sampled_from([1.0, -3.0, 100.0]),
)
def test_linear_covariances_stay_symmetric_psd(seed, log_q, log_r, p_mask, z_scale):
    out = _linear_run(jax.random.PRNGKey(seed), log_q, log_r, p_mask, z_scale)
    _check_psd(out[:3], out[3])


@PROPS
@given(
    seed=st.integers(0, 2**31 - 1),
    g=st.floats(0.1, 50.0),
    c=st.floats(0.0, 5.0),
    log_q=st.floats(-8.0, 1.0),
    log_r=st.floats(-6.0, 2.0),
    x0=st.floats(-3.0, 3.0),
)
def test_nonlinear_covariances_stay_symmetric_psd(seed, g, c, log_q, log_r, x0):
    out = _pendulum_run(jax.random.PRNGKey(seed), g, c, log_q, log_r, x0)
    _check_psd(out[:3], out[3])


# ---------------------------------------------------------------------------- flags
def test_covariance_flags():
    m = jnp.zeros((4, 2))
    P = jnp.stack([
        jnp.eye(2),  # healthy
        jnp.array([[1.0, 2.0], [2.0, 1.0]]),  # symmetric, indefinite
        jnp.array([[1.0, 0.5], [0.0, 1.0]]),  # not symmetric
        jnp.array([[1.0, jnp.nan], [jnp.nan, 1.0]]),
    ])
    flags = jax.jit(H.covariance_flags)
    np.testing.assert_array_equal(flags(m, P), [0, H.NOT_SPD, H.NOT_SPD, H.NONFINITE])
    m = m.at[0, 1].set(jnp.inf)
    assert int(flags(m, P)[0]) == H.NONFINITE
    assert bool(H.belief_is_healthy(Gaussian(jnp.zeros(2), jnp.eye(2))))


def test_nis_window_flags_a_sustained_excess_only():
    rng = np.random.default_rng(0)
    Tn, dof = 2000, 2
    nis = rng.chisquare(dof, Tn)
    d = np.full(Tn, dof, float)
    d[::3] = 0.0  # steps without a measurement
    nis[d == 0] = 0.0
    flags, ratio = H.nis_window(nis, d)
    assert not np.any(np.asarray(flags))  # a consistent filter is never flagged
    r = np.asarray(ratio)[300:]
    assert 0.7 < np.nanmin(r) and np.nanmax(r) < 1.4
    assert np.isnan(np.asarray(ratio)[:20]).all()  # fewer than min_dof = 30 in the window

    single = nis.copy()
    single[500] = 2000.0  # one wild innovation is not "for long" ...
    assert not np.any(np.asarray(H.nis_window(single, d)[0]))
    worse = nis.copy()
    worse[1000:] *= 30.0  # ... a sustained 30-fold excess is
    flags = np.asarray(H.nis_window(worse, d)[0])
    first = int(np.argmax(flags != 0))
    W = H.HealthConfig().window
    assert 1000 < first < 1000 + W and flags[1000 + W:].all() and not flags[:1000].any()
    bad = nis.copy()
    bad[1500] = np.nan  # a non-finite NIS where data was observed
    k = 1500 if d[1500] > 0 else 1501
    bad[k] = np.nan
    flags = np.asarray(H.nis_window(bad, d)[0])
    np.testing.assert_array_equal(np.flatnonzero(flags), [k])


def _overflowing_model():
    """x' = x + 50 x^2 dt: blows up to inf, then NaN, after some steps (from x = 1)."""
    return StateSpaceModel(lambda p, x, u, t, dt: x + 50.0 * dt * x**2,
                           lambda p, x, u, t: x[:1])


def _overflow_steps(Tn=200):
    z = jnp.ones((Tn, 1))
    return make_steps(z, mask=jnp.zeros((Tn, 1), bool), u=jnp.zeros((Tn, 1)), dt=0.01)


def test_a_diverging_filter_is_flagged_and_summarised():
    noise = Noise(jnp.eye(2) * 1e-4, jnp.eye(1) * 1e-2)
    prior = Gaussian(jnp.array([1.0, 1.0]), jnp.eye(2) * 1e-2)
    steps = _overflow_steps()
    res = jax.jit(filter)(_overflowing_model(), {}, noise, prior, steps)
    mean = np.asarray(res.filtered.mean)
    k = int(np.argmax(~np.isfinite(mean).all(1)))
    assert 0 < k < 200
    h = jax.jit(H.filter_health)(res)
    flags = np.asarray(h.flags)
    assert not flags[: k - 5].any() and (flags[k:] & H.NONFINITE).all()
    s = jax.jit(H.summarize)(h)
    assert int(s.flags) & H.NONFINITE and int(s.first[0]) <= k and int(s.final_flags) != 0
    t = np.asarray(steps.t)
    text = H.describe(s, t)
    first = int(s.first[0])
    assert text.startswith("DIVERGED: non-finite state from step ")
    assert f"from step {first} (t = {t[first]:.3f} s)" in text and "still at the end" in text
    # padded steps after the end do not count
    valid = np.arange(200) < first
    assert int(H.summarize(h, valid).flags) & H.NONFINITE == 0


def test_divergence_reset_restarts_the_filter_instead_of_carrying_nan():
    noise = Noise(jnp.eye(2) * 1e-4, jnp.eye(1) * 1e-2)
    prior = Gaussian(jnp.array([1.0, 1.0]), jnp.eye(2) * 1e-2)
    model = H.with_divergence_reset(_overflowing_model(), target=lambda p, b, row: prior)
    res = jax.jit(filter)(model, {}, noise, prior, _overflow_steps())
    # the hook sees the previous posterior, so the step that overflows is stored (and flagged)
    # and the next step restarts from the target; nothing non-finite is carried further
    bad = np.flatnonzero(~np.isfinite(np.asarray(res.filtered.mean)).all(1))
    resets = np.flatnonzero(np.asarray(res.reset))
    assert bad.size >= 2  # it overflows again after each restart
    np.testing.assert_array_equal(resets, bad[bad < 199] + 1)
    h = H.filter_health(res)
    np.testing.assert_array_equal(np.flatnonzero(np.asarray(h.flags) & H.NONFINITE), bad)
    s = H.summarize(h)
    assert int(s.count[0]) == bad.size and int(s.first[0]) == bad[0]
    if bad[-1] < 199:
        text = H.describe(s, resets=resets.size)
        assert text.endswith(f"(recovered by the end, {resets.size} resets)"), text
    with pytest.raises(ValueError, match="no reset hook"):
        H.with_divergence_reset(_overflowing_model())


def test_innovations_far_outside_their_covariance_are_flagged():
    params, noise, prior = ex.random_linear_system(jax.random.PRNGKey(3), n=4, m=2, p=1)
    steps, _ = ex.simulate_linear(jax.random.PRNGKey(4), params, noise, prior, 500)
    biased = steps._replace(z=steps.z.at[300:].add(30.0 * jnp.sqrt(jnp.diag(noise.R))))
    both = jax.tree_util.tree_map(lambda a, b: jnp.stack([a, b]), steps, biased)
    # the batch form: vmap over logs, one summary per log
    s = jax.jit(jax.vmap(lambda st: H.summarize(H.filter_health(
        filter(ex.LINEAR_MODEL, params, noise, prior, st)))))(both)
    ok = jax.tree_util.tree_map(lambda a: a[0], s)
    bad = jax.tree_util.tree_map(lambda a: a[1], s)
    assert int(ok.flags) == 0 and 0.5 < float(ok.max_nis_ratio) < 2.0
    assert int(bad.flags) == H.NIS_HIGH and 300 < int(bad.first[2]) < 300 + 250
    assert float(bad.max_nis_ratio) > 10.0
    assert "innovations far outside their covariance from step" in H.describe(bad)


def test_host_and_jax_health_agree():
    """``nis_window`` and ``summarize`` run in numpy on numpy arrays (the pipeline's host
    side, no compiled program) and in jax on jax arrays (inside jit): the same flags and
    ratios to rounding, for a
    batch with NaN NIS, flagged steps, unobserved steps and padding."""
    rng = np.random.default_rng(3)
    B, Tn = 3, 400
    nis = rng.chisquare(2, (B, Tn))
    nis[1, 200:] *= 40.0  # sustained excess
    nis[2, 50] = np.nan  # non-finite where observed
    dof = np.full((B, Tn), 2.0)
    dof[:, ::4] = 0.0
    cov_flags = np.zeros((B, Tn), np.int32)
    cov_flags[0, 300:] = H.NONFINITE
    valid = np.arange(Tn)[None, :] < np.array([[400], [350], [120]])

    def health(nis, dof, cov_flags, valid):
        flags, ratio = H.nis_window(nis, dof)
        step = H.StepHealth(cov_flags | flags, ratio)
        return step.flags, ratio, H.summarize(step, valid)

    host = health(nis, dof, cov_flags, valid)
    assert isinstance(host[0], np.ndarray) and isinstance(host[2].flags, np.ndarray)
    dev = jax.device_get(jax.jit(health)(nis, dof, cov_flags, valid))
    for a, b in zip(jax.tree_util.tree_leaves(host), jax.tree_util.tree_leaves(dev)):
        assert a.dtype == b.dtype and a.shape == b.shape
        if a.dtype.kind == "f":  # XLA's cumsum sums in another order: rounding
            np.testing.assert_allclose(a, b, rtol=1e-13)
        else:
            np.testing.assert_array_equal(a, b)
    assert host[2].flags.tolist() == [H.NONFINITE, H.NIS_HIGH, H.NIS_HIGH]


@pytest.mark.parametrize("T", [1, 249, 250, 251, 3001])
def test_the_nis_window_a_chunk_at_a_time_is_the_whole_logs_bit_for_bit(T):
    """``nis_window_chunk`` over chunks of 1 to 1024 steps (what ``jaxest filter`` computes as
    it writes) gives the flags and ratios of ``nis_window`` over the whole log, bit for bit:
    NaN innovations, steps without a measurement and negative zeros included."""
    rng = np.random.default_rng(T)
    nis = rng.chisquare(3, (2, T))
    dof = rng.integers(0, 4, (2, T)).astype(float)
    nis[0, ::17] = np.nan
    nis[1, ::13] = -0.0
    flags, ratio = H.nis_window(nis, dof)
    for size in (1, 7, 250, 1024):
        carry, got = H.nis_carry((2,)), []
        for s in range(0, T, size):
            carry, f, r = H.nis_window_chunk(carry, nis[:, s:s + size], dof[:, s:s + size])
            got.append((f, r))
        np.testing.assert_array_equal(np.concatenate([f for f, _ in got], -1), flags)
        r = np.concatenate([r for _, r in got], -1)
        assert np.array_equal(r.view(np.int64), ratio.view(np.int64))  # the same bits
