"""Continuous-time single-rigid-body models of LOLA (seed thesis, sections 2.2–2.4, appendix D).

Two variants, each in the front view ``"V"`` (YZ) and the side view ``"S"`` (XZ):

* ``KMS`` (section 2.2): the body is driven by the ankle wrenches measured by the force-torque
  sensors at K (right) and L (left), eq. D.20–D.23 (inputs u_KMS, eq. 2.11);
* ``KON`` (section 2.3): the ground contact is modelled at the foot points A, B (right) and C, D
  (left) with the C1 contact law of appendix C, eq. D.32–D.36 (inputs u_cont, eq. 2.12).

Equations of motion (Newton–Euler, eq. D.1 resolved to D.45/D.46):

    M_i(q_i, t) ddq_i = h_i(q_i, dq_i, u_i, t),   q_V = (phi_V, z_V, y_V), q_S = (phi_S, z_S, x_S)

    M_i = [[theta_i + m k_i3, m k_i2, m k_i1], [m k_i2, m, 0], [m k_i1, 0, m]]
    h_i = (-theta_i ddbeta_i, 0, 0)
          + J_Ti^T {F_ei - m A_ITi [ddr_COM + 2 omega_Ti x dr_COM + omega_Ti x (omega_Ti x r_COM)]}
          + J_Ri^T M_ei

and the state function of eq. 2.9 / 2.10: dx_i/dt = f_i(x_i, u_i, t) = (dq_i, M_i^{-1} h_i),
shape (6,), with the closed-form inverse D.50 (or ``jnp.linalg.solve``).

Inputs are one :class:`PlaneInput` per plane and step (all in Ti); :func:`plane_input` builds it
from the fields of LOG_FORMAT.md's ``jaxest.Plan`` and ``jaxest.Wrench``. The plan enters as
time-varying parameters, held constant over a step (eq. 3.43); ``t`` is accepted for the
signature f(x, u, t) of eq. 2.13 but the models do not depend on it otherwise.

State Jacobians are not hand-coded: take ``jax.jacfwd(f, argnums=0)``. The thesis's hand
derivations (eq. 3.24–3.27, D.10–D.63) are used in the tests only.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Mapping
from typing import Any, Literal, NamedTuple

import jaxest  # noqa: F401  (enables jax_enable_x64 before any array is created)
import jax
import jax.numpy as jnp

from jaxest.biped import contact as _contact
from jaxest.biped import kinematics as kin
from jaxest.biped.kinematics import PlaneInput  # noqa: F401  (its home is kinematics)
from jaxest.biped.params import BipedParams, RobotParams

Array = Any
Plane = Literal["V", "S"]
ModelName = Literal["KMS", "KON"]


class PlaneGeometry(NamedTuple):
    """What distinguishes the planes once the side plane is written in the front plane's
    axes (:func:`as_front_plane`): the contact points' horizontal offsets from their nodes
    (A, B from E; C, D from F) (4,) [m], the force-sensor points' horizontal offsets (K from
    E, L from F) (2,) [m], and the plane's moment of inertia theta_i [kg m²]."""

    contact: Array
    sensor: Array
    theta: Array


def plane_geometry(robot: RobotParams, plane: Plane) -> PlaneGeometry:
    """The :class:`PlaneGeometry` of ``plane`` in the front plane's axes (eq. B.10, B.11,
    B.30, B.31, B.42-B.45, B.62-B.65; differentiable in the robot's parameters)."""
    h = kin.horizontal_index(plane)  # the in-plane horizontal components of the offsets
    return PlaneGeometry(kin.contact_offsets(robot, plane)[:, h],
                         jnp.stack(kin.sensor_offsets(robot, plane))[:, h],
                         jnp.asarray(robot.theta(plane)))


_POLAR = ("r_com", "dr_com", "ddr_com", "r_E", "dr_E", "r_F", "dr_F", "F_K", "F_L", "F_ext")


