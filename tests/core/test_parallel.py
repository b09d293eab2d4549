"""The parallel-in-time filter and smoother (associative scan) against the sequential ones.

On affine models the parallel filter and smoother must give the numbers of ``filter`` and
``rts_smoother`` (which test_linear_reference.py checks against FilterPy) to 1e-9, with
masks and multi-rate data. The iterated parallel smoother must follow a sequential iterated
extended RTS smoother, written here from ``filter``/``rts_smoother`` and ``jax.jacfwd``,
iteration by iteration.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxest import examples as ex
from jaxest.core import (
    Gaussian,
    Noise,
    StateSpaceModel,
    filter,
    make_steps,
    rts_smoother,
)
from jaxest.core.parallel import (
    AffineModel,
    affine_model,
    iterated_parallel_smoother,
    parallel_filter,
    parallel_smoother,
)

TOL = 1e-9

# jitted once per module: every test with the same shapes reuses the compiled program (the
# associative scans unroll log2(T) levels, so compiling is what costs here)
SEQ = jax.jit(filter, static_argnums=0)
RTS = jax.jit(rts_smoother)
PF = jax.jit(parallel_filter)
PS = jax.jit(parallel_smoother)
AFFINE = jax.jit(affine_model, static_argnums=0)
IPS = jax.jit(iterated_parallel_smoother, static_argnums=(0, 5))


@pytest.fixture(scope="module")
def system():
    params, noise, prior = ex.random_linear_system(jax.random.PRNGKey(3), n=4, m=3, p=2)
    steps, truth = ex.simulate_linear(jax.random.PRNGKey(4), params, noise, prior, T=64)
    return params, noise, prior, steps, truth


def masked(steps, kind):
    if kind == "all":
        return steps
    if kind == "random":
        rng = np.random.default_rng(0)
        mask = rng.random(steps.z.shape) < 0.5
        mask[::7] = False  # whole steps without any measurement
        mask[-3:] = False  # and a log that ends on pure predictions
        return steps._replace(mask=jnp.asarray(mask))
    # multi-rate: component 0 at 500 Hz, 1 at 200 Hz, 2 at 50 Hz, one NaN sample
    T = steps.z.shape[0]
    rows = [jnp.ones(T, bool), ex.rate_mask(T, 500.0, 200.0), ex.rate_mask(T, 500.0, 50.0)]
    z = steps.z.at[10, 0].set(jnp.nan)
    return steps._replace(z=z, mask=jnp.stack(rows, axis=1))


def explicit_affine(params, noise, steps):
    """The linear example system as an AffineModel, built by hand (not by autodiff)."""
    T = steps.z.shape[0]
    tile = lambda a: jnp.broadcast_to(a, (T,) + a.shape)  # noqa: E731
    return AffineModel(
        A=tile(params.F), b=steps.u @ params.B.T, Q=tile(noise.Q),
        H=tile(params.H), c=steps.u @ params.D.T, R=tile(noise.R),
    )


def assert_filter_equal(res, ref, tol=TOL):
    for name in ("filtered", "predicted"):
        for a, b in zip(getattr(res, name), getattr(ref, name)):
            np.testing.assert_allclose(a, b, atol=tol, rtol=0, err_msg=name)
    np.testing.assert_allclose(res.transition_jacobian, ref.transition_jacobian, atol=tol, rtol=0)
    np.testing.assert_allclose(res.innovation, ref.innovation, atol=tol, rtol=0)
    np.testing.assert_allclose(res.innovation_cov, ref.innovation_cov, atol=tol, rtol=0)
    np.testing.assert_allclose(res.log_likelihood, ref.log_likelihood, atol=tol, rtol=0)
    np.testing.assert_array_equal(res.num_observed, ref.num_observed)


@pytest.mark.parametrize("kind", ["all", "random", "multirate"])
def test_parallel_filter_and_smoother_equal_sequential(system, kind):
    params, noise, prior, steps, _ = system
    steps = masked(steps, kind)
    ref = SEQ(ex.LINEAR_MODEL, params, noise, prior, steps)
    res = PF(explicit_affine(params, noise, steps), prior, steps.z, steps.mask)
    assert_filter_equal(res, ref)
    assert abs(float(res.total_log_likelihood - ref.total_log_likelihood)) < 1e-8

    sm_ref = RTS(ref)
    sm = PS(res)
    np.testing.assert_allclose(sm.smoothed.mean, sm_ref.smoothed.mean, atol=TOL, rtol=0)
    np.testing.assert_allclose(sm.smoothed.cov, sm_ref.smoothed.cov, atol=TOL, rtol=0)
    np.testing.assert_allclose(sm.gain, sm_ref.gain, atol=TOL, rtol=0)
    # the parallel smoother also runs on the sequential filter's result
    sm2 = PS(ref)
    np.testing.assert_allclose(sm2.smoothed.mean, sm_ref.smoothed.mean, atol=TOL, rtol=0)


def test_masked_step_is_an_exact_prediction(system):
    """A component that is masked carries no information however wild its value: filling
    the masked entries with 1e12 changes nothing, to the last bit of the filter's tolerance."""
    params, noise, prior, steps, _ = system
    steps = masked(steps, "random")
    aff = explicit_affine(params, noise, steps)
    a = PF(aff, prior, steps.z, steps.mask)
    b = PF(aff, prior, jnp.where(steps.mask, steps.z, 1e12), steps.mask)
    np.testing.assert_allclose(a.filtered.mean, b.filtered.mean, atol=1e-12, rtol=0)
    np.testing.assert_allclose(a.log_likelihood, b.log_likelihood, atol=1e-12, rtol=0)
    # ... and a step with no sample at all is the prediction exactly
    empty = ~np.asarray(steps.mask).any(axis=1)
    np.testing.assert_allclose(a.filtered.mean[empty], a.predicted.mean[empty], atol=1e-12)
    assert np.all(np.asarray(a.log_likelihood)[empty] == 0.0)


