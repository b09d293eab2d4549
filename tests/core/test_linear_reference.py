"""The filter, the square-root filter and the smoother against FilterPy on linear systems.

FilterPy's KalmanFilter (Joseph-form update) and rts_smoother are an independent reference;
on a linear-Gaussian model the EKF must reproduce them to 1e-9 in float64, with masks too.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from filterpy.kalman import KalmanFilter, rts_smoother as fp_rts

from jaxest import examples as ex
from jaxest.core import ekf, filter, rts_smoother, sqrt_filter
from jaxest.core.scan import run_steps, stack_result

TOL = 1e-9


def filterpy_run(params, noise, prior, steps):
    """FilterPy over the same data, observing only the unmasked components at each step."""
    F, B, H, D = (np.asarray(a) for a in params)
    n, m = F.shape[0], H.shape[0]
    kf = KalmanFilter(dim_x=n, dim_z=m, dim_u=B.shape[1])
    kf.x = np.asarray(prior.mean).copy()
    kf.P = np.asarray(prior.cov).copy()
    kf.F, kf.B, kf.Q = F, B, np.asarray(noise.Q)
    R = np.asarray(noise.R)
    out = {k: [] for k in ("x", "P", "xp", "Pp", "ll")}
    for z, mask, u in zip(np.asarray(steps.z), np.asarray(steps.mask), np.asarray(steps.u)):
        kf.predict(u=u)
        out["xp"].append(kf.x.copy())
        out["Pp"].append(kf.P.copy())
        idx = np.flatnonzero(mask)
        if idx.size:
            Hk = H[idx]
            zk = z[idx] - (D @ u)[idx]  # FilterPy has no feed-through: subtract it
            kf.update(zk, R=R[np.ix_(idx, idx)], H=Hk)
            out["ll"].append(kf.log_likelihood)
        else:
            out["ll"].append(0.0)
        out["x"].append(kf.x.copy())
        out["P"].append(kf.P.copy())
    return {k: np.array(v) for k, v in out.items()}


@pytest.fixture(scope="module")
def system():
    key = jax.random.PRNGKey(3)
    params, noise, prior = ex.random_linear_system(key, n=4, m=3, p=2)
    steps, truth = ex.simulate_linear(jax.random.PRNGKey(4), params, noise, prior, T=300)
    return params, noise, prior, steps, truth


def random_mask(steps, seed=0, p_keep=0.5):
    rng = np.random.default_rng(seed)
    mask = rng.random(steps.z.shape) < p_keep
    mask[::7] = False  # whole steps without any measurement
    return steps._replace(mask=jnp.asarray(mask))


def standard_form_filter(model, params, noise, init, steps):
    """The EKF with the standard covariance update (``ekf.update(joseph=False)``)."""
    return stack_result(*run_steps(
        lambda b, r: ekf.step(model, params, noise, b, r, joseph=False), init, steps))


@pytest.mark.parametrize("masked", [False, True])
@pytest.mark.parametrize("run", [filter, sqrt_filter, standard_form_filter],
                         ids=["joseph", "sqrt", "standard"])
def test_filter_equals_filterpy(system, masked, run):
    params, noise, prior, steps, _ = system
    if masked:
        steps = random_mask(steps)
    ref = filterpy_run(params, noise, prior, steps)
    res = jax.jit(run)(ex.LINEAR_MODEL, params, noise, prior, steps)
    np.testing.assert_allclose(res.predicted.mean, ref["xp"], atol=TOL, rtol=0)
    np.testing.assert_allclose(res.predicted.cov, ref["Pp"], atol=TOL, rtol=0)
    np.testing.assert_allclose(res.filtered.mean, ref["x"], atol=TOL, rtol=0)
    np.testing.assert_allclose(res.filtered.cov, ref["P"], atol=TOL, rtol=0)
    np.testing.assert_allclose(res.log_likelihood, ref["ll"], atol=TOL, rtol=0)
    assert abs(float(res.total_log_likelihood) - ref["ll"].sum()) < 1e-7


@pytest.mark.parametrize("masked", [False, True])
def test_smoother_equals_filterpy(system, masked):
    params, noise, prior, steps, _ = system
    if masked:
        steps = random_mask(steps, seed=1)
    ref = filterpy_run(params, noise, prior, steps)
    T, n = ref["x"].shape
    Fs = np.broadcast_to(np.asarray(params.F), (T, n, n))
    Qs = np.broadcast_to(np.asarray(noise.Q), (T, n, n))
    # FilterPy's smoother has no input term: smooth the input-free part by shifting the
    # filtered means by the deterministic response, which is the same for every estimate.
    drift = np.zeros((T, n))
    Bu = np.asarray(steps.u) @ np.asarray(params.B).T
    for k in range(1, T):
        drift[k] = np.asarray(params.F) @ drift[k - 1] + Bu[k]
    xs_ref, Ps_ref, _, _ = fp_rts(ref["x"] - drift, ref["P"], Fs, Qs)
    xs_ref = xs_ref + drift

    res = jax.jit(filter)(ex.LINEAR_MODEL, params, noise, prior, steps)
    sm = jax.jit(rts_smoother)(res)
    np.testing.assert_allclose(sm.smoothed.mean, xs_ref, atol=TOL, rtol=0)
    np.testing.assert_allclose(sm.smoothed.cov, Ps_ref, atol=TOL, rtol=0)


def test_sqrt_filter_keeps_psd_where_plain_form_is_stressed():
    """Nearly noiseless measurements of a nearly deterministic system: the factor form's
    covariances stay symmetric PSD; both forms still agree with each other."""
    params, noise, prior = ex.random_linear_system(jax.random.PRNGKey(11), n=4, m=4, p=1)
    noise = noise._replace(Q=noise.Q * 1e-10, R=noise.R * 1e-10)
    steps, _ = ex.simulate_linear(jax.random.PRNGKey(12), params, noise, prior, T=200)
    a = jax.jit(filter)(ex.LINEAR_MODEL, params, noise, prior, steps)
    b = jax.jit(sqrt_filter)(ex.LINEAR_MODEL, params, noise, prior, steps)
    eig = np.linalg.eigvalsh(np.asarray(b.filtered.cov))
    assert eig.min() >= -1e-18
    np.testing.assert_allclose(a.filtered.mean, b.filtered.mean, atol=1e-6)


def test_smoothing_in_segments_equals_whole_log(system):
    from jaxest.core.smoother import boundary

    params, noise, prior, steps, _ = system
    res = filter(ex.LINEAR_MODEL, params, noise, prior, steps)
    whole = rts_smoother(res).smoothed
    first = jax.tree_util.tree_map(lambda a: a[:170], res)
    second = jax.tree_util.tree_map(lambda a: a[170:], res)
    s2 = rts_smoother(second).smoothed
    s1 = rts_smoother(first, boundary(second, s2)).smoothed
    np.testing.assert_allclose(jnp.concatenate([s1.mean, s2.mean]), whole.mean, atol=1e-12)
    np.testing.assert_allclose(jnp.concatenate([s1.cov, s2.cov]), whole.cov, atol=1e-12)