def as_front_plane(u: PlaneInput, robot: RobotParams, plane: Plane) -> PlaneInput:
    """``u`` of ``plane`` as an input of the front plane's model with the same state.

    The side plane is the front plane with x and y swapped: that swap maps the rotation
    about +y by phi onto the rotation about -x by phi, so positions, velocities and forces
    swap their x and y components and moments (axial vectors, the swap is a reflection)
    change sign as well. What differs then is data: the feet's offsets and the inertia
    (:class:`PlaneGeometry`). ``state_function(model, "V")`` of the result equals
    ``state_function(model, plane)`` of ``u`` to rounding; the planes can then share one
    program (``vmap`` over a stack of the two).
    """
    geometry = plane_geometry(robot, plane)
    if plane == "V":
        return u._replace(geometry=geometry)
    swap = lambda a: jnp.stack([a[..., 1], a[..., 0], a[..., 2]], -1)  # noqa: E731
    return u._replace(**{k: swap(getattr(u, k)) for k in _POLAR},
                      M_K=-swap(u.M_K), M_L=-swap(u.M_L), geometry=geometry)


def _theta(u: PlaneInput, robot: RobotParams, plane: Plane) -> Array:
    """theta_i: the input's geometry's where it carries one, else the robot's."""
    return robot.theta(plane) if u.geometry is None else u.geometry.theta


# ----------------------------------------------------------------------------------------------
# Building the inputs from a log's plan / wrench fields (LOG_FORMAT.md)
# ----------------------------------------------------------------------------------------------
_REQUIRED = object()


def _field(obj: Any, name: str, default: Any = _REQUIRED) -> Any:
    """Field ``name`` of a mapping or an object; ``default`` if absent or None (else KeyError)."""
    val = obj.get(name) if isinstance(obj, Mapping) else getattr(obj, name, None)
    if val is None:
        if default is _REQUIRED:
            raise KeyError(f"plan/wrench is missing the field {name!r}")
        return default
    return val


def _arr(v: Any) -> Array:
    return jnp.asarray(v, dtype=jnp.float64)


_F_KEEP = {"V": (0.0, 1.0, 1.0), "S": (1.0, 0.0, 1.0)}  # eq. E.12 / E.13
_M_KEEP = {"V": (1.0, 0.0, 0.0), "S": (0.0, 1.0, 0.0)}  # eq. E.14 / E.15