def test_affine_model_of_linear_model_is_exact(system):
    """Autodiff linearisation of a linear model around an arbitrary trajectory is the model."""
    params, noise, prior, steps, _ = system
    traj = jax.random.normal(jax.random.PRNGKey(9), (steps.z.shape[0] + 1, 4)) * 10.0
    aff = AFFINE(ex.LINEAR_MODEL, params, noise, steps, traj)
    for a, b in zip(aff, explicit_affine(params, noise, steps)):
        np.testing.assert_allclose(a, b, atol=1e-12, rtol=0)


def test_general_noise_model_equals_sequential(system):
    """Non-additive noise in both equations: Q_k = W Q W^T and R_k = V R V^T."""
    params, _, prior, steps, _ = system
    G = jnp.array([[1.0, 0.0], [0.5, 1.0], [0.0, 2.0], [0.3, -0.4]])  # n x nw
    Vm = jnp.array([[1.0], [3.0], [-0.5]])  # m x nv
    model = StateSpaceModel(
        lambda p, x, u, t, dt, w: p.F @ x + p.B @ u + G @ jnp.tanh(w),  # W = G at w = 0
        lambda p, x, u, t, v: p.H @ x + p.D @ u + Vm @ v + jnp.array([0.0, 0.0, 0.2]) * v**2,
        additive_process_noise=False, additive_measurement_noise=False,
    )
    noise = Noise(Q=jnp.diag(jnp.array([0.2, 0.1])), R=jnp.array([[0.3]]))
    steps = masked(steps, "random")
    ref = SEQ(model, params, noise, prior, steps)
    aff = AFFINE(model, params, noise, steps, jnp.zeros((steps.z.shape[0] + 1, 4)))
    assert aff.R.shape[-1] == 3 and float(jnp.linalg.matrix_rank(aff.R[0])) == 1
    res = PF(aff, prior, steps.z, steps.mask)
    assert_filter_equal(res, ref)


# --------------------------------------------------------------- nonlinear: pendulum
DT = 0.02


def pendulum_f(p, x, u, t, dt):
    return jnp.stack([x[0] + dt * x[1], x[1] - dt * p["g"] * jnp.sin(x[0]) + dt * u[0]])


