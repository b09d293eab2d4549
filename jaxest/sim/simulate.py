"""3-D single-rigid-body simulator of a LOLA-like biped: synthetic logs with ground truth.

Independent of the estimator's planar models (:mod:`jaxest.biped.dynamics`): one 3-D body with
both planes coupled, eight sole-corner contacts with 2-D friction, a foot-tilt controller,
pushes, a board on the floor and truth-parameter errors. Only the contact *law* of the thesis
(:func:`jaxest.biped.contact.normal_force`, :func:`~jaxest.biped.contact.friction_coefficient`)
and the implicit integrator (:func:`jaxest.core.theta.theta_step`) are shared.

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

Integration: implicit Euler (``theta_step``, theta = 1, Newton with 3 backtracking halvings,
tol 1e-9 on the update) with ``substeps`` sub-steps per plan step (default 4, 0.5 ms); the
iteration matrix uses a forward-difference state Jacobian (:func:`state_derivative`).

Controller (foot tilt, LOLA-like inclination control): per plane, the same correction for both
feet, a rate-limited first-order PD on the true inclination of T at each plan step (a perfect
inclinometer, so that sensor noise never changes the truth):
``dalpha = clip((kp phi + kd dphi - alpha) / tau, +-rate_limit)``, alpha saturated at
``max_tilt`` (defaults kp = 0.2, kd = 0.01 s, tau = 0.01 s, 0.5 rad/s, 0.1 rad); dalpha is held
over the step and logged as foot_tilt_correction_rate. Positive alpha tilts the feet the same
way as phi: with a foot flat on the ground this rotates the body back (phi = -alpha
kinematically) and it loads the sole edge that stops a fall. The D part damps the lightly
damped rocking of the stiff body on its soles; without the controller the model survives
walking but falls some seconds after a 100 N push; a P part without D destabilises it.
Foot height corrections (board): the simulator knows the terrain under each foothold (max over
its sole corners) and blends the foot height between lift-off and landing footholds (reaching
a higher foothold in the first half of the swing, a lower one in the second half): an ideal
terrain-adapting height controller, logged as foot_height_correction (T itself stays at the
planned, flat-ground foothold, so on the board T's origin lies 4 cm below the sole).

Stance switch (plan sample with ``switch``): T'' = T' moved by the planned shift Delta (in T')
and turned by dpsi about its z axis; I'' = I' turned by dpsi about z. The state is transformed
exactly: r'' = Rz(-dpsi)(r' + A_IT' Delta), v'' = Rz(-dpsi)(v' + dA_IT'/dt Delta),
n'' = Rz(-dpsi) n' for T's z axis (angles and rates from n''), T's yaw in I'' reset to zero
(error O(phi^2 dpsi)). The logged switch_shift is the exact (A_IT' Delta)_xy; its z part
(sub-millimetre, from the tilt) cannot be expressed in LOG_FORMAT and is reported in
``info["switch_dz"]``; likewise the velocity term dA_IT'/dt Delta (``info["switch_dv"]``).

Sensors (from the 3-D truth): /imu at ``imu_rate`` (200 Hz), /ft/* at ``ft_rate`` (1 kHz), /truth
at the plan rate; sample j at j/rate s is taken from the sub-step state at that time (exact when
it lies on the sub-step grid; otherwise the last sub-step before it).
"""

from __future__ import annotations

from functools import partial
from typing import Any, NamedTuple

import numpy as np

import jaxest  # noqa: F401  (enables jax_enable_x64 before any array is created)
import jax
import jax.numpy as jnp

from jaxest import cache
from jaxest.biped import contact as _contact
from jaxest.sim.gait import (  # noqa: F401  (re-exported)
    PLAN_FIELDS,
    SCENARIOS,
    Disturbance,
    GaitParams,
    make_plan_full,
    scenario,
    smooth5,
)
from jaxest.biped.params import CONTACT, LOLA, BipedParams, ContactParams, RobotParams
from jaxest.core.theta import ThetaConfig, theta_step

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