def plane_input(
    plan: Any,
    plane: Plane,
    right_wrench: Any = None,
    left_wrench: Any = None,
    *,
    external_force: Any = None,
    ground_height: Any = None,
) -> PlaneInput:
    """Map the fields of a ``jaxest.Plan`` (and ``jaxest.Wrench``) message onto a
    :class:`PlaneInput`.

    Args:
        plan: a mapping or an object with the LOG_FORMAT.md ``jaxest.Plan`` field names:
            ``com_position``, ``com_velocity``, ``com_acceleration`` (..., 3);
            ``right_foot_position``, ``right_foot_velocity``, ``left_foot_position``,
            ``left_foot_velocity`` (..., 3); ``torso_tilt``, ``torso_tilt_rate``,
            ``torso_tilt_acceleration`` (..., 2) = (beta_V, beta_S);
            ``foot_tilt_correction``, ``foot_tilt_correction_rate`` (..., 4) =
            (alpha_rV, alpha_lV, alpha_rS, alpha_lS); optional ``foot_height_correction``
            (..., 2) = (Δr_E3, Δr_F3) (zeros if absent). Leading axes (e.g. time) are kept.
        plane: ``"V"`` or ``"S"``.
        right_wrench: a mapping/object with ``force`` and ``torque`` (..., 3), the wrench of
            the right foot on the robot at K in T (``jaxest.Wrench``); ``None`` gives zeros
            (KON does not use it).
        left_wrench: the same for the left foot at L.
        external_force: (..., 3) force at the COM in I [N], default zeros.
        ground_height: (..., 4) ground height under A, B, C, D [m], default zeros.

    Returns:
        :class:`PlaneInput` of float64 arrays. The wrenches are reduced to the plane (eq.
        E.12–E.15); the height corrections are added to r_E,3 and r_F,3 (eq. 3.40, 3.41).
    """
    kin._check_plane(plane)
    ib = 0 if plane == "V" else 1
    ia = (0, 1) if plane == "V" else (2, 3)

    r_com = _arr(_field(plan, "com_position"))
    r_E = _arr(_field(plan, "right_foot_position"))
    r_F = _arr(_field(plan, "left_foot_position"))
    dh = _field(plan, "foot_height_correction", None)
    lead2 = r_E.shape[:-1] + (2,)
    dh = jnp.zeros(lead2, dtype=jnp.float64) if dh is None else jnp.broadcast_to(_arr(dh), lead2)
    r_E = r_E.at[..., 2].add(dh[..., 0])
    r_F = r_F.at[..., 2].add(dh[..., 1])

    tilt = _arr(_field(plan, "torso_tilt"))
    dtilt = _arr(_field(plan, "torso_tilt_rate"))
    ddtilt = _arr(_field(plan, "torso_tilt_acceleration"))
    alpha = _arr(_field(plan, "foot_tilt_correction"))
    dalpha = _arr(_field(plan, "foot_tilt_correction_rate"))

    fk = jnp.asarray(_F_KEEP[plane], dtype=jnp.float64)
    mk = jnp.asarray(_M_KEEP[plane], dtype=jnp.float64)
    zeros3 = jnp.zeros(r_com.shape, dtype=jnp.float64)

    def wrench(w: Any) -> tuple[Array, Array]:
        if w is None:
            return zeros3, zeros3
        return _arr(_field(w, "force")) * fk, _arr(_field(w, "torque")) * mk

    F_K, M_K = wrench(right_wrench)
    F_L, M_L = wrench(left_wrench)
    F_ext = (zeros3 if external_force is None
             else jnp.broadcast_to(_arr(external_force), r_com.shape))
    lead4 = r_com.shape[:-1] + (4,)
    ground = (jnp.zeros(lead4, dtype=jnp.float64) if ground_height is None
              else jnp.broadcast_to(_arr(ground_height), lead4))
    return PlaneInput(
        r_com=r_com,
        dr_com=_arr(_field(plan, "com_velocity")),
        ddr_com=_arr(_field(plan, "com_acceleration")),
        r_E=r_E,
        dr_E=_arr(_field(plan, "right_foot_velocity")),
        r_F=r_F,
        dr_F=_arr(_field(plan, "left_foot_velocity")),
        beta=tilt[..., ib],
        dbeta=dtilt[..., ib],
        ddbeta=ddtilt[..., ib],
        alpha_r=alpha[..., ia[0]],
        alpha_l=alpha[..., ia[1]],
        dalpha_r=dalpha[..., ia[0]],
        dalpha_l=dalpha[..., ia[1]],
        F_K=F_K,
        M_K=M_K,
        F_L=F_L,
        M_L=M_L,
        F_ext=F_ext,
        ground=ground,
        dground=jnp.zeros_like(ground),
    )


def static_input(
    r_com: Array,
    r_E: Array,
    r_F: Array,
    *,
    beta: Array = 0.0,
    alpha_r: Array = 0.0,
    alpha_l: Array = 0.0,
    F_K: Array | None = None,
    M_K: Array | None = None,
    F_L: Array | None = None,
    M_L: Array | None = None,
    F_ext: Array | None = None,
    ground: Array | None = None,
) -> PlaneInput:
    """A :class:`PlaneInput` for a motionless plan (all rates and accelerations zero).

    Args: r_com, r_E, r_F (3,) in Ti [m]; beta, alpha_r, alpha_l [rad]; optional wrenches (3,)
    (already in Ti and reduced to the plane; default zeros).
    """
    z3 = jnp.zeros(3, dtype=jnp.float64)
    z = jnp.zeros((), dtype=jnp.float64)
    opt = lambda a: z3 if a is None else _arr(a)  # noqa: E731
    return PlaneInput(
        r_com=_arr(r_com), dr_com=z3, ddr_com=z3,
        r_E=_arr(r_E), dr_E=z3, r_F=_arr(r_F), dr_F=z3,
        beta=_arr(beta), dbeta=z, ddbeta=z,
        alpha_r=_arr(alpha_r), alpha_l=_arr(alpha_l), dalpha_r=z, dalpha_l=z,
        F_K=opt(F_K), M_K=opt(M_K), F_L=opt(F_L), M_L=opt(M_L), F_ext=opt(F_ext),
        ground=jnp.zeros(4, dtype=jnp.float64) if ground is None else _arr(ground),
        dground=jnp.zeros(4, dtype=jnp.float64),
    )  # fmt: skip


