"""The simulator's 3-D single rigid body (:mod:`jaxest.sim.simulate`): its kinematics, the
ground contact, the equations of motion (:func:`state_derivative`) and the exact
transformation of its state at a stance switch.

Independent of the estimator's planar models (:mod:`jaxest.biped.dynamics`): one 3-D body with
both planes coupled and eight sole-corner contacts with 2-D friction. Only the contact *law*
of the thesis (:func:`jaxest.biped.contact.normal_force`,
:func:`~jaxest.biped.contact.friction_coefficient`) is shared.

Model
-----
Generalised coordinates q = (phi_V, phi_S, x, y, z) (5 DOF) and speeds dq: the inclination of
the planning frame T in I in LOG_FORMAT's convention and the position of T's origin in I.
T's orientation is ``A_IT = incl(phi_V, phi_S, 0)`` where ``incl(a_V, a_S, psi)`` is the
rotation whose z axis is n = (tan a_S, tan a_V, 1)/|.| (so atan2(n_y, n_z) = a_V and
atan2(n_x, n_z) = a_S exactly) and whose x axis has heading psi (atan2(R_10, R_00) = psi).
T's yaw in I is held at zero (I turns with T at switches; the yaw moment balance is replaced
by this ideal constraint, i.e. the feet never spin about z).

The robot is one rigid body of mass m and central inertia diag(theta_V, theta_S, theta_z) in
the upper-body frame B. Its configuration relative to T is prescribed by the plan (kinematic
inputs, as in the thesis):

* COM:   r_C = r_T + A_IT c(t), c = the planned COM in T;
* body:  A_IB = incl(phi_V + beta_V(t), phi_S + beta_S(t), psi_torso(t)) (planned torso tilt
  added per plane, planned torso yaw); the IMU frame is B, at the COM;
* feet:  node E = r_T + A_IT e(t) (planned node incl. height correction), sole frame
  A_IE = incl(phi_V + alpha_rV(t), phi_S + alpha_rS(t), psi_r(t)) (controller tilt, planned
  foot yaw); the four sole corners E + A_IE (-l1|l2, -b2|b1, 0) (right) and
  F + A_IF (-l1|l2, -b1|b2, 0) (left); sensor points K = E + A_IE (u, v, w),
  L = F + A_IF (u, -v, w).

Equations of motion: projected Newton-Euler (Jourdain), with J_T = dr_C/dq, J_R = d omega/d dq
(omega = body angular velocity in I), gamma_T, gamma_R the accelerations at ddq = 0 (all from
forward-mode autodiff of the position-level functions along (dq, d/dt)),
Theta = A_IB diag(theta) A_IB^T:

    [m J_T^T J_T + J_R^T Theta J_R] ddq =
        J_T^T (F - m gamma_T) + J_R^T (M_C - Theta gamma_R - omega x Theta omega),
    F   = (0, 0, -m g) + sum_j f_j + F_ext(t),     M_C = sum_j (p_j - r_C) x f_j.

Inputs are held over a plan step (2 ms) as a Taylor expansion from the step's plan sample
(c + dc tau + ddc tau^2/2, feet e + de tau, alpha + dalpha tau, ...), so that positions,
velocities and accelerations are consistent within the step; F_ext and the time dependence of
the board are evaluated at the exact sub-step time.

Contact (each of the 8 corners): gap g_N = p_z - h(p_x, p_y) (h: ground height field, a C1
box for the board), dg_N = dp_z - grad h . dp_xy, normal force (vertical)
f_N = contact.normal_force(g_N, dg_N) (thesis C1 law, table F.2), tangential force in the
ground plane f_T = mu(|v|_eps) f_N v/|v|_eps with v = dp_xy, |v|_eps = sqrt(|v|^2 + eps^2),
eps = 1e-6 m/s, mu = contact.friction_coefficient(..., exact=True), i.e. eq. C.42
-(2 mu0/pi) arctan(kappa |v|) with mu0 = 1, kappa = 1000 s/m (the closed form rather than the
estimator's truncated series C.55, which differs by < 1e-3 in mu): isotropic regularised
Coulomb friction along the slip direction, no stiction state.

The state derivative is differentiable; for Newton's method in the implicit step its
iteration matrix uses a forward-difference state Jacobian (:func:`state_derivative`).

Stance switch (plan sample with ``switch``): T'' = T' moved by the planned shift Delta (in T')
and turned by dpsi about its z axis; I'' = I' turned by dpsi about z. The state is transformed
exactly: r'' = Rz(-dpsi)(r' + A_IT' Delta), v'' = Rz(-dpsi)(v' + dA_IT'/dt Delta),
n'' = Rz(-dpsi) n' for T's z axis (angles and rates from n''), T's yaw in I'' reset to zero
(error O(phi^2 dpsi)). The logged switch_shift is the exact (A_IT' Delta)_xy; its z part
(sub-millimetre, from the tilt) cannot be expressed in LOG_FORMAT and is reported in
``info["switch_dz"]``; likewise the velocity term dA_IT'/dt Delta (``info["switch_dv"]``).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jaxest  # noqa: F401  (enables jax_enable_x64 before any array is created)
import jax
import jax.numpy as jnp

from jaxest.biped import contact as _contact
from jaxest.biped.params import ContactParams, RobotParams

Array = Any

THETA_Z = 2.0
"""[kg m^2] yaw inertia of the single body (not in table F.1). A 61 kg, 1.8 m humanoid has a
central yaw inertia of roughly 1.5-2.5 kg m^2 (trunk ~0.35 x 0.25 m plus arms and legs close to
the axis), a fifth of the roll/pitch inertia theta_V = theta_S = 10.66 kg m^2. With the yaw
constrained it only enters through the gyroscopic and tilted-axis coupling terms."""

FRICTION_EPS = 1e-6  # [m/s] smoothing of |v| in the friction direction


class TruthParams(NamedTuple):
    """Parameters of the simulated (true) robot: table F.1, F.2 and theta_z [kg m^2]."""

    robot: RobotParams
    contact: ContactParams
    theta_z: Array = THETA_Z


# ----------------------------------------------------------------------------------------------
# Rotations
# ----------------------------------------------------------------------------------------------
def incl_rotation(a_V: Array, a_S: Array, psi: Array) -> Array:
    """Rotation (3, 3) with z axis n = (tan a_S, tan a_V, 1)/|.| and x-axis heading psi.

    atan2(n_y, n_z) = a_V, atan2(n_x, n_z) = a_S (LOG_FORMAT's inclination convention) and
    atan2(R_10, R_00) = psi, for |a_V|, |a_S| < pi/2.
    """
    n = jnp.stack([jnp.tan(a_S), jnp.tan(a_V), jnp.ones_like(a_V)])
    n = n / jnp.linalg.norm(n)
    h = jnp.stack([jnp.cos(psi), jnp.sin(psi), jnp.zeros_like(psi)])
    x = h - (h @ n) / n[2] * jnp.array([0.0, 0.0, 1.0])
    x = x / jnp.linalg.norm(x)
    y = jnp.cross(n, x)
    return jnp.stack([x, y, n], axis=-1)


def _rz(psi: Array) -> Array:
    c, s = jnp.cos(psi), jnp.sin(psi)
    o, z = jnp.ones_like(c), jnp.zeros_like(c)
    return jnp.stack([jnp.stack([c, -s, z]), jnp.stack([s, c, z]), jnp.stack([z, z, o])])


def _vee(W: Array) -> Array:
    """Axial vector of the skew part of W."""
    return 0.5 * jnp.stack([W[2, 1] - W[1, 2], W[0, 2] - W[2, 0], W[1, 0] - W[0, 1]])


def _incl_of(n: Array) -> Array:
    return jnp.stack([jnp.arctan2(n[1], n[2]), jnp.arctan2(n[0], n[2])])


# ----------------------------------------------------------------------------------------------
# Per-step inputs and kinematics
# ----------------------------------------------------------------------------------------------
class StepInput(NamedTuple):
    """Inputs of one plan step (all in the current T unless noted), held as a Taylor expansion.

    c, dc, ddc (3,): COM; beta, dbeta, ddbeta (2,): torso tilt (V, S); yaw, dyaw, ddyaw: torso
    yaw; eR, deR, eL, deL (3,): foot nodes incl. height corrections; yR, dyR, yL, dyL: foot yaw;
    alpha, dalpha (4,): (rV, lV, rS, lS); t0: step start [s]; push (5,): (t_p, D, Fx, Fy, Fz) in
    I; board (4,): (height, x0, length, edge) in the initial I; yaw_I: heading of I in the
    initial I [rad].
    """

    c: Array
    dc: Array
    ddc: Array
    beta: Array
    dbeta: Array
    ddbeta: Array
    yaw: Array
    dyaw: Array
    ddyaw: Array
    eR: Array
    deR: Array
    eL: Array
    deL: Array
    yR: Array
    dyR: Array
    yL: Array
    dyL: Array
    alpha: Array
    dalpha: Array
    t0: Array
    push: Array
    board: Array
    yaw_I: Array


def _corner_offsets(robot: RobotParams) -> Array:
    """(8, 3) sole corners in the foot frames: right (A side) 4, then left 4."""
    l1, l2, b1, b2 = robot.l1, robot.l2, robot.b1, robot.b2
    z = jnp.zeros_like(l1)
    right = [(-l1, -b2), (-l1, b1), (l2, -b2), (l2, b1)]
    left = [(-l1, -b1), (-l1, b2), (l2, -b1), (l2, b2)]
    return jnp.stack([jnp.stack([a, b, z]) for a, b in right + left])


class _Pos(NamedTuple):
    r_C: Array  # (3,)
    R_IB: Array  # (3, 3)
    R_IT: Array  # (3, 3)
    pts: Array  # (8, 3) sole corners
    K: Array  # (3,)
    L: Array  # (3,)


def _body(q: Array, tau: Array, u: StepInput) -> tuple[Array, Array, Array]:
    """(r_C (3,), A_IB (3, 3), A_IT (3, 3)) at tau [s] into the step."""
    phV, phS, rT = q[0], q[1], q[2:5]
    R_IT = incl_rotation(phV, phS, jnp.zeros_like(phV))
    c = u.c + u.dc * tau + 0.5 * u.ddc * tau**2
    beta = u.beta + u.dbeta * tau + 0.5 * u.ddbeta * tau**2
    yaw = u.yaw + u.dyaw * tau + 0.5 * u.ddyaw * tau**2
    R_IB = incl_rotation(phV + beta[0], phS + beta[1], yaw)
    return rT + R_IT @ c, R_IB, R_IT


def _feet(q: Array, tau: Array, u: StepInput, robot: RobotParams) -> tuple[Array, Array, Array]:
    """(sole corners (8, 3), K (3,), L (3,)) in I at tau [s] into the step."""
    phV, phS, rT = q[0], q[1], q[2:5]
    R_IT = incl_rotation(phV, phS, jnp.zeros_like(phV))
    a = u.alpha + u.dalpha * tau
    E = rT + R_IT @ (u.eR + u.deR * tau)
    F = rT + R_IT @ (u.eL + u.deL * tau)
    R_E = incl_rotation(phV + a[0], phS + a[2], u.yR + u.dyR * tau)
    R_F = incl_rotation(phV + a[1], phS + a[3], u.yL + u.dyL * tau)
    o = _corner_offsets(robot)
    pts = jnp.concatenate([E + o[:4] @ R_E.T, F + o[4:] @ R_F.T])
    K = E + R_E @ jnp.stack([robot.u, robot.v, robot.w])
    L = F + R_F @ jnp.stack([robot.u, -robot.v, robot.w])
    return pts, K, L


def ground_height(p_xy: Array, u: StepInput) -> Array:
    """Ground height [m] under points p_xy (..., 2) given in the current I (C1 board box)."""
    H, x0, Lb, e = u.board[0], u.board[1], u.board[2], u.board[3]
    c, s = jnp.cos(u.yaw_I), jnp.sin(u.yaw_I)
    xw = c * p_xy[..., 0] - s * p_xy[..., 1]
    return _board_height_world(xw, H, x0, Lb, e)


def _board_height_world(xw: Array, H: Array, x0: Array, Lb: Array, e: Array) -> Array:
    def s3(v):
        v = jnp.clip(v, 0.0, 1.0)
        return v * v * (3.0 - 2.0 * v)

    return H * s3((xw - x0) / e) * (1.0 - s3((xw - (x0 + Lb)) / e))


def push_force(t: Array, push: Array) -> Array:
    """Half-sine pulse F sin(pi (t - t_p)/D) on [t_p, t_p + D], (3,) [N] in I."""
    tp, D = push[0], push[1]
    on = (t >= tp) & (t <= tp + D) & (D > 0.0)
    s = jnp.sin(jnp.pi * (t - tp) / jnp.where(D > 0.0, D, 1.0))
    return jnp.where(on, s, 0.0) * push[2:5]


class _Kin(NamedTuple):
    pos: _Pos
    v_C: Array
    gam_T: Array
    omega: Array
    gam_R: Array
    J_T: Array
    J_R: Array
    dpts: Array


def _kinematics(q: Array, dq: Array, tau: Array, u: StepInput, robot: RobotParams) -> _Kin:
    """Positions, velocities, Jacobians and ddq = 0 accelerations by forward-mode autodiff."""
    one = jnp.ones((), q.dtype)
    zero = jnp.zeros((), q.dtype)

    def along(s):  # the body along the motion with ddq = 0
        r_C, R_IB, _ = _body(q + s * dq, tau + s, u)
        return r_C, R_IB

    def first(s):
        return jax.jvp(along, (s,), (one,))

    ((r_C, R), (v_C, dR)), (_, (gam_T, ddR)) = jax.jvp(first, (zero,), (one,))
    (pts, K, L), (dpts, _, _) = jax.jvp(
        lambda qq, tt: _feet(qq, tt, u, robot), (q, tau), (dq, one)
    )
    R_IT = incl_rotation(q[0], q[1], zero)
    # Jacobians: r_C = r_T + A_IT(phi) c and A_IB(phi) depend on q only through phi and r_T.
    jC, jB = jax.jacfwd(lambda phi: _body(jnp.concatenate([phi, q[2:]]), tau, u)[:2])(
        q[:2]
    )  # (3, 2), (3, 3, 2)
    omega = _vee(dR @ R.T)
    gam_R = _vee(ddR @ R.T)  # skew part of R'' R^T (R' R'^T is symmetric)
    J_R = jnp.concatenate(
        [jnp.stack([_vee(jB[:, :, i] @ R.T) for i in range(2)], axis=-1), jnp.zeros((3, 3))],
        axis=-1,
    )
    J_T = jnp.concatenate([jC, jnp.eye(3)], axis=-1)
    pos = _Pos(r_C, R, R_IT, pts, K, L)
    return _Kin(pos, v_C, gam_T, omega, gam_R, J_T, J_R, dpts)


def _contact_forces(pos: _Pos, dpts: Array, u: StepInput, cp: ContactParams) -> Array:
    """(8, 3) ground forces on the sole corners, in I."""
    hfun = lambda p: ground_height(p, u)  # noqa: E731
    h, dh = jax.jvp(hfun, (pos.pts[:, :2],), (dpts[:, :2],))
    gN = pos.pts[:, 2] - h
    dgN = dpts[:, 2] - dh
    fN = _contact.normal_force(gN, dgN, cp)
    v = dpts[:, :2]
    speed = jnp.sqrt(jnp.sum(v * v, axis=-1) + FRICTION_EPS**2)
    mu = _contact.friction_coefficient(speed, cp, exact=True)
    fT = (mu * fN / speed)[:, None] * v
    return jnp.concatenate([fT, fN[:, None]], axis=-1)


def _dynamics(params: TruthParams, x: Array, u: StepInput, t: Array) -> tuple[Array, _Kin, Array]:
    robot = params.robot
    q, dq = x[:5], x[5:]
    k = _kinematics(q, dq, t - u.t0, u, robot)
    f = _contact_forces(k.pos, k.dpts, u, params.contact)
    m = robot.m
    F = jnp.sum(f, axis=0) + jnp.stack([0.0, 0.0, -m * robot.g]) + push_force(t, u.push)
    M = jnp.sum(jnp.cross(k.pos.pts - k.pos.r_C, f), axis=0)
    R = k.pos.R_IB
    Theta = R @ jnp.diag(jnp.stack([robot.theta_V, robot.theta_S, params.theta_z + 0.0 * m])) @ R.T
    Mass = m * k.J_T.T @ k.J_T + k.J_R.T @ Theta @ k.J_R
    h = k.J_T.T @ (F - m * k.gam_T) + k.J_R.T @ (
        M - Theta @ k.gam_R - jnp.cross(k.omega, Theta @ k.omega)
    )
    ddq = jnp.linalg.solve(Mass, h)
    return ddq, k, f


def _rhs(params: TruthParams, x: Array, u: StepInput, t: Array) -> Array:
    ddq, _, _ = _dynamics(params, x, u, t)
    return jnp.concatenate([x[5:], ddq])


FD_STEP = 1e-7
"""Relative step of the forward-difference state Jacobian of :func:`state_derivative`."""


@jax.custom_jvp
def state_derivative(params: TruthParams, x: Array, u: StepInput, t: Array) -> Array:
    """dx/dt (10,) of the 3-D model for x = (q, dq), q = (phi_V, phi_S, x, y, z).

    Differentiable. The derivative with respect to x (what Newton's method in ``theta_step``
    needs at every iteration) is a forward-difference Jacobian (10 vmapped evaluations, step
    FD_STEP (1 + |x_i|)): compiling and running the exact forward-mode Jacobian through the
    nested kinematic derivatives was ~10x slower; the Newton solution itself is exact (the
    residual is evaluated exactly, only the iteration matrix is approximate). Tangents of
    params, u and t use exact forward-mode autodiff (only traced when they are non-zero).
    """
    return _rhs(params, x, u, t)


def _is_zero(tree: Any) -> bool:
    leaves = jax.tree_util.tree_leaves(
        tree, is_leaf=lambda leaf: isinstance(leaf, jax.custom_derivatives.SymbolicZero)
    )
    return all(isinstance(leaf, jax.custom_derivatives.SymbolicZero) for leaf in leaves)


def _instantiate(primal: Any, tangent: Any) -> Any:
    return jax.tree_util.tree_map(
        lambda p, d: jnp.zeros(jnp.shape(p), jnp.result_type(p))
        if isinstance(d, jax.custom_derivatives.SymbolicZero) else d,
        primal, tangent,
        is_leaf=lambda leaf: isinstance(leaf, jax.custom_derivatives.SymbolicZero),
    )  # fmt: skip


def _state_derivative_jvp(primals, tangents):
    params, x, u, t = primals
    dp, dx, du, dt_ = tangents
    if _is_zero(dx):
        y = _rhs(params, x, u, t)
        out = jnp.zeros_like(y)
    else:  # x and its 10 shifted copies in one vmapped evaluation: one copy of the model
        eps = FD_STEP * (1.0 + jnp.abs(x))
        X = x[None, :] + jnp.concatenate([jnp.zeros((1, x.shape[0]), x.dtype), jnp.diag(eps)])
        Y = jax.vmap(lambda xx: _rhs(params, xx, u, t))(X)
        y = Y[0]
        J = ((Y[1:] - y[None, :]) / eps[:, None]).T
        out = J @ _instantiate(x, dx)
    if not (_is_zero(dp) and _is_zero(du) and _is_zero(dt_)):
        _, d_other = jax.jvp(
            lambda p_, u_, t_: _rhs(p_, x, u_, t_),
            (params, u, t),
            (_instantiate(params, dp), _instantiate(u, du), _instantiate(t, dt_)),
        )
        out = out + d_other
    return y, out


state_derivative.defjvp(_state_derivative_jvp, symbolic_zeros=True)


def static_sink(robot: RobotParams, cp: ContactParams) -> Array:
    """Static penetration [m] (< 0) of 8 equally loaded corners carrying m g."""
    return _contact.static_penetration(robot.m * robot.g / 8.0, cp)


# ----------------------------------------------------------------------------------------------
# Stance switch
# ----------------------------------------------------------------------------------------------
def _switch_transform(x: Array, shift_T: Array, dpsi: Array) -> tuple[Array, Array, Array]:
    """Exact transformation of the true state at a stance switch; returns (x'', D (3,), dD (3,))
    with D = A_IT' shift_T the true shift of T's origin in I' and dD its rate."""
    phi, dphi = x[:2], x[5:7]
    zero = jnp.zeros((), x.dtype)

    def shift_of(p):
        return incl_rotation(p[0], p[1], zero) @ shift_T

    D, dD = jax.jvp(shift_of, (phi,), (dphi,))
    Rm = _rz(-dpsi)

    def new_incl(p):
        return _incl_of(Rm @ incl_rotation(p[0], p[1], zero)[:, 2])

    phi2, dphi2 = jax.jvp(new_incl, (phi,), (dphi,))
    r2 = Rm @ (x[2:5] + D)
    v2 = Rm @ (x[7:10] + dD)
    return jnp.concatenate([phi2, r2, dphi2, v2]), D, dD