class TiltController(NamedTuple):
    """Foot-tilt controller gains (per plane, both feet alike).

    kp [-], kd [s], tau [s] (first-order lag), rate_limit [rad/s], max_tilt [rad].
    """

    kp: Array = 0.2
    kd: Array = 0.01
    tau: Array = 0.01
    rate_limit: Array = 0.5
    max_tilt: Array = 0.1


class SensorParams(NamedTuple):
    """Sensor imperfections (floats; any may be vmapped). Noise values are standard deviations
    per sample; biases are drawn once per log with the given standard deviation.

    gyro_noise [rad/s], acc_noise [m/s^2], gyro_bias [rad/s], acc_bias [m/s^2];
    vib_freqs (3,) [Hz] structural vibration frequencies, vib_gyro [rad/s] and vib_acc [m/s^2]
    amplitude of each sinusoid per axis (random phases);
    orientation_noise [rad] white tilt noise of the orientation quaternion;
    yaw_offset [rad]: the quaternion's yaw offset is uniform in [-yaw_offset, yaw_offset];
    yaw_drift [rad/s]: its constant drift rate;
    ft_force_noise [N], ft_torque_noise [N m].
    """

    gyro_noise: Array = 0.005
    acc_noise: Array = 0.05
    gyro_bias: Array = 0.002
    acc_bias: Array = 0.03
    vib_freqs: Array = (18.0, 31.0, 52.0)
    vib_gyro: Array = 0.01
    vib_acc: Array = 0.2
    orientation_noise: Array = 5e-4
    yaw_offset: Array = 3.14159
    yaw_drift: Array = 0.002
    ft_force_noise: Array = 2.0
    ft_torque_noise: Array = 0.2


def noise_free_sensors() -> SensorParams:
    """SensorParams without noise, bias or vibration (the random yaw offset and drift stay)."""
    return SensorParams(0.0, 0.0, 0.0, 0.0, (18.0, 31.0, 52.0), 0.0, 0.0, 0.0, 3.14159, 0.002,
                        0.0, 0.0)  # fmt: skip


class SimLog(NamedTuple):
    """A synthetic log (pure JAX arrays; a leading batch axis under vmap).

    t_plan: (T,) [s]; plan: dict of :data:`jaxest.sim.gait.PLAN_FIELDS` ((T, .) arrays, in T;
    switch_shift is the exact shift in I before the switch; foot tilt/height corrections from
    the simulator); t_imu: (Ni,) [s]; imu: orientation (Ni, 4) (x, y, z, w), angular_velocity
    (Ni, 3) [rad/s], linear_acceleration (Ni, 3) [m/s^2]; t_ft: (Nf,) [s]; ft_right, ft_left:
    force (Nf, 3) [N], torque (Nf, 3) [N m] of the foot on the robot at K / L, in T;
    truth: x_V (T, 6), x_S (T, 6), com_position (T, 3), com_velocity (T, 3) in I,
    external_force (T, 3) in I; robot: nominal table F.1 values (mass, theta_V, theta_S, g, b1,
    b2, l1, l2, u, v, w); info: diagnostics (newton_iterations (T, S), converged (T, S),
    switch_dz (T,), switch_dv (T, 3), contact_normal (T, 8) [N], com_acceleration (T, 3) true
    COM acceleration in I [m/s^2], yaw_I (T,) heading of I in the initial I, imu_yaw_offset ()).
    """

    t_plan: Array
    plan: dict
    t_imu: Array
    imu: dict
    t_ft: Array
    ft_right: dict
    ft_left: dict
    truth: dict
    robot: dict
    info: dict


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


