"""One-step theta method for continuous-time models (thesis eq. 2.14-2.22), differentiable.

For ``dx/dt = f_t(params, x, u, t)`` with ``u`` held over the step (eq. 2.16),

    x_{k+1} = x_k + dt * (theta * f_t(x_{k+1}, u_k, t_k + dt) + (1 - theta) * f_t(x_k, u_k, t_k))

theta = 0 is explicit Euler (eq. 2.21), 1/2 the trapezoidal rule, 1 implicit Euler. For
theta > 0 the step is implicit and is solved either by the thesis's fixed-point iteration
(eq. 2.17-2.18; converges only while ``theta * dt * |lambda| < 1`` for the Jacobian's
eigenvalues lambda, so it diverges on stiff stance contact) or by Newton's method with the
autodiff Jacobian (converges on stiff problems, one iteration for linear ones). Both stop when
``||x^{m+1} - x^m||_2 <= tol`` or after ``max_iter`` iterations and report what happened in a
:class:`ThetaInfo` (status values instead of exceptions, usable inside ``jit``).

``solver="linear"`` is the linearly implicit theta method (for theta = 1 the linearly
implicit, or Rosenbrock, Euler method): exactly one Newton iteration from x_k,

    x_{k+1} = x_k + (I - theta dt J(x_k))^{-1} dt f_t(x_k),   J = df/dx,

as stable as the implicit step on stiff linear(ised) dynamics and equal to it on linear
ones, with no loop and no line search: two evaluations of the model and its Jacobian per
step where Newton takes three to five. Its ``"implicit"`` linearisation is the Newton
solver's, taken at the point it returns (exact where that point solves eq. 2.16;
:attr:`ThetaInfo.residual` says how far it is from that), ``"unrolled"`` the exact
derivative of the one iteration. ``converged`` is True for every finite step (there is no
iteration to converge).

Program size. Newton's method runs as one ``while_loop`` that evaluates the residual and
its ``jacfwd`` once per trial point, the full Newton step and the line search's halvings
alike; a final step of length <= tol is applied without evaluating the model again, and
the implicit derivative reuses the Jacobian of the last point evaluated
(:func:`_implicit_point`). The compiled program therefore holds one copy of the model's
dynamics with its Jacobian (two for the unrolled linearly implicit step); the second
derivatives that a gradient through the filter needs are traced only where one is taken
(:func:`_jacobian_at`).

Linearisation. The thesis had to linearise explicit Euler even when it predicted with the
implicit step (eq. 3.20/3.21). Here the derivative of the step that is actually taken is
available, for any argument (state, inputs, params, t, dt):

- ``"implicit"`` (default): implicit-function theorem at the converged point,
  ``dx_{k+1} = (I - theta dt J(x_{k+1}))^{-1} (dG/dp) dp``; exact when the solve converged,
  costs one n x n solve, works in forward and reverse mode.
- ``"unrolled"``: autodiff through ``max_iter`` iterations (those after convergence leave the
  iterate unchanged); always runs all iterations.
- ``"explicit"``: the thesis's choice, eq. 3.21: the derivative of the explicit Euler step
  ``I + dt df/dx`` at x_k, whatever step the mean took.
"""

from __future__ import annotations

from functools import partial
from typing import Callable, Literal, NamedTuple

import jax
import jax.numpy as jnp

from jaxest.core.types import Array, PyTree

Solver = Literal["fixed_point", "newton", "linear"]
LinearizationMode = Literal["implicit", "unrolled", "explicit"]


class ThetaConfig(NamedTuple):
    """Static settings of the theta method (hashable; thesis table 2.1 for the simulator:
    theta=0.5, tol=1e-4, max_iter=5 with the fixed-point solver; table F.3: theta=0).

    line_search: Newton only; the number of step halvings tried per iteration when the full
    step does not lower the residual (0 = plain Newton). Contact laws that switch within a
    fraction of a millimetre make plain Newton cycle; backtracking restores convergence.

    confirm: Newton only; evaluate the model and its Jacobian once more at the point a final
    step (<= tol) reaches, and stop only there, as jaxest's solver did until 2026-12-25. By
    default that step is applied unevaluated (:func:`_newton`), which saves one pass in four
    on the biped; the returned point is the same, the Jacobian the implicit derivative uses
    is that of the point a step <= tol before it. The thesis's configuration keeps
    ``confirm=True``, so its estimates stay bit-identical to the earlier default's.
    """

    theta: float = 0.5
    solver: Solver = "newton"
    tol: float = 1e-10
    max_iter: int = 20
    linearization: LinearizationMode = "implicit"
    line_search: int = 4
    confirm: bool = False