# ----------------------------------------------------------------------------------------------
# Mass matrix (D.46) and its inverse (D.50)
# ----------------------------------------------------------------------------------------------
def mass_matrix(x: Array, u: PlaneInput, robot: RobotParams, plane: Plane) -> Array:
    """M_i(q_i, t) of eq. D.46, shape (3, 3) [kg, kg m, kg m²].

    [[theta_i + m k_i3, m k_i2, m k_i1], [m k_i2, m, 0], [m k_i1, 0, m]] for q_i = (phi, z, h).
    """
    phi = kin.split_state(x)[0]
    k1, k2, k3 = kin.k_terms(phi, u.r_com, plane)
    m, th = robot.m, _theta(u, robot, plane)
    z = jnp.zeros_like(k1)
    return jnp.stack(
        [
            jnp.stack([th + m * k3, m * k2, m * k1]),
            jnp.stack([m * k2, m + z, z]),
            jnp.stack([m * k1, z, m + z]),
        ]
    )


def mass_matrix_inverse(x: Array, u: PlaneInput, robot: RobotParams, plane: Plane) -> Array:
    """Closed-form M_i^{-1} of eq. D.50, shape (3, 3).

    [[1/θ, -k2/θ, -k1/θ], [-k2/θ, 1/m + k2²/θ, k1 k2/θ], [-k1/θ, k1 k2/θ, 1/m + k1²/θ]]
    (θ = theta_i; valid because k_i3 = k_i1² + k_i2², the Schur complement of M is θ_i).
    """
    phi = kin.split_state(x)[0]
    k1, k2, _ = kin.k_terms(phi, u.r_com, plane)
    m, th = robot.m, _theta(u, robot, plane)
    im = 1.0 / m + jnp.zeros_like(k1)
    return jnp.stack(
        [
            jnp.stack([1.0 / th + jnp.zeros_like(k1), -k2 / th, -k1 / th]),
            jnp.stack([-k2 / th, im + k2**2 / th, k1 * k2 / th]),
            jnp.stack([-k1 / th, k1 * k2 / th, im + k1**2 / th]),
        ]
    )


# ----------------------------------------------------------------------------------------------
# Applied forces and moments
# ----------------------------------------------------------------------------------------------
def gravity_force(robot: RobotParams) -> Array:
    """I F_Gi = (0, 0, -m g) [N], eq. D.21."""
    return jnp.stack([jnp.zeros_like(robot.m), jnp.zeros_like(robot.m), -robot.m * robot.g]).astype(
        jnp.float64
    )


def applied_wrench_kms(
    x: Array, u: PlaneInput, robot: RobotParams, plane: Plane
) -> tuple[Array, Array]:
    """Applied force and moment (about the COM) of the KMS model in I, eq. D.20–D.23.

    F_e = F_G + A_IT Ti F_K + A_IT Ti F_L (+ F_ext, a push at the COM),
    M_e = A_IT Ti M_K + A_IT Ti M_L + (r_K - r_COM) x A_IT Ti F_K + (r_L - r_COM) x A_IT Ti F_L.
    Returns ((3,) [N], (3,) [N m]).
    """
    phi = kin.split_state(x)[0]
    A = kin.rotation_IT(phi, plane)
    FK, FL = kin.matvec(A, _arr(u.F_K)), kin.matvec(A, _arr(u.F_L))
    MK, ML = kin.matvec(A, _arr(u.M_K)), kin.matvec(A, _arr(u.M_L))
    rK, rL = kin.sensor_points(x, u, robot, plane)
    rc = kin.com_position(x, u, plane)
    F_e = gravity_force(robot) + FK + FL + _arr(u.F_ext)
    M_e = MK + ML + jnp.cross(rK - rc, FK) + jnp.cross(rL - rc, FL)
    return F_e, M_e


def contact_point_forces(
    x: Array, u: PlaneInput, params: BipedParams, plane: Plane, *, exact_friction: bool = False
) -> Array:
    """Contact forces I F_j at A, B, C, D of the KON model, shape (4, 3) [N], eq. D.33–D.35.

    V: (0, f_contT, f_contN); S: (f_contT, 0, f_contN), with g_N, dg_N, dg_T from the contact
    points' kinematics (eq. D.34 / D.35) and the contact law of appendix C. A ground of shape
    (k, 4) (``u.ground``: k pads per point at their own heights, the sole's corners of the
    default estimator) gives each pad its own law, and a point's force is their sum.
    """
    gN, dgN, dgT = kin.contact_gaps(x, u, params.robot, plane)
    fN, fT = _contact.contact_forces(gN, dgN, jnp.broadcast_to(dgT, gN.shape), params.contact,
                                     exact=exact_friction)
    if fN.ndim == 2:  # ground (k, 4): k pads per point, summed
        fN, fT = jnp.sum(fN, 0), jnp.sum(fT, 0)
    hi = kin.horizontal_index(plane)
    F = jnp.zeros((4, 3), dtype=jnp.float64)
    return F.at[:, hi].set(fT).at[:, 2].set(fN)