def _rot_to_quat(R: Array) -> Array:
    """Rotation matrix -> unit quaternion (x, y, z, w), w >= 0 (robust branch selection)."""
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    cands = jnp.stack([
        jnp.stack([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1], 1.0 + tr]),
        jnp.stack([1.0 + R[0, 0] - R[1, 1] - R[2, 2], R[0, 1] + R[1, 0], R[0, 2] + R[2, 0],
                   R[2, 1] - R[1, 2]]),
        jnp.stack([R[0, 1] + R[1, 0], 1.0 - R[0, 0] + R[1, 1] - R[2, 2], R[1, 2] + R[2, 1],
                   R[0, 2] - R[2, 0]]),
        jnp.stack([R[0, 2] + R[2, 0], R[1, 2] + R[2, 1], 1.0 - R[0, 0] - R[1, 1] + R[2, 2],
                   R[1, 0] - R[0, 1]]),
    ])  # fmt: skip
    diag = jnp.stack([tr, R[0, 0], R[1, 1], R[2, 2]])
    q = cands[jnp.argmax(diag)]
    q = q / jnp.linalg.norm(q)
    return q * jnp.where(q[3] < 0.0, -1.0, 1.0)


def _axis_angle(v: Array) -> Array:
    """Rotation matrix of the rotation vector v (3,) (Rodrigues; smooth at 0)."""
    th2 = v @ v
    th = jnp.sqrt(th2 + 1e-300)
    a = jnp.where(th2 < 1e-16, 1.0 - th2 / 6.0, jnp.sin(th) / th)
    b = jnp.where(th2 < 1e-16, 0.5 - th2 / 24.0, (1.0 - jnp.cos(th)) / (th * th))
    K = jnp.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    return jnp.eye(3) + a * K + b * (K @ K)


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


def _positions(q: Array, tau: Array, u: StepInput, robot: RobotParams) -> _Pos:
    r_C, R_IB, R_IT = _body(q, tau, u)
    pts, K, L = _feet(q, tau, u, robot)
    return _Pos(r_C, R_IB, R_IT, pts, K, L)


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
    y = _rhs(params, x, u, t)
    out = jnp.zeros_like(y)
    if not _is_zero(dx):
        eps = FD_STEP * (1.0 + jnp.abs(x))
        X = x[None, :] + jnp.diag(eps)
        Y = jax.vmap(lambda xx: _rhs(params, xx, u, t))(X)
        J = ((Y - y[None, :]) / eps[:, None]).T
        out = out + J @ _instantiate(x, dx)
    if not (_is_zero(dp) and _is_zero(du) and _is_zero(dt_)):
        _, d_other = jax.jvp(
            lambda p_, u_, t_: _rhs(p_, x, u_, t_),
            (params, u, t),
            (_instantiate(params, dp), _instantiate(u, du), _instantiate(t, dt_)),
        )
        out = out + d_other
    return y, out


state_derivative.defjvp(_state_derivative_jvp, symbolic_zeros=True)


# ----------------------------------------------------------------------------------------------
# Helpers
# ----------------------------------------------------------------------------------------------
def _truth_params(truth_params: Any, d: Disturbance) -> TruthParams:
    if truth_params is None:
        tp = TruthParams(LOLA, CONTACT, THETA_Z)
    elif isinstance(truth_params, TruthParams):
        tp = truth_params
    elif isinstance(truth_params, BipedParams):
        tp = TruthParams(truth_params.robot, truth_params.contact, THETA_Z)
    else:
        raise TypeError("truth_params must be TruthParams, BipedParams or None")
    ms, js, cs = (jnp.asarray(v, jnp.float64) for v in (d.mass_scale, d.inertia_scale,
                                                        d.contact_scale))  # fmt: skip
    robot = tp.robot._replace(m=tp.robot.m * ms, theta_V=tp.robot.theta_V * js,
                              theta_S=tp.robot.theta_S * js)  # fmt: skip
    contact = tp.contact._replace(c_cont=tp.contact.c_cont * cs, d_cont=tp.contact.d_cont * cs)
    return TruthParams(robot, contact, jnp.asarray(tp.theta_z, jnp.float64) * js)


def static_sink(robot: RobotParams, cp: ContactParams) -> Array:
    """Static penetration [m] (< 0) of 8 equally loaded corners carrying m g."""
    return _contact.static_penetration(robot.m * robot.g / 8.0, cp)