def with_settings(cfg: ThetaConfig, theta: float | None = None,
                  solver: Solver | None = None) -> ThetaConfig:
    """``cfg`` with the theta parameter and/or the solver replaced where given (None keeps
    ``cfg``'s): the command line's ``--theta`` and ``--solver``."""
    return cfg._replace(theta=cfg.theta if theta is None else float(theta),
                        solver=cfg.solver if solver is None else solver)


class ThetaInfo(NamedTuple):
    """What one implicit step did (all scalars, stacked over time by the filter).

    iterations: () int32, iterations performed (0 for explicit Euler).
    converged:  () bool, last update norm <= tol (True for explicit Euler, and for every
                finite step of the linearly implicit solver).
    step_norm:  () float, length of the last (full, undamped) update.
    residual:   () float, ||G||_2, the defect of eq. 2.16 at the last point the solver
                evaluated: the returned point, or for Newton's method the one before it
                when the final step (<= tol) was applied unevaluated (then an upper bound,
                which that step shrinks quadratically).
    """

    iterations: Array
    converged: Array
    step_norm: Array
    residual: Array


def _blend(theta, f_new, f_old):
    """theta f(x_{k+1}) + (1 - theta) f(x_k); for implicit Euler (theta = 1, static) the old
    term, multiplied by exactly 0, is neither evaluated nor differentiated."""
    if theta == 1.0:
        return theta * f_new
    return theta * f_new + (1.0 - theta) * f_old()


def _old_rhs(f_t, cfg, params, x, u, t):
    """f(x_k), or None where implicit Euler does not use it."""
    return None if cfg.theta == 1.0 else f_t(params, x, u, t)


def _residual(f_t, theta, y, params, x, u, t, dt):
    """G(y) of eq. 2.16; zero at the solution."""
    rhs = _blend(theta, f_t(params, y, u, t + dt), lambda: f_t(params, x, u, t))
    return y - x - dt * rhs


def _iteration(f_t, cfg: ThetaConfig, params, x, u, t, dt, f0):
    """``advance(y_m, g_m) -> (y_{m+1}, norm, g_{m+1})`` for the configured solver, with
    ``g = G(y)`` the residual of eq. 2.16 carried from one iteration to the next (each
    Newton iteration evaluates the model once for its Jacobian and once at the new point,
    which the next iteration, the line search and the reported residual all reuse); ``norm``
    is the length of the full (undamped) update, the quantity compared with ``tol``. The
    fixed-point iteration carries ``g = None`` (it never needs it)."""
    theta = cfg.theta

    if cfg.solver == "fixed_point":

        def advance(y, g):  # eq. 2.18
            y_new = x + dt * _blend(theta, f_t(params, y, u, t + dt), lambda: f0)
            return y_new, jnp.linalg.norm(y_new - y), None

    elif cfg.solver in ("newton", "linear"):
        alphas = 0.5 ** jnp.arange(cfg.line_search + 1, dtype=x.dtype)

        def G(y_):
            rhs = _blend(theta, f_t(params, y_, u, t + dt), lambda: f0)
            return y_ - x - dt * rhs

        def advance(y, g):
            delta = -jnp.linalg.solve(jax.jacfwd(G)(y), g)
            y_full = y + delta
            g_full = G(y_full)
            if cfg.line_search == 0 or cfg.solver == "linear":
                return y_full, jnp.linalg.norm(delta), g_full
            # Backtracking only when the full step does not lower ||G||: then the first of
            # 1/2, 1/4, ... that does (else the last).
            g_norm = jnp.linalg.norm(g)

            def search(_):
                ys = y[None, :] + alphas[1:, None] * delta[None, :]
                gs = jax.vmap(G)(ys)
                ok = jnp.linalg.norm(gs, axis=-1) < g_norm
                i = jnp.where(jnp.any(ok), jnp.argmax(ok), alphas.shape[0] - 2)
                return ys[i], gs[i]

            y_new, g_new = jax.lax.cond(jnp.linalg.norm(g_full) < g_norm,
                                        lambda _: (y_full, g_full), search, None)
            return y_new, jnp.linalg.norm(delta), g_new

    else:
        raise ValueError(f"unknown theta solver {cfg.solver!r}: use 'fixed_point', 'newton' "
                         "or 'linear'")
    return advance


def _start(f_t, cfg: ThetaConfig, params, x, u, t, dt):
    """``(advance, g0)``: the iteration and the residual G(x^0) at x^0 = x_k, which is
    ``-dt * (theta f(x_k, t + dt) + (1 - theta) f(x_k, t))`` (None for the fixed-point
    iteration, which does not carry it)."""
    f0 = _old_rhs(f_t, cfg, params, x, u, t)
    advance = _iteration(f_t, cfg, params, x, u, t, dt, f0)
    if cfg.solver == "fixed_point":
        return advance, None
    return advance, -dt * _blend(cfg.theta, f_t(params, x, u, t + dt), lambda: f0)