def pendulum_h(p, x, u, t):
    return jnp.stack([jnp.sin(x[0]), x[1] * jnp.cos(x[0])])


PENDULUM = StateSpaceModel(pendulum_f, pendulum_h)
PEND_PARAMS = {"g": jnp.asarray(9.81)}


@pytest.fixture(scope="module")
def pendulum():
    T = 100
    noise = Noise(Q=jnp.diag(jnp.array([1e-5, 4e-3])), R=jnp.diag(jnp.array([0.05, 0.1]) ** 2))
    _, kw, kv, ku = jax.random.split(jax.random.PRNGKey(21), 4)
    u = 0.5 * jax.random.normal(ku, (T, 1))
    w = jax.random.normal(kw, (T, 2)) * jnp.sqrt(jnp.diagonal(noise.Q))
    v = jax.random.normal(kv, (T, 2)) * jnp.sqrt(jnp.diagonal(noise.R))

    def sim(x, inp):
        u_k, w_k, v_k = inp
        x = pendulum_f(PEND_PARAMS, x, u_k, 0.0, DT) + w_k
        return x, (x, pendulum_h(PEND_PARAMS, x, u_k, 0.0) + v_k)

    _, (truth, z) = jax.lax.scan(sim, jnp.array([0.6, 0.0]), (u, w, v))
    mask = jnp.ones((T, 2), bool).at[::3, 1].set(False)
    steps = make_steps(z, mask=mask, u=u, dt=DT)
    prior = Gaussian(jnp.array([0.4, 0.3]), jnp.diag(jnp.array([0.3, 0.5]) ** 2))
    return steps, truth, noise, prior


def _affine_state_space_model():
    """A StateSpaceModel that reads its per-step affine model from ``u`` = (A, b, H, c)."""
    return StateSpaceModel(
        lambda p, x, u, t, dt: u[0] @ x + u[1], lambda p, x, u, t: u[2] @ x + u[3]
    )


AFFINE_SSM = _affine_state_space_model()


@jax.jit
def _ieks_iteration(traj, noise, prior, steps):
    """One iteration of the reference: linearise the pendulum around ``traj`` (T+1, n) with
    jax.jacfwd here (independent of ``affine_model``), then the sequential filter and RTS
    smoother on that affine model, and one RTS step back to x_0."""
    f = lambda x, u, t, dt: pendulum_f(PEND_PARAMS, x, u, t, dt)  # noqa: E731
    h = lambda x, u, t: pendulum_h(PEND_PARAMS, x, u, t)  # noqa: E731
    xp, xk, tp = traj[:-1], traj[1:], steps.t - steps.dt
    A = jax.vmap(jax.jacfwd(f))(xp, steps.u, tp, steps.dt)
    b = jax.vmap(f)(xp, steps.u, tp, steps.dt) - jnp.einsum("kij,kj->ki", A, xp)
    H = jax.vmap(jax.jacfwd(h))(xk, steps.u, steps.t)
    c = jax.vmap(h)(xk, steps.u, steps.t) - jnp.einsum("kij,kj->ki", H, xk)
    res = filter(AFFINE_SSM, None, noise, prior, steps._replace(u=(A, b, H, c)))
    sm = rts_smoother(res)
    G = jnp.linalg.solve(res.predicted.cov[0], A[0] @ prior.cov).T
    x0 = prior.mean + G @ (sm.smoothed.mean[0] - res.predicted.mean[0])
    return jnp.concatenate([x0[None], sm.smoothed.mean]), sm, res


def sequential_ieks(noise, prior, steps, trajectory, iterations):
    """Reference iterated extended RTS smoother (sequential filter + RTS per iteration).
    Returns (list of trajectories (T+1, n) after each iteration, last smoother, last filter)."""
    trajs, traj = [], trajectory
    for _ in range(iterations):
        traj, sm, res = _ieks_iteration(traj, noise, prior, steps)
        trajs.append(traj)
    return trajs, sm, res


ITERATIONS = 8