def applied_wrench_kon(
    x: Array, u: PlaneInput, params: BipedParams, plane: Plane, *, exact_friction: bool = False
) -> tuple[Array, Array]:
    """Applied force and moment (about the COM) of the KON model in I, eq. D.32, D.36.

    F_e = F_G + sum_j F_j (+ F_ext, a push at the COM),
    M_e = sum_j (r_j - r_COM) x F_j,  j in {A, B, C, D}.
    Returns ((3,) [N], (3,) [N m]).
    """
    F = contact_point_forces(x, u, params, plane, exact_friction=exact_friction)
    r, _ = kin.contact_points(x, u, params.robot, plane)
    rc = kin.com_position(x, u, plane)
    F_e = gravity_force(params.robot) + jnp.sum(F, axis=0) + _arr(u.F_ext)
    M_e = jnp.sum(jnp.cross(r - rc, F), axis=0)
    return F_e, M_e


def virtual_sensor_wrenches(
    x: Array, u: PlaneInput, params: BipedParams, plane: Plane, *, exact_friction: bool = False
) -> tuple[Array, Array, Array, Array]:
    """Virtual force-sensor data of the KON model in Ti, eq. E.16–E.23.

    Returns (Ti F_K,virt, Ti M_K,virt, Ti F_L,virt, Ti M_L,virt), each (3,) [N, N m]: the sum
    of the contact forces of each foot and their moments about K / L, rotated by A_TiI.
    """
    F = contact_point_forces(x, u, params, plane, exact_friction=exact_friction)
    r, _ = kin.contact_points(x, u, params.robot, plane)
    rK, rL = kin.sensor_points(x, u, params.robot, plane)
    AT = kin.rotation_IT(kin.split_state(x)[0], plane).T
    FK = F[0] + F[1]
    FL = F[2] + F[3]
    MK = jnp.cross(r[0] - rK, F[0]) + jnp.cross(r[1] - rK, F[1])
    ML = jnp.cross(r[2] - rL, F[2]) + jnp.cross(r[3] - rL, F[3])
    return kin.matvec(AT, FK), kin.matvec(AT, MK), kin.matvec(AT, FL), kin.matvec(AT, ML)


# ----------------------------------------------------------------------------------------------
# h vector (D.46), accelerations (D.49), state functions (2.9 / 2.10)
# ----------------------------------------------------------------------------------------------
def h_vector(
    x: Array, u: PlaneInput, robot: RobotParams, F_e: Array, M_e: Array, plane: Plane
) -> Array:
    """h_i of eq. D.46 (= sum of T_hi1..T_hi4, D.52/D.53) for given applied F_e, M_e in I.

    h_i = (-theta_i ddbeta_i, 0, 0) + J_Ti^T {F_e - m A_ITi d_i} + J_Ri^T M_e,
    d_i = ddr_COM + 2 omega_Ti x dr_COM + omega_Ti x (omega_Ti x r_COM)   (D.59, all in Ti).
    Returns (3,) [N m, N, N].
    """
    phi, dphi = kin.split_state(x)[0], kin.split_state(x)[3]
    A = kin.rotation_IT(phi, plane)
    w = kin.omega_T(dphi, plane)
    r, dr, ddr = _arr(u.r_com), _arr(u.dr_com), _arr(u.ddr_com)
    d = ddr + 2.0 * jnp.cross(w, dr) + jnp.cross(w, jnp.cross(w, r))
    JT = kin.jacobian_translation(phi, r, plane)
    JR = kin.jacobian_rotation(plane)
    th = _theta(u, robot, plane)
    T1 = jnp.stack([-th * u.ddbeta, jnp.zeros_like(th), jnp.zeros_like(th)]).astype(jnp.float64)
    return T1 + kin.matvec(JT.T, F_e - robot.m * kin.matvec(A, d)) + kin.matvec(JR.T, M_e)


