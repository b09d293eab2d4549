"""The theta method (eq. 2.14-2.19): stiffness, solvers, and the derivative of the step taken."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxest.core import ThetaConfig, theta_step

LAM = -3.5e4  # the stance friction's velocity Jacobian the brief quotes [1/s]
DT = 0.002    # the 500 Hz control step [s]


def linear_rhs(p, x, u, t):
    return p * x + u


def pendulum_rhs(p, x, u, t):
    return jnp.stack([x[1], -p * jnp.sin(x[0]) - 0.1 * x[1] + u])


def run(cfg, steps=20, x0=1.0):
    step = jax.jit(lambda x: theta_step(linear_rhs, jnp.asarray(LAM), x, 0.0, 0.0, DT, cfg))
    x = jnp.array([x0])
    infos = []
    for _ in range(steps):
        x, info = step(x)
        infos.append(info)
    return float(x[0]), infos


def test_explicit_euler_diverges_on_stiff_contact():
    x, _ = run(ThetaConfig(theta=0.0), steps=10)
    assert abs(x) > 1e15  # |1 + dt lambda| = 69 per step


def test_fixed_point_iteration_fails_to_converge_in_stance():
    _, infos = run(ThetaConfig(theta=0.5, solver="fixed_point", tol=1e-4, max_iter=5), steps=1)
    assert not bool(infos[0].converged)
    assert int(infos[0].iterations) == 5
    assert float(infos[0].step_norm) > 1e4  # contraction factor theta dt |lambda| = 35


@pytest.mark.parametrize("theta,amp", [(0.5, (1 + DT * LAM / 2) / (1 - DT * LAM / 2)),
                                       (1.0, 1 / (1 - DT * LAM))])
def test_newton_converges_and_is_stable(theta, amp):
    x, infos = run(ThetaConfig(theta=theta, solver="newton", tol=1e-12), steps=20)
    assert all(bool(i.converged) for i in infos)
    assert max(int(i.iterations) for i in infos) <= 2  # linear problem: one step + check
    np.testing.assert_allclose(x, amp**20, rtol=1e-9)


def test_fixed_point_converges_on_non_stiff_model_with_thesis_settings():
    cfg = ThetaConfig(theta=0.5, solver="fixed_point", tol=1e-4, max_iter=5)
    y, info = theta_step(pendulum_rhs, jnp.asarray(9.81), jnp.array([0.5, 0.0]), 0.0, 0.0,
                         DT, cfg)
    assert bool(info.converged) and int(info.iterations) <= 3
    ref, _ = theta_step(pendulum_rhs, jnp.asarray(9.81), jnp.array([0.5, 0.0]), 0.0, 0.0, DT,
                        ThetaConfig(theta=0.5, tol=1e-14))
    np.testing.assert_allclose(y, ref, atol=1e-6)  # stopped at tol = 1e-4 on the update


@pytest.mark.parametrize("linearization", ["implicit", "unrolled"])
@pytest.mark.parametrize("theta", [0.5, 1.0])
def test_derivative_of_the_implicit_step_matches_finite_differences(theta, linearization):
    cfg = ThetaConfig(theta=theta, tol=1e-14, max_iter=50, linearization=linearization)
    dt = 0.05  # a large step so that the implicit and explicit derivatives differ clearly

    def step(p, x, u):
        return theta_step(pendulum_rhs, p, x, u, 0.0, dt, cfg)[0]

    p, x, u = jnp.asarray(9.81), jnp.array([0.7, -0.4]), jnp.asarray(0.3)
    jp, jx, ju = jax.jacfwd(step, argnums=(0, 1, 2))(p, x, u)
    eps = 1e-6
    fd_x = np.stack([(step(p, x + eps * e, u) - step(p, x - eps * e, u)) / (2 * eps)
                     for e in jnp.eye(2)], axis=1)
    fd_p = (step(p + eps, x, u) - step(p - eps, x, u)) / (2 * eps)
    fd_u = (step(p, x, u + eps) - step(p, x, u - eps)) / (2 * eps)
    np.testing.assert_allclose(jx, fd_x, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(jp, fd_p, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(ju, fd_u, rtol=1e-7, atol=1e-9)
    # reverse mode gives the same
    gx = jax.grad(lambda x_: step(p, x_, u)[0])(x)
    np.testing.assert_allclose(gx, jx[0], rtol=1e-10)
    # and it is not the thesis's explicit-Euler linearisation (eq. 3.21)
    explicit = np.eye(2) + dt * np.asarray(jax.jacfwd(pendulum_rhs, argnums=1)(p, x, u, 0.0))
    assert np.max(np.abs(np.asarray(jx) - explicit)) > 1e-3


def test_explicit_linearization_reproduces_eq_3_21():
    cfg = ThetaConfig(theta=1.0, tol=1e-14, linearization="explicit")
    p, x, u = jnp.asarray(9.81), jnp.array([0.7, -0.4]), jnp.asarray(0.3)
    A = jax.jacfwd(lambda x_: theta_step(pendulum_rhs, p, x_, u, 0.0, 0.05, cfg)[0])(x)
    J = jax.jacfwd(pendulum_rhs, argnums=1)(p, x, u, 0.0)
    np.testing.assert_allclose(A, np.eye(2) + 0.05 * np.asarray(J), rtol=1e-14)
    y, _ = theta_step(pendulum_rhs, p, x, u, 0.0, 0.05, cfg)
    y_impl, _ = theta_step(pendulum_rhs, p, x, u, 0.0, 0.05, cfg._replace(linearization="implicit"))
    np.testing.assert_allclose(y, y_impl, rtol=1e-14)  # same mean, different linearisation


def test_vmap_over_steps_with_different_iteration_counts():
    cfg = ThetaConfig(theta=1.0, tol=1e-12)
    xs = jnp.array([[0.1, 0.0], [2.5, 3.0], [-1.0, 0.5]])
    f = jax.vmap(lambda x: theta_step(pendulum_rhs, jnp.asarray(9.81), x, 0.0, 0.0, 0.05, cfg))
    ys, infos = jax.jit(f)(xs)
    for x, y in zip(xs, ys):
        y1, _ = theta_step(pendulum_rhs, jnp.asarray(9.81), x, 0.0, 0.0, 0.05, cfg)
        np.testing.assert_allclose(y, y1, rtol=1e-12)
    assert bool(jnp.all(infos.converged))


@pytest.mark.parametrize("theta,amp", [(0.5, (1 + DT * LAM / 2) / (1 - DT * LAM / 2)),
                                       (1.0, 1 / (1 - DT * LAM))])
def test_linearly_implicit_step_equals_the_implicit_step_on_linear_stiff_dynamics(theta, amp):
    x, infos = run(ThetaConfig(theta=theta, solver="linear"), steps=20)
    np.testing.assert_allclose(x, amp**20, rtol=1e-9)  # as stable as the implicit step
    assert all(int(i.iterations) == 1 and float(i.residual) < 1e-12 for i in infos)


@pytest.mark.parametrize("theta", [0.5, 1.0])
def test_linearly_implicit_step_and_its_derivatives(theta):
    """One Newton iteration from x_k; 'unrolled' is the exact derivative of that step,
    'implicit' the implicit function theorem's at the point it returns (Newton's rule)."""
    dt = 0.05
    cfg = ThetaConfig(theta=theta, solver="linear")
    p, x, u = jnp.asarray(9.81), jnp.array([0.7, -0.4]), jnp.asarray(0.3)
    J = lambda y: np.asarray(jax.jacfwd(pendulum_rhs, argnums=1)(p, y, u, 0.0))  # noqa: E731
    f = lambda y: np.asarray(pendulum_rhs(p, y, u, 0.0))  # noqa: E731
    y, info = theta_step(pendulum_rhs, p, x, u, 0.0, dt, cfg)
    np.testing.assert_allclose(y, x + np.linalg.solve(np.eye(2) - theta * dt * J(x), dt * f(x)),
                               rtol=1e-14)
    assert int(info.iterations) == 1 and bool(info.converged) and float(info.residual) > 1e-6
    newton, _ = theta_step(pendulum_rhs, p, x, u, 0.0, dt, ThetaConfig(theta=theta, tol=1e-14))
    assert 1e-6 < float(jnp.max(jnp.abs(y - newton))) < 1e-3  # a first-order method, O(dt^2)

    def step(p, x, u, lin):
        return theta_step(pendulum_rhs, p, x, u, 0.0, dt, cfg._replace(linearization=lin))[0]

    eps = 1e-6
    fd_x = np.stack([(step(p, x + eps * e, u, "unrolled") - step(p, x - eps * e, u, "unrolled"))
                     / (2 * eps) for e in jnp.eye(2)], axis=1)
    jx = jax.jacfwd(step, argnums=1)(p, x, u, "unrolled")
    np.testing.assert_allclose(jx, fd_x, rtol=1e-7, atol=1e-9)
    jx = jax.jacfwd(step, argnums=1)(p, x, u, "implicit")
    ift = np.linalg.solve(np.eye(2) - theta * dt * J(np.asarray(y)),
                          np.eye(2) + (1 - theta) * dt * J(x))
    np.testing.assert_allclose(jx, ift, rtol=1e-12)
    np.testing.assert_allclose(jx, fd_x, rtol=5e-2, atol=1e-3)  # close to the step's own
    gx = jax.grad(lambda x_: step(p, x_, u, "implicit")[0])(x)  # reverse mode agrees
    np.testing.assert_allclose(gx, jx[0], rtol=1e-12)


def sharp_rhs(p, x, u, t):
    """A contact-like law switching within 1/40 of a unit: plain Newton cycles on it."""
    return jnp.stack([-p * jnp.arctan(40.0 * (x[0] - u)) + x[1], -x[0]])


SHARP = (jnp.asarray(200.0), jnp.array([0.6, 0.1]), jnp.asarray(0.0))


def test_newton_with_backtracking_converges_where_plain_newton_cycles():
    p, x, u = SHARP
    cfg = ThetaConfig(theta=1.0, tol=1e-13, max_iter=40)
    y, info = theta_step(sharp_rhs, p, x, u, 0.0, 0.05, cfg)
    assert bool(info.converged) and float(info.residual) < 1e-15
    _, plain = theta_step(sharp_rhs, p, x, u, 0.0, 0.05, cfg._replace(line_search=0))
    assert not bool(plain.converged) and int(plain.iterations) == 40
    # the one-loop solver takes the iterates of the plain iteration (``unrolled`` runs it):
    # the same point, iteration count, step and residual
    for c in (cfg, cfg._replace(line_search=0)):
        y1, i1 = theta_step(sharp_rhs, p, x, u, 0.0, 0.05, c)
        y2, i2 = theta_step(sharp_rhs, p, x, u, 0.0, 0.05, c._replace(linearization="unrolled"))
        np.testing.assert_allclose(y1, y2, rtol=1e-13, atol=1e-15)
        assert int(i1.iterations) == int(i2.iterations)
        np.testing.assert_allclose([i1.step_norm, i1.residual], [i2.step_norm, i2.residual],
                                   rtol=1e-6, atol=1e-15)


def test_newton_evaluates_the_model_once_per_iteration():
    """The final Newton step (<= tol) is applied without evaluating the model at its end
    point: a solve of k iterations runs k passes of the model and its Jacobian (it ran k + 1,
    the last only confirming convergence), and returns the same point as the iteration that
    evaluates it."""
    calls = []

    def counted(p, x, u, t):
        jax.debug.callback(lambda v: calls.append(np.asarray(v)), x)
        return pendulum_rhs(p, x, u, t)

    args = (jnp.asarray(9.81), jnp.array([0.9, -2.0]), 0.0, 0.0, 0.05)
    for theta in (0.5, 1.0):
        cfg = ThetaConfig(theta=theta, tol=1e-12)
        calls.clear()
        y, info = jax.jit(lambda *a: theta_step(counted, *a, cfg))(*args)
        jax.effects_barrier()
        it = int(info.iterations)
        assert it >= 3 and bool(info.converged) and float(info.step_norm) <= 1e-12
        # theta < 1 evaluates f(x_k) once more, outside the loop
        assert len(calls) == it + (theta < 1.0), (theta, it, len(calls))
        y_ref, info_ref = theta_step(pendulum_rhs, *args, cfg._replace(linearization="unrolled"))
        assert int(info_ref.iterations) == it
        np.testing.assert_allclose(y, y_ref, rtol=0, atol=1e-15)
        # the residual reported is that of the point before the final step: an upper bound
        assert float(info.residual) >= float(info_ref.residual)
        calls.clear()  # confirm=True (the thesis's configuration): that point is evaluated
        y_c, info_c = jax.jit(lambda *a: theta_step(counted, *a, cfg._replace(confirm=True)))(
            *args)
        jax.effects_barrier()
        assert int(info_c.iterations) == it and len(calls) >= it + 1 + (theta < 1.0)
        np.testing.assert_array_equal(y_c, y)


@pytest.mark.parametrize("theta", [0.5, 1.0])
def test_second_derivatives_of_the_implicit_step_match_finite_differences(theta):
    """The filter's gradient differentiates A = dy/dx again: the derivative of the solver's
    reused Jacobian (``_jacobian_at``) in forward and reverse mode, against central
    differences of the first derivative."""
    cfg = ThetaConfig(theta=theta, tol=1e-14, max_iter=50)
    p, x, u = SHARP
    x = jnp.array([0.03, 0.1])  # near the switch, where the curvature is large

    def A(p, x, u):
        return jax.jacfwd(lambda x_: theta_step(sharp_rhs, p, x_, u, 0.0, 0.002, cfg)[0])(x)

    eps = 1e-6
    fd_p = (A(p + eps, x, u) - A(p - eps, x, u)) / (2 * eps)
    fd_x = np.stack([(A(p, x + eps * e, u) - A(p, x - eps * e, u)) / (2 * eps)
                     for e in jnp.eye(2)], axis=-1)
    dp, dx = jax.jacfwd(A, argnums=(0, 1))(p, x, u)
    np.testing.assert_allclose(dp, fd_p, rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(dx, fd_x, rtol=1e-6, atol=1e-8)
    assert np.max(np.abs(dx)) > 1e-2  # a real second derivative, not zero
    w = jnp.array([[1.0, -2.0], [0.5, 3.0]])
    gp, gx = jax.grad(lambda p_, x_: jnp.sum(w * A(p_, x_, u)), argnums=(0, 1))(p, x)
    np.testing.assert_allclose(gp, np.sum(np.asarray(w) * fd_p), rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(gx, np.einsum("ij,ijk->k", w, fd_x), rtol=1e-6, atol=1e-8)


@pytest.mark.parametrize("solver,traced", [("newton", 2), ("linear", 3)])
def test_the_step_and_its_jacobian_trace_the_model_once_per_call_site(solver, traced):
    """What keeps the filter's program small: Newton's loop evaluates the model with its
    Jacobian at one call site, and the implicit derivative reuses that Jacobian (the
    previous solver traced the model five times: the first residual, the loop's jacfwd and
    residual, the line search, and the derivative's own jacfwd); the unrolled linearly
    implicit step evaluates it at x_k and at the point it returns."""
    calls = []

    def counted(p, x, u, t):
        calls.append(1)
        return sharp_rhs(p, x, u, t)

    p, x, u = SHARP
    cfg = ThetaConfig(theta=1.0, solver=solver)
    jax.make_jaxpr(jax.jacfwd(lambda x_: theta_step(counted, p, x_, u, 0.0, 0.01, cfg)[0]))(x)
    assert len(calls) == traced  # (G, jacfwd G) per evaluation, and dG/dp at the solution