def test_iterated_parallel_smoother_equals_sequential_ieks(pendulum):
    steps, truth, noise, prior = pendulum
    T = steps.z.shape[0]
    init_traj = jnp.broadcast_to(prior.mean, (T + 1, 2))  # the default first trajectory
    trajs, sm_ref, res_ref = sequential_ieks(noise, prior, steps, init_traj, ITERATIONS)
    out = IPS(PENDULUM, PEND_PARAMS, noise, prior, steps, ITERATIONS, init_traj)
    # the same fixed-point iteration: the last trajectory, covariance and likelihood agree ...
    np.testing.assert_allclose(out.smoother.smoothed.mean, sm_ref.smoothed.mean, atol=1e-9, rtol=0)
    np.testing.assert_allclose(out.smoother.smoothed.cov, sm_ref.smoothed.cov, atol=1e-9, rtol=0)
    np.testing.assert_allclose(out.initial.mean, trajs[-1][0], atol=1e-9, rtol=0)
    np.testing.assert_allclose(out.filter.log_likelihood, res_ref.log_likelihood, atol=1e-8, rtol=0)
    # ... and so does every iteration's step (the reference's changes between iterations)
    prev = [init_traj] + trajs[:-1]
    ref_norms = [float(jnp.max(jnp.abs(a - b))) for a, b in zip(trajs, prev)]
    np.testing.assert_allclose(out.update_norm, ref_norms, rtol=1e-6, atol=1e-12)

    # it converges: every step is smaller than the one before, the last by 1e-6 of the first
    norms = np.asarray(out.update_norm)
    assert norms[0] > 0.1
    assert np.all(np.diff(norms) < 0), norms
    assert norms[-1] < 1e-6 * norms[0], norms
    # and the converged smoother is closer to the truth than the first iteration (an extended
    # RTS smoother linearised around the prior mean), which the update norms tie to trajs[0]
    err = lambda m: float(jnp.sqrt(jnp.mean((m - truth) ** 2)))  # noqa: E731
    assert err(out.smoother.smoothed.mean) < 0.5 * err(trajs[0][1:])


def test_given_trajectory_is_the_first_linearisation_point(pendulum):
    """Started from a given trajectory (here the sequential EKF's filtered means), the first
    iteration equals filter + rts_smoother on the affine model linearised there."""
    steps, _, noise, prior = pendulum
    ekf = SEQ(PENDULUM, PEND_PARAMS, noise, prior, steps)
    traj = jnp.concatenate([prior.mean[None], ekf.filtered.mean])
    out = IPS(PENDULUM, PEND_PARAMS, noise, prior, steps, ITERATIONS, traj)
    trajs, sm_ref, _ = sequential_ieks(noise, prior, steps, traj, ITERATIONS)
    np.testing.assert_allclose(out.update_norm[0], jnp.max(jnp.abs(trajs[0] - traj)), rtol=1e-8)
    np.testing.assert_allclose(out.smoother.smoothed.mean, sm_ref.smoothed.mean, atol=1e-9, rtol=0)
    # the same fixed point as from the prior mean
    default = IPS(PENDULUM, PEND_PARAMS, noise, prior, steps, ITERATIONS,
                  jnp.broadcast_to(prior.mean, traj.shape))
    np.testing.assert_allclose(out.smoother.smoothed.mean, default.smoother.smoothed.mean,
                               atol=1e-7)


# ---------------------------------------------------------------- jit / vmap / grad
def test_grad_of_loglik_equals_sequential(system):
    """Reverse mode through both associative scans (16 steps: compiling the gradient of the
    scan is what costs, and grows with log2 T)."""
    params, noise, prior, steps, _ = system
    steps = jax.tree_util.tree_map(lambda a: a[:16], masked(steps, "random"))

    def seq(log_q, log_r):
        n = Noise(noise.Q * jnp.exp(log_q), noise.R * jnp.exp(log_r))
        return filter(ex.LINEAR_MODEL, params, n, prior, steps).total_log_likelihood

    def par(log_q, log_r):
        n = Noise(noise.Q * jnp.exp(log_q), noise.R * jnp.exp(log_r))
        aff = explicit_affine(params, n, steps)
        return parallel_filter(aff, prior, steps.z, steps.mask).total_log_likelihood

    x = (jnp.asarray(0.3), jnp.asarray(-0.2))
    g_seq = jax.jit(jax.grad(seq, argnums=(0, 1)))(*x)
    g_par = jax.jit(jax.grad(par, argnums=(0, 1)))(*x)
    assert min(abs(float(g_seq[0])), abs(float(g_seq[1]))) > 0.1  # away from a stationary point
    np.testing.assert_allclose(g_par, g_seq, rtol=1e-6, atol=0)