def _solve(Minv_or_M: Array, h: Array, mass_solve: str) -> Array:
    if mass_solve == "closed":
        return kin.matvec(Minv_or_M, h)
    return jnp.linalg.solve(Minv_or_M, h)


def _mass_operator(x: Array, u: PlaneInput, robot: RobotParams, plane: Plane,
                   mass_solve: str) -> Array:
    if mass_solve == "closed":
        return mass_matrix_inverse(x, u, robot, plane)
    if mass_solve == "linalg":
        return mass_matrix(x, u, robot, plane)
    raise ValueError(f"mass_solve must be 'closed' or 'linalg', got {mass_solve!r}")


def accelerations_kms(
    x: Array, u: PlaneInput, params: BipedParams | RobotParams, plane: Plane, *,
    mass_solve: str = "closed"
) -> Array:
    """ddq_i = M_i^{-1} h_i of the KMS model (eq. D.49 with D.20–D.23), shape (3,)."""
    robot = params.robot if isinstance(params, BipedParams) else params
    F_e, M_e = applied_wrench_kms(x, u, robot, plane)
    h = h_vector(x, u, robot, F_e, M_e, plane)
    return _solve(_mass_operator(x, u, robot, plane, mass_solve), h, mass_solve)


def accelerations_kon(
    x: Array,
    u: PlaneInput,
    params: BipedParams,
    plane: Plane,
    *,
    exact_friction: bool = False,
    mass_solve: str = "closed",
) -> Array:
    """ddq_i = M_i^{-1} h_i of the KON model (eq. D.49 with D.32–D.36), shape (3,)."""
    F_e, M_e = applied_wrench_kon(x, u, params, plane, exact_friction=exact_friction)
    h = h_vector(x, u, params.robot, F_e, M_e, plane)
    return _solve(_mass_operator(x, u, params.robot, plane, mass_solve), h, mass_solve)


def f_kms(
    x: Array,
    u: PlaneInput,
    t: Array,
    params: BipedParams | RobotParams,
    *,
    plane: Plane,
    mass_solve: str = "closed",
) -> Array:
    """State function of the KMS model, dx_i/dt = (dq_i, M_i^{-1} h_i), eq. 2.9 / 2.10.

    Args:
        x: (6,) state x_i = (phi, z, y|x, dphi, dz, dy|dx) [rad, m, m, rad/s, m/s, m/s].
        u: :class:`PlaneInput` of the step (the wrench fields are used).
        t: time [s] (unused: the time dependence comes through ``u``).
        params: :class:`BipedParams` (or just the :class:`RobotParams`).
        plane: ``"V"`` or ``"S"`` (static).
        mass_solve: ``"closed"`` (D.50, default) or ``"linalg"`` (``jnp.linalg.solve``).
    Returns: (6,) dx/dt.
    """
    del t
    x = _arr(x)
    ddq = accelerations_kms(x, u, params, plane, mass_solve=mass_solve)
    return jnp.concatenate([x[3:6], ddq])


def f_kon(
    x: Array,
    u: PlaneInput,
    t: Array,
    params: BipedParams,
    *,
    plane: Plane,
    exact_friction: bool = False,
    mass_solve: str = "closed",
) -> Array:
    """State function of the KON model, dx_i/dt = (dq_i, M_i^{-1} h_i), eq. 2.9 / 2.10.

    Args:
        x: (6,) state x_i = (phi, z, y|x, dphi, dz, dy|dx) [rad, m, m, rad/s, m/s, m/s].
        u: :class:`PlaneInput` of the step (geometry and foot tilt corrections).
        t: time [s] (unused: the time dependence comes through ``u``).
        params: :class:`BipedParams` (robot and contact parameters).
        plane: ``"V"`` or ``"S"`` (static).
        exact_friction: use ``jnp.arctan`` (eq. C.42) instead of the series C.55 (static).
        mass_solve: ``"closed"`` (D.50, default) or ``"linalg"`` (static).
    Returns: (6,) dx/dt.
    """
    del t
    x = _arr(x)
    ddq = accelerations_kon(x, u, params, plane, exact_friction=exact_friction,
                            mass_solve=mass_solve)
    return jnp.concatenate([x[3:6], ddq])


