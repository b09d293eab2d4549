"""Small reference models for tests, benchmarks and the README: a linear-Gaussian system and a
nonlinear 6-state planar body on a regularised-friction contact (stiff, like the biped).

Each model comes with a simulator drawing ground truth and measurements, so every example is
self-contained: ``steps, truth = simulate_*(key, ...)``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxest.core.data import make_steps
from jaxest.core.model import StateSpaceModel
from jaxest.core.theta import ThetaConfig, discretize
from jaxest.core.types import Array, Gaussian, Noise


# --------------------------------------------------------------------------- linear system
class LinearParams(NamedTuple):
    """x_k = F x_{k-1} + B u_k + w,  z_k = H x_k + D u_k + v.

    F (n, n), B (n, p), H (m, n), D (m, p).
    """

    F: Array
    B: Array
    H: Array
    D: Array


def _linear_f(p: LinearParams, x, u, t, dt):
    return p.F @ x + p.B @ u


def _linear_h(p: LinearParams, x, u, t):
    return p.H @ x + p.D @ u


LINEAR_MODEL = StateSpaceModel(_linear_f, _linear_h)


def random_linear_system(key: Array, n: int = 4, m: int = 2, p: int = 1):
    """A random stable linear system with SPD Q, R. Returns ``(params, noise, prior)``."""
    k = jax.random.split(key, 7)
    Araw = jax.random.normal(k[0], (n, n))
    F = 0.95 * Araw / jnp.max(jnp.abs(jnp.linalg.eigvals(Araw)))
    B = jax.random.normal(k[1], (n, p))
    H = jax.random.normal(k[2], (m, n))
    D = 0.1 * jax.random.normal(k[3], (m, p))
    Lq = 0.3 * jax.random.normal(k[4], (n, n))
    Lr = 0.5 * jax.random.normal(k[5], (m, m))
    Q = Lq @ Lq.T + 0.05 * jnp.eye(n)
    R = Lr @ Lr.T + 0.1 * jnp.eye(m)
    prior = Gaussian(jax.random.normal(k[6], (n,)), 2.0 * jnp.eye(n))
    return LinearParams(F, B, H, D), Noise(Q, R), prior


def simulate_linear(key: Array, params: LinearParams, noise: Noise, prior: Gaussian, T: int):
    """Draw a trajectory of length T. Returns ``(steps, truth (T, n))`` (mask all True)."""
    n, m, p = params.F.shape[0], params.H.shape[0], params.B.shape[1]
    k0, kw, kv, ku = jax.random.split(key, 4)
    x0 = prior.mean + jnp.linalg.cholesky(prior.cov) @ jax.random.normal(k0, (n,))
    w = jax.random.normal(kw, (T, n)) @ jnp.linalg.cholesky(noise.Q).T
    v = jax.random.normal(kv, (T, m)) @ jnp.linalg.cholesky(noise.R).T
    u = jax.random.normal(ku, (T, p))

    def body(x, inp):
        w_k, v_k, u_k = inp
        x_new = params.F @ x + params.B @ u_k + w_k
        return x_new, (x_new, params.H @ x_new + params.D @ u_k + v_k)

    _, (xs, zs) = jax.lax.scan(body, x0, (w, v, u))
    return make_steps(zs, u=u, dt=0.002), xs


# --------------------------------------------------------------- nonlinear 6-state body
class BodyParams(NamedTuple):
    """A planar rigid body (pitch phi, height z, horizontal x and their rates) standing on one
    compliant contact point below its centre, with regularised Coulomb friction.

    mass [kg], inertia [kg m^2], lever [m] (contact point below the COM), stiffness [N/m],
    damping [N s/m], mu [-], v_eps [m/s] (friction regularisation width), g [m/s^2],
    kp [N m/rad], kd [N m s/rad] (a stabilising ankle-torque controller on the pitch).
    """

    mass: Array
    inertia: Array
    lever: Array
    stiffness: Array
    damping: Array
    mu: Array
    v_eps: Array
    g: Array
    kp: Array
    kd: Array


BODY_PARAMS = BodyParams(
    mass=jnp.asarray(60.0),
    inertia=jnp.asarray(10.0),
    lever=jnp.asarray(0.9),
    stiffness=jnp.asarray(2.0e5),
    damping=jnp.asarray(2.0e3),
    mu=jnp.asarray(0.8),
    v_eps=jnp.asarray(0.01),
    g=jnp.asarray(9.81),
    kp=jnp.asarray(2000.0),
    kd=jnp.asarray(200.0),
)


def body_dynamics(p: BodyParams, x: Array, u: Array, t: Array) -> Array:
    """dx/dt for x = (phi, z, x, dphi, dz, dx) (6,); u = (F_x, F_z) (2,) external force [N].

    The contact point sits ``lever`` below the COM along the body axis; its penetration drives
    a smooth unilateral spring-damper (softplus), its slip velocity an arctan friction law.
    In stance the friction's velocity derivative is ``-mu m g / v_eps * 2/pi`` ~ -3e4 1/s.
    """
    phi, z, xh, dphi, dz, dxh = x
    cz = z - p.lever * jnp.cos(phi)  # contact point height
    dcz = dz + p.lever * jnp.sin(phi) * dphi
    dcx = dxh - p.lever * jnp.cos(phi) * dphi  # contact point slip velocity
    pen = -cz
    soft = jax.nn.softplus(pen / 1e-4) * 1e-4
    Fn = p.stiffness * soft + p.damping * jax.nn.sigmoid(pen / 1e-4) * (-dcz)
    Ft = -p.mu * Fn * (2.0 / jnp.pi) * jnp.arctan(dcx / p.v_eps)
    Fx = Ft + u[0]
    Fz = Fn - p.mass * p.g + u[1]
    # generalised force on phi: contact forces on the lever (contact point at
    # (-lever sin phi, -lever cos phi) from the COM) plus a stabilising ankle torque
    M = -p.lever * jnp.cos(phi) * Ft + p.lever * jnp.sin(phi) * Fn
    M = M - p.kp * phi - p.kd * dphi
    return jnp.stack([dphi, dz, dxh, M / p.inertia, Fz / p.mass, Fx / p.mass])


def body_model(config: ThetaConfig = ThetaConfig(), *, with_info: bool = False):
    """The body as a :class:`StateSpaceModel` measuring (phi, dphi, dz, dx) (an IMU-like set).

    The transition is the theta-method discretisation of :func:`body_dynamics`.
    """

    def h(p, x, u, t):
        return x[jnp.array([0, 3, 4, 5])]

    return StateSpaceModel(
        discretize(body_dynamics, config, with_info=with_info), h, transition_has_aux=with_info
    )


def body_equilibrium(p: BodyParams = BODY_PARAMS) -> Array:
    """Standing state (6,): upright at the height where the spring carries the weight."""
    pen = jnp.asarray(p.mass * p.g / p.stiffness)
    for _ in range(50):  # Newton on k * softplus(pen / s) * s = m g
        s = 1e-4
        r = p.stiffness * jax.nn.softplus(pen / s) * s - p.mass * p.g
        pen = pen - r / (p.stiffness * jax.nn.sigmoid(pen / s))
    return jnp.array([0.0, p.lever - pen, 0.0, 0.0, 0.0, 0.0])


_FINE = ThetaConfig(theta=1.0, solver="newton", tol=1e-12, max_iter=30)


@jax.jit
def _body_truth(p: BodyParams, forces: Array, dt: Array) -> Array:
    """(T, 6) trajectory from rest under (T, 2) forces: implicit Euler, 4 substeps a step."""
    sub = 4
    step_fine = discretize(body_dynamics, _FINE)

    def body(x, u):
        def inner(x_, _):
            return step_fine(p, x_, u, 0.0, dt / sub), None

        x, _ = jax.lax.scan(inner, x, None, length=sub)
        return x, x

    _, xs = jax.lax.scan(body, body_equilibrium(p), forces)
    return xs


def rate_mask(T: int, loop_hz: float = 500.0, sensor_hz: float = 200.0) -> Array:
    """(T,) bool: True at the loop steps that receive a sample of a slower sensor.

    A sample at time j / sensor_hz belongs to the last loop step at or before it (the rule of
    the log format), e.g. a 200 Hz IMU in a 500 Hz loop fills 2 of every 5 steps.
    """
    j = jnp.arange(int(T * sensor_hz / loop_hz) + 2)
    k = jnp.floor(j * loop_hz / sensor_hz + 1e-9).astype(jnp.int32)
    return jnp.zeros((T,), bool).at[k].set(True, mode="drop")


def simulate_body(
    key: Array,
    T: int = 1000,
    dt: float = 0.002,
    p: BodyParams = BODY_PARAMS,
    meas_std: Array = jnp.array([0.01, 0.05, 0.05, 0.05]),
    every: int = 1,
    mask: Array | None = None,
):
    """Simulate the body under random pushes with a finely sub-stepped implicit integrator.

    Measurements arrive every ``every`` steps, or where the (T,) ``mask`` is True (others
    masked). Returns ``(steps, truth (T, 6), noise)`` where ``noise`` is a reasonable filter
    tuning for these data.
    """
    kf, kv = jax.random.split(key)
    forces = 30.0 * jax.random.normal(kf, (T, 2))
    forces = jnp.cumsum(forces, axis=0) * 0.02  # slowly varying push
    xs = _body_truth(p, forces, jnp.asarray(dt))
    z = xs[:, jnp.array([0, 3, 4, 5])] + meas_std * jax.random.normal(kv, (T, 4))
    rows = (jnp.arange(T) % every == 0) if mask is None else jnp.asarray(mask, bool)
    mask = jnp.broadcast_to(rows[:, None], z.shape)
    steps = make_steps(z, mask=mask, u=forces, dt=dt)
    noise = Noise(Q=jnp.diag(jnp.array([1e-8, 1e-8, 1e-8, 1e-3, 1e-3, 1e-3])),
                  R=jnp.diag(meas_std**2))
    return steps, xs, noise