def test_vmap_over_logs_equals_loop(system):
    """vmap over a batch of logs (the same data under three different masks)."""
    params, noise, prior, steps, _ = system
    logs = [masked(steps, kind) for kind in ("all", "random", "multirate")]
    batch = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *logs)

    def run(s):
        r = parallel_filter(explicit_affine(params, noise, s), prior, s.z, s.mask)
        return r.filtered.mean, parallel_smoother(r).smoothed.mean, r.total_log_likelihood

    out = jax.jit(jax.vmap(run))(batch)
    for i, s in enumerate(logs):
        ref = SEQ(ex.LINEAR_MODEL, params, noise, prior, s)
        np.testing.assert_allclose(out[0][i], ref.filtered.mean, atol=TOL, rtol=0)
        np.testing.assert_allclose(out[1][i], RTS(ref).smoothed.mean, atol=TOL, rtol=0)
        np.testing.assert_allclose(out[2][i], ref.total_log_likelihood, atol=1e-8, rtol=0)


def test_grad_through_iterated_smoother_is_finite_difference(pendulum):
    """grad (reverse mode through lax.scan of iterations and both associative scans) of the
    last linearisation's log-likelihood wrt g equals a central difference (the default first
    trajectory; 12 steps, as compiling the gradient is what costs)."""
    steps, _, noise, prior = pendulum
    steps = jax.tree_util.tree_map(lambda a: a[:12], steps)

    def loss(g):
        out = iterated_parallel_smoother(PENDULUM, {"g": g}, noise, prior, steps, ITERATIONS)
        return out.filter.total_log_likelihood

    g0 = jnp.asarray(9.81)
    grad = float(jax.jit(jax.grad(loss))(g0))
    fl = jax.jit(loss)
    eps = 1e-5
    fd = float((fl(g0 + eps) - fl(g0 - eps)) / (2 * eps))
    assert abs(grad) > 1e-3
    np.testing.assert_allclose(grad, fd, rtol=1e-5)


# ---------------------------------------------------------------------------- refusals
@pytest.mark.parametrize("hook", ["prepare_update", "reset"])
def test_models_with_hooks_are_refused(pendulum, hook):
    steps, _, noise, prior = pendulum
    if hook == "prepare_update":
        model = StateSpaceModel(pendulum_f, pendulum_h, prepare_update=lambda p, xp, xq, row: row)
    else:
        model = StateSpaceModel(pendulum_f, pendulum_h,
                                reset=lambda p, b, row: (b, jnp.asarray(False)))
    with pytest.raises(ValueError, match=hook):
        iterated_parallel_smoother(model, PEND_PARAMS, noise, prior, steps, 2)
    with pytest.raises(ValueError, match="not a plain state-space model"):
        affine_model(model, PEND_PARAMS, noise, steps, jnp.zeros((steps.z.shape[0] + 1, 2)))


def test_biped_estimator_model_is_refused():
    """The thesis's estimator builds z_full from the last estimate (prepare_update): refused
    before anything is traced, so no data are needed to see it. jaxest's default estimator
    measures the IMU as it is (no hook), so it passes this check."""
    from jaxest.biped.estimator import EstimatorConfig, make_model
    from jaxest.core.parallel import _check_plain

    with pytest.raises(ValueError, match="prepare_update"):
        iterated_parallel_smoother(make_model(EstimatorConfig.thesis()), None, None, None, None)
    _check_plain(make_model(EstimatorConfig()))