def nominal_robot() -> dict:
    """Table F.1 values keyed as LOG_FORMAT's ``jaxest.robot`` metadata (floats)."""
    r = LOLA
    return {"mass": float(r.m), "theta_V": float(r.theta_V), "theta_S": float(r.theta_S),
            "g": float(r.g), "b1": float(r.b1), "b2": float(r.b2), "l1": float(r.l1),
            "l2": float(r.l2), "u": float(r.u), "v": float(r.v), "w": float(r.w)}  # fmt: skip


def _foothold_heights(fh: Array, robot: RobotParams, d: Disturbance) -> Array:
    """Terrain height under each foothold (max over its sole corners), (n+3,)."""
    o = _corner_offsets(robot)
    F0 = fh[1]  # initial right foot = origin of the initial I (yaw 0)

    def one(f):
        c, s = jnp.cos(f[3]), jnp.sin(f[3])
        xs = f[0] - F0[0] + c * o[:4, 0] - s * o[:4, 1]
        ys = f[1] - F0[1] + s * o[:4, 0] + c * o[:4, 1]
        del ys
        h = _board_height_world(xs, d.board_height, d.board_x0, d.board_length, d.board_edge)
        return jnp.max(h)

    return jax.vmap(one)(fh)


def _height_corrections(ex: dict, H: Array, ss: Array) -> tuple[Array, Array]:
    """(T, 2) foot height corrections and their rates from the foothold terrain heights."""

    def foot(prefix):
        a, b, uu = H[ex[prefix + "_from"] + 1], H[ex[prefix + "_to"] + 1], ex[prefix + "_u"]
        # stepping up: reach the new height in the first half of the swing; down: in the second
        v = jnp.where(b > a, 2.0 * uu, 2.0 * uu - 1.0)
        inside = (v > 0.0) & (v < 1.0)
        vc = jnp.clip(v, 0.0, 1.0)
        val = a + (b - a) * smooth5(vc)
        rate = jnp.where(inside, (b - a) * 30.0 * vc**2 * (1.0 - vc) ** 2 * 2.0 / ss, 0.0)
        return val, rate

    hr, dr = foot("right")
    hl, dl = foot("left")
    return jnp.stack([hr, hl], -1), jnp.stack([dr, dl], -1)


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