def _residual_norm(f_t, cfg, g, y, params, x, u, t, dt):
    """||G(y)||_2 from the carried residual, or evaluated (fixed-point iteration)."""
    if g is None:
        g = _residual(f_t, cfg.theta, y, params, x, u, t, dt)
    return jnp.linalg.norm(g)


def _newton(f_t, cfg: ThetaConfig, params, x, u, t, dt):
    """Newton's method with backtracking (``solver="newton"``) as one ``while_loop`` that
    evaluates the residual G and its Jacobian ``J = dG/dy`` once per trial point: the program
    holds one copy of the model and its ``jacfwd``. For ``"linear"``, its first iteration,
    unrolled (two evaluations, no loop).

    Each pass evaluates (G, J) at the trial point. The first trial, x_k, is always taken; a
    later one is taken when it lowers ||G||, or when it is the last of the halvings
    (1, 1/2, ... of the Newton step). From a taken point the next Newton step is solved; when
    its length is <= tol it is applied without another evaluation and the solve stops (also
    at max_iter iterations or NaN; with ``cfg.confirm`` the point it reaches is evaluated
    first and the solve stops there), else the next trial starts from it. The final step's
    evaluation would only have confirmed convergence: it was one pass in four on the biped.
    The iterates are those of :func:`_iteration`'s Newton ``advance``.

    Returns ``(y, J, iterations, step norm, residual norm)``: J and the residual are those of
    the last point evaluated, which is the returned one unless the final step was applied
    unevaluated; then they belong to the point before it, a step <= tol away (the residual,
    which Newton's method shrinks quadratically, is then an upper bound of the returned
    point's).
    """
    f0 = _old_rhs(f_t, cfg, params, x, u, t)

    def value_and_jacobian(y):
        def G(y_):
            g = y_ - x - dt * _blend(cfg.theta, f_t(params, y_, u, t + dt), lambda: f0)
            return g, g

        J, g = jax.jacfwd(G, has_aux=True)(y)
        return g, J

    if cfg.solver == "linear":  # two passes, unrolled: no loop to run
        g, J = value_and_jacobian(x)
        delta = -jnp.linalg.solve(J, g)
        y = x + delta
        g, J = value_and_jacobian(y)
        return y, J, jnp.asarray(1, jnp.int32), jnp.linalg.norm(delta), jnp.linalg.norm(g)

    halvings = cfg.line_search
    alphas = 0.5 ** jnp.arange(halvings + 1, dtype=x.dtype)

    def body(state):
        y, g, J, g_norm, delta, delta_norm, trial, k, it, norm, _ = state
        g_t, J_t = value_and_jacobian(trial)
        g_t_norm = jnp.linalg.norm(g_t)
        take = (it < 0) | (g_t_norm < g_norm) | (k == halvings)
        pick = lambda new, old: jnp.where(take, new, old)  # noqa: E731
        y, g, J, g_norm = pick(trial, y), pick(g_t, g), pick(J_t, J), pick(g_t_norm, g_norm)
        it, norm = pick(it + 1, it), pick(delta_norm, norm)
        step = -jnp.linalg.solve(J, g)  # the next Newton step, from the point just taken
        step_norm = jnp.linalg.norm(step)
        delta, delta_norm = pick(step, delta), pick(step_norm, delta_norm)
        # a step within tol is applied unevaluated: converged (norm is its length)
        final = take & (it < cfg.max_iter) & (step_norm <= cfg.tol) & (not cfg.confirm)
        y, it, norm = jnp.where(final, y + step, y), jnp.where(final, it + 1, it), \
            jnp.where(final, step_norm, norm)
        done = take & ((it >= cfg.max_iter) | (norm <= cfg.tol) | jnp.isnan(norm))
        k = jnp.where(take, 0, k + 1)
        return (y, g, J, g_norm, delta, delta_norm, y + alphas[k] * delta, k, it, norm, done)

    inf = jnp.asarray(jnp.inf, x.dtype)
    n = x.shape[0]
    init = (x, jnp.zeros_like(x), jnp.zeros((n, n), x.dtype), inf, jnp.zeros_like(x), inf, x,
            jnp.asarray(0, jnp.int32), jnp.asarray(-1, jnp.int32), inf, jnp.asarray(False))
    y, _, J, g_norm, _, _, _, _, it, norm, _ = jax.lax.while_loop(lambda s: ~s[-1], body, init)
    return y, J, it, norm, g_norm