# ----------------------------------------------------------------------------------------------
# The front plane's state function in components (what the estimators run)
# ----------------------------------------------------------------------------------------------
_RIGHT = (True, True, False, False)  # contact points A, B on the right foot, C, D on the left


def _turn(c: Array, s: Array, a: Array, b: Array) -> tuple[Array, Array]:
    """The front plane's rotation (B.2, about -x) of the in-plane components (y, z) = (a, b)."""
    return c * a + s * b, c * b - s * a


def f_front(x: Array, u: PlaneInput, t: Array, params: BipedParams, *, model: ModelName = "KON",
            exact_friction: bool = False) -> Array:
    """The front plane's state function (:func:`f_kon` / :func:`f_kms` with ``plane="V"``)
    written out in the plane's two components (y, z), shape (6,).

    The same equations (B.5-B.13, B.42-B.51, D.20-D.23, D.32-D.36, D.46, D.50), without the
    3-vectors, 3 x 3 matrices and stacks of the thesis's notation, whose third component is
    zero or unused in a plane: the rotation A_IT keeps x, omega_T x r is (dphi r_z, -dphi r_y),
    only M_e's x component drives phi, and h, M^-1 h are expanded by hand. On CPU every
    ``jnp.stack`` of those vectors was a separate kernel, under ``jax.jacfwd`` and in every
    Newton pass; written out, the model and its Jacobian compile to a few fused loops. Equal
    to :func:`f_kon` / :func:`f_kms` to rounding (``tests/biped/test_dynamics.py``), so the
    side plane runs it too through :func:`as_front_plane`. Args and units as :func:`f_kon`;
    ``u.geometry`` None takes the front plane's own (:func:`plane_geometry`).
    """
    del t
    robot = params.robot
    geo = plane_geometry(robot, "V") if u.geometry is None else u.geometry
    x = _arr(x)
    phi, z, h, dphi, dz, dh = (x[..., i] for i in range(6))
    c, s = jnp.cos(phi), jnp.sin(phi)
    m, th = robot.m, geo.theta

    def point(r_P, dr_P):  # point_in_I: I r_P, I dr_P (y, z)
        ry, rz = _turn(c, s, r_P[..., 1], r_P[..., 2])
        vy, vz = _turn(c, s, dr_P[..., 1] + dphi * r_P[..., 2], dr_P[..., 2] - dphi * r_P[..., 1])
        return h + ry, z + rz, dh + vy, dz + vz

    rcy, rcz, _, _ = point(_arr(u.r_com), _arr(u.dr_com))
    rEy, rEz, drEy, drEz = point(_arr(u.r_E), _arr(u.dr_E))
    rFy, rFz, drFy, drFz = point(_arr(u.r_F), _arr(u.dr_F))
    ar, al = phi + u.alpha_r, phi + u.alpha_l
    cr, sr, cl, sl = jnp.cos(ar), jnp.sin(ar), jnp.cos(al), jnp.sin(al)
    F_ext = _arr(u.F_ext)
    if str(model).upper() == "KON":  # D.32-D.36 at A, B, C, D (B.42-B.51)
        right = jnp.asarray(_RIGHT)
        foot = lambda a, b: jnp.where(right, a[..., None], b[..., None])  # noqa: E731
        o = geo.contact
        co, so, da = foot(cr, cl) * o, foot(sr, sl) * o, foot(dphi + u.dalpha_r, dphi + u.dalpha_l)
        ry, rz = foot(rEy, rFy) + co, foot(rEz, rFz) - so
        dry, drz = foot(drEy, drFy) - da * so, foot(drEz, drFz) - da * co
        fN, fT = _contact.contact_forces(rz - u.ground, drz - u.dground,
                                         jnp.broadcast_to(dry, jnp.shape(u.ground)),
                                         params.contact, exact=exact_friction)
        if fN.ndim > ry.ndim:  # ground (k, 4): k pads per point, summed
            fN, fT = jnp.sum(fN, -2), jnp.sum(fT, -2)
        Fy = jnp.sum(fT, -1) + F_ext[..., 1]
        Fz = jnp.sum(fN, -1) + F_ext[..., 2] - m * robot.g
        Mx = jnp.sum((ry - rcy[..., None]) * fN - (rz - rcz[..., None]) * fT, -1)
    elif str(model).upper() == "KMS":  # D.20-D.23 with K, L (B.10, B.11)
        FK, FL, MK, ML = (_arr(v) for v in (u.F_K, u.F_L, u.M_K, u.M_L))
        oK, oL = geo.sensor[..., 0], geo.sensor[..., 1]
        rKy, rKz = _turn(cr, sr, oK, robot.w)
        rLy, rLz = _turn(cl, sl, oL, robot.w)
        FKy, FKz = _turn(c, s, FK[..., 1], FK[..., 2])
        FLy, FLz = _turn(c, s, FL[..., 1], FL[..., 2])
        Fy = FKy + FLy + F_ext[..., 1]
        Fz = FKz + FLz + F_ext[..., 2] - m * robot.g
        Mx = (MK[..., 0] + ML[..., 0]
              + (rEy + rKy - rcy) * FKz - (rEz + rKz - rcz) * FKy
              + (rFy + rLy - rcy) * FLz - (rFz + rLz - rcz) * FLy)
    else:
        raise ValueError(f"model must be 'KMS' or 'KON', got {model!r}")
    r, dr, ddr = _arr(u.r_com), _arr(u.dr_com), _arr(u.ddr_com)
    # h of D.46: J_T^T (F_e - m A d) + J_R^T M_e, d = ddr + 2 w x dr + w x (w x r) in T
    Ady, Adz = _turn(c, s, ddr[..., 1] + 2.0 * dphi * dr[..., 2] - dphi**2 * r[..., 1],
                     ddr[..., 2] - 2.0 * dphi * dr[..., 1] - dphi**2 * r[..., 2])
    vy, vz = Fy - m * Ady, Fz - m * Adz
    k1 = r[..., 2] * c - r[..., 1] * s  # B.17
    k2 = -r[..., 2] * s - r[..., 1] * c
    h0 = -th * u.ddbeta + k1 * vy + k2 * vz - Mx
    # M^-1 h, D.50. The k1 vy + k2 vz terms cancel in exact arithmetic; kept, so that the
    # rounding is f_kon's (written as -ddbeta - Mx / theta the estimates move by 7e-10)
    ddphi = (h0 - k2 * vz - k1 * vy) / th
    return jnp.stack([dphi, dz, dh, ddphi, vz / m - k2 * ddphi, vy / m - k1 * ddphi], -1)