# ----------------------------------------------------------------------------------------------
# Simulation
# ----------------------------------------------------------------------------------------------
@partial(jax.jit, static_argnames=("T", "substeps", "dt", "imu_rate", "ft_rate", "theta"))
def simulate(
    key: Array,
    gait: GaitParams,
    disturbance: Disturbance,
    sensors: SensorParams,
    T: int,
    truth_params: TruthParams | BipedParams | None = None,
    controller: TiltController = TiltController(),
    *,
    substeps: int = 4,
    dt: float = 0.002,
    imu_rate: int = 200,
    ft_rate: int = 1000,
    theta: float = 1.0,
) -> SimLog:
    """Simulate ``T`` plan steps of ``dt`` [s] and synthesise the sensors.

    Args:
        key: PRNG key (sensor noise, biases, vibration phases, IMU yaw offset).
        gait: :class:`GaitParams` of the plan (:func:`jaxest.sim.gait.make_plan`).
        disturbance: :class:`Disturbance` (push, board, truth-parameter scales).
        sensors: :class:`SensorParams`.
        T: number of plan steps (static).
        truth_params: base truth parameters (default LOLA table F.1/F.2, theta_z = THETA_Z),
            then scaled by the disturbance's mass/inertia/contact scales.
        controller: :class:`TiltController` gains.
        substeps: implicit-Euler sub-steps per plan step (static; even, so that 1 kHz and
            200 Hz samples fall on the sub-step grid at dt = 2 ms).
        dt: [s] plan step (static).
        imu_rate: [Hz] IMU sample rate (static).
        ft_rate: [Hz] force-sensor sample rate (static).
        theta: theta-method parameter, 1 = implicit Euler (static).
    Returns: :class:`SimLog`; jit-compiled, pure, vmappable over key / gait / disturbance /
    sensors / controller leaves.
    """
    tp = _truth_params(truth_params, disturbance)
    robot, cp = tp.robot, tp.contact
    plan, ex = make_plan_full(gait, T, dt)
    f64 = jnp.float64
    g = jax.tree_util.tree_map(lambda v: jnp.asarray(v, f64), gait)
    d = jax.tree_util.tree_map(lambda v: jnp.asarray(v, f64), disturbance)
    ss = (1.0 - g.double_support) * g.step_duration

    Hf = _foothold_heights(ex["footholds"], robot, d)
    dh, ddh = _height_corrections(ex, Hf, ss)
    eR = plan["right_foot_position"].at[:, 2].add(dh[:, 0])
    eL = plan["left_foot_position"].at[:, 2].add(dh[:, 1])
    deR = plan["right_foot_velocity"].at[:, 2].add(ddh[:, 0])
    deL = plan["left_foot_velocity"].at[:, 2].add(ddh[:, 1])
    push = jnp.concatenate([jnp.stack([d.push_time, d.push_duration]), jnp.asarray(d.push_force)])
    board = jnp.stack([d.board_height, d.board_x0, d.board_length, d.board_edge])
    yaw_I = jnp.cumsum(plan["switch_yaw"])
    t_plan = jnp.arange(T, dtype=f64) * dt

    seq = dict(
        c=plan["com_position"], dc=plan["com_velocity"], ddc=plan["com_acceleration"],
        beta=plan["torso_tilt"], dbeta=plan["torso_tilt_rate"],
        ddbeta=plan["torso_tilt_acceleration"], yaw=plan["torso_yaw"],
        dyaw=ex["torso_yaw_rate"], ddyaw=ex["torso_yaw_acceleration"],
        eR=eR, deR=deR, eL=eL, deL=deL,
        yR=ex["right_foot_yaw"], dyR=ex["right_foot_yaw_rate"],
        yL=ex["left_foot_yaw"], dyL=ex["left_foot_yaw_rate"],
        t0=t_plan, yaw_I=yaw_I, switch=plan["switch"], shift_T=ex["shift_T"],
        dpsi=plan["switch_yaw"],
    )  # fmt: skip

    z0 = static_sink(robot, cp)
    x0 = jnp.zeros(10, f64).at[4].set(z0)
    h = dt / substeps
    cfg = ThetaConfig(theta=theta, solver="newton", tol=1e-9, max_iter=25, line_search=3)
    ctl = jax.tree_util.tree_map(lambda v: jnp.asarray(v, f64), controller)

    def step(carry, s):
        x, alpha = carry
        x_sw, D, dD = _switch_transform(x, s["shift_T"], s["dpsi"])
        x = jnp.where(s["switch"], x_sw, x)
        D = jnp.where(s["switch"], D, 0.0)
        dD = jnp.where(s["switch"], dD, 0.0)
        # foot-tilt controller (per plane, both feet alike)
        phi, dphi = x[:2], x[5:7]
        target = ctl.kp * phi + ctl.kd * dphi
        rate = jnp.clip((target - alpha) / ctl.tau, -ctl.rate_limit, ctl.rate_limit)
        a_next = jnp.clip(alpha + rate * dt, -ctl.max_tilt, ctl.max_tilt)
        rate = (a_next - alpha) / dt
        a4 = jnp.stack([alpha[0], alpha[0], alpha[1], alpha[1]])
        da4 = jnp.stack([rate[0], rate[0], rate[1], rate[1]])
        u = StepInput(
            c=s["c"], dc=s["dc"], ddc=s["ddc"], beta=s["beta"], dbeta=s["dbeta"],
            ddbeta=s["ddbeta"], yaw=s["yaw"], dyaw=s["dyaw"], ddyaw=s["ddyaw"],
            eR=s["eR"], deR=s["deR"], eL=s["eL"], deL=s["deL"], yR=s["yR"], dyR=s["dyR"],
            yL=s["yL"], dyL=s["dyL"], alpha=a4, dalpha=da4, t0=s["t0"], push=push,
            board=board, yaw_I=s["yaw_I"],
        )  # fmt: skip

        def sub(xs, j):
            tj = s["t0"] + j * h
            xn, info = theta_step(state_derivative, tp, xs, u, tj, h, cfg)
            return xn, (xs, info.iterations, info.converged)

        x_end, (xsub, its, conv) = jax.lax.scan(sub, x, jnp.arange(substeps, dtype=f64))
        return (x_end, a_next), (xsub, its, conv, u, D, dD)

    (_, _), (Xs, its, conv, U, Dsh, dDsh) = jax.lax.scan(
        step, (x0, jnp.zeros(2, f64)), seq
    )  # Xs: (T, S, 10)

    # ---------------- everything at every sub-step state (one vmapped evaluation) -----------
    tsub = t_plan[:, None] + h * jnp.arange(substeps, dtype=f64)[None, :]  # (T, S)

    def observe(x, u, t):
        ddq, k, f = _dynamics(tp, x, u, t)
        a_C = k.J_T @ ddq + k.gam_T
        R = k.pos.R_IB
        RT = k.pos.R_IT.T
        pts = k.pos.pts
        FK, FL = jnp.sum(f[:4], axis=0), jnp.sum(f[4:], axis=0)
        MK = jnp.sum(jnp.cross(pts[:4] - k.pos.K, f[:4]), axis=0)
        ML = jnp.sum(jnp.cross(pts[4:] - k.pos.L, f[4:]), axis=0)
        return {
            "r_C": k.pos.r_C, "v_C": k.v_C, "a_C": a_C, "fN": f[:, 2],
            "F_ext": push_force(t, u.push),
            "R_IB": R, "f_b": R.T @ (a_C + jnp.stack([0.0, 0.0, robot.g])),
            "w_b": R.T @ k.omega,
            "FK": RT @ FK, "MK": RT @ MK, "FL": RT @ FL, "ML": RT @ ML,
        }  # fmt: skip

    obs = jax.vmap(jax.vmap(observe, in_axes=(0, None, 0)))(Xs, U, tsub)  # leaves (T, S, ...)

    # ---------------- truth at the plan rate ----------------
    X0 = Xs[:, 0]
    x_V = jnp.stack([X0[:, 0], X0[:, 4], X0[:, 3], X0[:, 5], X0[:, 9], X0[:, 8]], -1)
    x_S = jnp.stack([X0[:, 1], X0[:, 4], X0[:, 2], X0[:, 6], X0[:, 9], X0[:, 7]], -1)
    truth = {"x_V": x_V, "x_S": x_S, "com_position": obs["r_C"][:, 0],
             "com_velocity": obs["v_C"][:, 0], "external_force": obs["F_ext"][:, 0]}  # fmt: skip

    # ---------------- sensor sampling indices (static) ----------------
    def sample_index(rate: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n = int(np.ceil(T * dt * rate - 1e-9))
        tj = np.arange(n) / rate
        grid = np.floor(tj / h + 1e-6).astype(np.int64)
        return tj, grid // substeps, grid % substeps

    k_bias, k_noise, k_vib, k_yaw, k_ft, k_ori = jax.random.split(key, 6)
    sp = jax.tree_util.tree_map(lambda v: jnp.asarray(v, f64), sensors)

    # ---------------- IMU ----------------
    ti, ii, si = sample_index(imu_rate)
    Ri, fb, wb = obs["R_IB"][ii, si], obs["f_b"][ii, si], obs["w_b"][ii, si]
    yawI_i = yaw_I[ii]
    ni = ti.shape[0]
    tti_j = jnp.asarray(ti)
    kb1, kb2 = jax.random.split(k_bias)
    b_g = sp.gyro_bias * jax.random.normal(kb1, (3,))
    b_a = sp.acc_bias * jax.random.normal(kb2, (3,))
    kn1, kn2 = jax.random.split(k_noise)
    freqs = jnp.asarray(sp.vib_freqs)
    phases = jax.random.uniform(k_vib, (2, freqs.shape[0], 3), minval=0.0, maxval=2.0 * jnp.pi)
    arg = 2.0 * jnp.pi * freqs[None, :, None] * tti_j[:, None, None]  # (n, nf, 1)
    vib_g = sp.vib_gyro * jnp.sum(jnp.sin(arg + phases[0][None]), axis=1)
    vib_a = sp.vib_acc * jnp.sum(jnp.sin(arg + phases[1][None]), axis=1)
    gyro = wb + b_g + vib_g + sp.gyro_noise * jax.random.normal(kn1, (ni, 3))
    acc = fb + b_a + vib_a + sp.acc_noise * jax.random.normal(kn2, (ni, 3))
    yaw_off = sp.yaw_offset * jax.random.uniform(k_yaw, (), minval=-1.0, maxval=1.0)
    ori_noise = sp.orientation_noise * jax.random.normal(k_ori, (ni, 3))

    def quat(R, yI, t, nz):
        Rw = _rz(yI + yaw_off + sp.yaw_drift * t) @ _axis_angle(nz) @ R
        return _rot_to_quat(Rw)

    quats = jax.vmap(quat)(Ri, yawI_i, tti_j, ori_noise)
    imu = {"orientation": quats, "angular_velocity": gyro, "linear_acceleration": acc}

    # ---------------- force-torque sensors ----------------
    tf, fi, fs = sample_index(ft_rate)
    nf = tf.shape[0]
    kf = jax.random.split(k_ft, 4)
    FK = obs["FK"][fi, fs] + sp.ft_force_noise * jax.random.normal(kf[0], (nf, 3))
    MK = obs["MK"][fi, fs] + sp.ft_torque_noise * jax.random.normal(kf[1], (nf, 3))
    FL = obs["FL"][fi, fs] + sp.ft_force_noise * jax.random.normal(kf[2], (nf, 3))
    ML = obs["ML"][fi, fs] + sp.ft_torque_noise * jax.random.normal(kf[3], (nf, 3))
    fN = obs["fN"][:, 0]

    # ---------------- plan as logged ----------------
    plan_out = dict(plan)
    plan_out["switch_shift"] = Dsh[:, :2]
    plan_out["foot_tilt_correction"] = U.alpha
    plan_out["foot_tilt_correction_rate"] = U.dalpha
    plan_out["foot_height_correction"] = dh

    info = {
        "newton_iterations": its,
        "converged": conv,
        "switch_dz": Dsh[:, 2],
        "switch_dv": dDsh,
        "contact_normal": fN,
        "com_acceleration": obs["a_C"][:, 0],
        "yaw_I": yaw_I,
        "imu_yaw_offset": yaw_off,
    }
    robot_meta = {k_: jnp.asarray(v, f64) for k_, v in nominal_robot().items()}
    return SimLog(
        t_plan=t_plan,
        plan=plan_out,
        t_imu=jnp.asarray(ti),
        imu=imu,
        t_ft=jnp.asarray(tf),
        ft_right={"force": FK, "torque": MK},
        ft_left={"force": FL, "torque": ML},
        truth=truth,
        robot=robot_meta,
        info=info,
    )


def simulate_scenario(
    name: str, seed: int = 0, duration: float = 10.0, *, sensors: SensorParams | None = None,
    dt: float = 0.002, substeps: int = 4,
) -> SimLog:
    """Simulate a named scenario (:data:`SCENARIOS`) for ``duration`` [s] (non-vmapped)."""
    gait, dist = scenario(name)
    T = int(round(duration / dt))
    sensors = SensorParams() if sensors is None else sensors
    args = (jax.random.PRNGKey(seed), gait, dist, sensors)
    run = partial(simulate, T=T, dt=dt, substeps=substeps)
    # the stored program where the command line turned it on: no tracing in a later process
    stored = cache.stored_program(run, args, key=f"simulate T={T} dt={dt} substeps={substeps}")
    return SimLog(*stored(*args)) if stored else run(*args)