def _solve_while(f_t, cfg: ThetaConfig, params, x, u, t, dt):
    """Iterate from x^0 = x_k (eq. 2.17) until converged; returns (y, iterations, norm,
    residual norm)."""
    if cfg.solver in ("newton", "linear"):
        y, _, it, norm, res = _newton(f_t, cfg, params, x, u, t, dt)
        return y, it, norm, res
    advance, g0 = _start(f_t, cfg, params, x, u, t, dt)

    def cond(state):
        _, _, it, norm = state
        return (it < cfg.max_iter) & (norm > cfg.tol) & ~jnp.isnan(norm)

    def body(state):
        y, g, it, _ = state
        y_new, norm, g_new = advance(y, g)
        return y_new, g_new, it + 1, norm

    init = (x, g0, jnp.asarray(0, jnp.int32), jnp.asarray(jnp.inf, x.dtype))
    y, g, it, norm = jax.lax.while_loop(cond, body, init)
    return y, it, norm, _residual_norm(f_t, cfg, g, y, params, x, u, t, dt)


def _solve_unrolled(f_t, cfg: ThetaConfig, params, x, u, t, dt):
    """Fixed max_iter iterations, freezing the iterate once converged (differentiable)."""
    advance, g0 = _start(f_t, cfg, params, x, u, t, dt)

    def body(state, _):
        y, g, it, norm = state
        active = (norm > cfg.tol) & ~jnp.isnan(norm)
        y_new, new_norm, g_new = advance(y, g)
        keep = lambda new, old: jnp.where(active, new, old)  # noqa: E731
        return (keep(y_new, y), None if g is None else keep(g_new, g),
                it + active.astype(jnp.int32), keep(new_norm, norm)), None

    init = (x, g0, jnp.asarray(0, jnp.int32), jnp.asarray(jnp.inf, x.dtype))
    length = 1 if cfg.solver == "linear" else cfg.max_iter
    (y, g, it, norm), _ = jax.lax.scan(body, init, None, length=length)
    return y, it, norm, _residual_norm(f_t, cfg, g, y, params, x, u, t, dt)


def _solve_with_stats(f_t, cfg, params, x, u, t, dt):
    """The while-loop solve, returning ``(y, stats)`` with stats = (iterations, step norm,
    residual norm) as floats so that a custom derivative rule can give them zero tangents."""
    y, it, norm, res = _solve_while(f_t, cfg, params, x, u, t, dt)
    return y, jnp.stack([it.astype(y.dtype), norm, res])


def _jvp_nonzero(fun, primals, tangents):
    """jax.jvp of ``fun(*primals)`` over only the leaves whose tangent is not a symbolic zero
    (a Jacobian with respect to the state then never differentiates through params or u)."""
    is_zero = lambda t: isinstance(t, jax.custom_derivatives.SymbolicZero)  # noqa: E731
    p_leaves, treedef = jax.tree_util.tree_flatten(primals)
    t_leaves = jax.tree_util.tree_leaves(tangents, is_leaf=is_zero)
    idx = [i for i, t in enumerate(t_leaves) if not is_zero(t)]

    def restricted(*live):
        leaves = list(p_leaves)
        for i, a in zip(idx, live):
            leaves[i] = a
        return fun(*jax.tree_util.tree_unflatten(treedef, leaves))

    return jax.jvp(restricted, [p_leaves[i] for i in idx], [t_leaves[i] for i in idx])


@partial(jax.custom_jvp, nondiff_argnums=(0, 1))
def _implicit_point(f_t, theta, y, J, params, x, u, t, dt):
    """``y``, the solver's solution of G(y; params, x, u, t, dt) = 0 (eq. 2.16), as a function
    of the step's arguments, differentiated by the implicit function theorem:
    ``dy = -J^{-1} (dG/dp) dp`` with ``J = dG/dy``, which the solver passes in (its last
    Jacobian, at y or a final Newton step <= tol before it: no second ``jacfwd`` of the model
    in the program). ``y`` and ``J`` come in
    without derivatives of their own."""
    return y


def _implicit_point_jvp(f_t, theta, primals, tangents):
    y, J, *args = primals
    darg = tangents[2:]
    y = _implicit_point(f_t, theta, y, J, *args)  # differentiable again (second order)
    J = _jacobian_at(f_t, theta, y, J, *args)
    _, dG = _jvp_nonzero(lambda *p: _residual(f_t, theta, y, *p), tuple(args), tuple(darg))
    return y, -jnp.linalg.solve(J, dG)