@functools.lru_cache(maxsize=None)
def state_function(
    model: ModelName,
    plane: Plane,
    *,
    exact_friction: bool = False,
    mass_solve: str = "closed",
) -> Callable[[Array, PlaneInput, Array, BipedParams], Array]:
    """The state function ``f(x, u, t, params) -> dx/dt (6,)`` of one model and plane.

    ``model`` ``"KMS"`` or ``"KON"``; ``plane`` ``"V"`` or ``"S"``. The options are bound
    statically. The result is a ``jax.jit`` function, one per option set (cached): an
    estimator's program calls it a dozen times per step (Newton iterations, Jacobians, the
    measurement model), and as a nested ``jit`` it is traced once and then transformed as a
    jaxpr, which cut the default estimator's tracing time by 40 %. It composes with
    ``jit``/``vmap``/``jacfwd``/``grad`` like the plain function. The front plane's (with
    ``mass_solve="closed"``, what both estimators run for both planes) is :func:`f_front`,
    the same equations in components; the others are :func:`f_kon` / :func:`f_kms`.
    """
    kin._check_plane(plane)
    model_u = str(model).upper()
    if plane == "V" and mass_solve == "closed" and model_u in ("KMS", "KON"):

        def f(x: Array, u: PlaneInput, t: Array, params: BipedParams) -> Array:
            return f_front(x, u, t, params, model=model, exact_friction=exact_friction)

    elif model_u == "KMS":

        def f(x: Array, u: PlaneInput, t: Array, params: BipedParams) -> Array:
            return f_kms(x, u, t, params, plane=plane, mass_solve=mass_solve)

    elif model_u == "KON":

        def f(x: Array, u: PlaneInput, t: Array, params: BipedParams) -> Array:
            return f_kon(
                x, u, t, params, plane=plane, exact_friction=exact_friction, mass_solve=mass_solve
            )

    else:
        raise ValueError(f"model must be 'KMS' or 'KON', got {model!r}")
    f.__name__ = f"f_{model_u.lower()}_{plane}"
    return jax.jit(f)