_implicit_point.defjvp(_implicit_point_jvp, symbolic_zeros=True)


@partial(jax.custom_jvp, nondiff_argnums=(0, 1))
def _jacobian_at(f_t, theta, y, J, params, x, u, t, dt):
    """``J``, the solver's dG/dy at ``y``, as a function of y and the step's arguments: its
    derivative (the second derivatives of the model that a gradient of the filter's
    first-order output needs) is traced only where something differentiates it."""
    return J


def _jacobian_at_jvp(f_t, theta, primals, tangents):
    y, J, *args = primals
    dy, _, *darg = tangents

    def jacobian(y_, *p):
        return jax.jacfwd(lambda v: _residual(f_t, theta, v, *p))(y_)

    _, dJ = _jvp_nonzero(jacobian, (y, *args), (dy, *darg))
    return J, dJ


_jacobian_at.defjvp(_jacobian_at_jvp, symbolic_zeros=True)


@partial(jax.custom_jvp, nondiff_argnums=(0, 1))
def _solve_explicit_tangent(f_t, cfg, params, x, u, t, dt):
    return _solve_with_stats(f_t, cfg, params, x, u, t, dt)


def _solve_explicit_tangent_jvp(f_t, cfg, primals, tangents):
    y, stats = _solve_explicit_tangent(f_t, cfg, *primals)

    def euler(params, x, u, t, dt):  # eq. 2.21
        return x + dt * f_t(params, x, u, t)

    _, dy = _jvp_nonzero(euler, primals, tangents)
    return (y, stats), (dy, jnp.zeros_like(stats))


_solve_explicit_tangent.defjvp(_solve_explicit_tangent_jvp, symbolic_zeros=True)


def theta_step(
    f_t: Callable[..., Array],
    params: PyTree,
    x: Array,
    u: PyTree,
    t: Array,
    dt: Array,
    config: ThetaConfig = ThetaConfig(),
) -> tuple[Array, ThetaInfo]:
    """Advance ``dx/dt = f_t(params, x, u, t)`` by one theta-method step.

    x: (n,) state at time t [s]; dt: step length [s]; u held constant over the step.
    Returns ``(x_next (n,), ThetaInfo)``. Differentiable in every argument; which derivative
    is taken is ``config.linearization`` (see the module docstring).
    """
    x = jnp.asarray(x)
    if config.theta == 0.0:
        y = x + dt * f_t(params, x, u, t)
        zero = jnp.zeros((), x.dtype)
        info = ThetaInfo(jnp.asarray(0, jnp.int32), jnp.asarray(True), zero, zero)
        return y, info

    if config.linearization == "unrolled":
        y, it, norm, residual = _solve_unrolled(f_t, config, params, x, u, t, dt)
    elif config.linearization == "implicit":
        fixed = jax.lax.stop_gradient((params, x, u, t, dt))  # the solve is not differentiated
        if config.solver == "fixed_point":
            y, it, norm, residual = _solve_while(f_t, config, *fixed)
            J = jax.jacfwd(lambda v: _residual(f_t, config.theta, v, *fixed))(y)
        else:
            y, J, it, norm, residual = _newton(f_t, config, *fixed)
        y = _implicit_point(f_t, config.theta, y, J, params, x, u, t, dt)
    elif config.linearization == "explicit":
        y, stats = _solve_explicit_tangent(f_t, config, params, x, u, t, dt)
        stats = jax.lax.stop_gradient(stats)
        it, norm, residual = stats[0].astype(jnp.int32), stats[1], stats[2]
    else:
        raise ValueError(
            f"unknown linearization {config.linearization!r}: "
            "use 'implicit', 'unrolled' or 'explicit'"
        )
    residual = jax.lax.stop_gradient(residual)
    converged = jnp.all(jnp.isfinite(y)) if config.solver == "linear" else norm <= config.tol
    info = ThetaInfo(it, converged, jax.lax.stop_gradient(norm), residual)
    return y, info


def discretize(
    f_t: Callable[..., Array],
    config: ThetaConfig = ThetaConfig(),
    *,
    with_info: bool = False,
) -> Callable[..., PyTree]:
    """Turn a continuous-time model into a transition for :class:`StateSpaceModel`.

    Returns ``transition(params, x, u, t, dt) -> x_next`` or, with ``with_info=True``,
    ``-> (x_next, ThetaInfo)`` for a model built with ``transition_has_aux=True`` (the filter
    then reports iteration counts and convergence per step in ``FilterResult.aux``).
    """

    def transition(params, x, u, t, dt):
        y, info = theta_step(f_t, params, x, u, t, dt, config)
        return (y, info) if with_info else y

    return transition
