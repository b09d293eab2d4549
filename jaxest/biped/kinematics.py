"""Model geometry and kinematics of the seed thesis, appendix B, for both planes.

Planes (``plane`` is a static string argument everywhere):

* ``"V"`` – front view, YZ plane. State x_V = (phi_V, z_V, y_V, dphi_V, dz_V, dy_V) (eq. B.1),
  q_V = (phi_V, z_V, y_V). phi_V is a rotation about -x: A_ITV (B.2), omega_TV = (-dphi_V,0,0).
* ``"S"`` – side view, XZ plane. State x_S = (phi_S, z_S, x_S, dphi_S, dz_S, dx_S) (eq. B.1),
  q_S = (phi_S, z_S, x_S). phi_S is a rotation about +y: A_ITS (B.22), omega_TS = (0,dphi_S,0).

Vectors are 3-vectors in the full frame (x, y, z), as in the thesis; a plane only uses its two
in-plane components (V: y, z; S: x, z). With A_IT, T's z axis in I is (0, sin phi_V, cos phi_V)
in V and (sin phi_S, 0, cos phi_S) in S (LOG_FORMAT.md, "Frames").

The time-varying geometry (table B.1) comes from a :class:`PlaneInput`
``u`` (planned COM position/velocity/acceleration, foot node points E, F and their velocities,
torso tilt beta_i and its derivatives, foot tilt corrections alpha_ri, alpha_li and their
rates), all expressed in Ti. Any object with those attribute names works.

Points (all returned in I):

* COM (B.7, B.13, B.15 / B.27, B.33, B.35), foot node points E, F (B.8, B.9, B.46, B.47 /
  B.28, B.29, B.66, B.67),
* force-sensor points K, L (B.10, B.11 / B.30, B.31),
* contact points A, B (right foot, about E) and C, D (left foot, about F)
  (B.42–B.45, B.48–B.51 / B.62–B.65, B.68–B.71).

Also the helper terms k_i1, k_i2 (B.17 / B.37), k_i3 (D.47 / D.48) and the Jacobians of
translation and rotation J_Ti (D.9 / D.17) and J_Ri (D.4 / D.12) used by the mass matrix.

Jacobians with respect to the state are not coded here (the EKF takes them by ``jax.jacfwd``);
the thesis's hand derivatives (B.16 ff., D.10, D.18, ...) are only used as test references.
"""

from __future__ import annotations

from typing import Any, Literal, NamedTuple

import jaxest  # noqa: F401  (enables jax_enable_x64 before any array is created)
import jax.numpy as jnp

from jaxest.biped.params import RobotParams

Array = Any
Plane = Literal["V", "S"]


class PlaneInput(NamedTuple):
    """Per-step inputs of one plane's model, everything expressed in the planning frame Ti.

    Positions are 3-vectors (x, y, z) in T; a plane uses its two in-plane components. Any
    leaf may carry extra leading axes (e.g. a time axis T) for ``vmap``/``scan``.

    Geometry (both models, table B.1):
        r_com, dr_com, ddr_com: (3,)  Ti r_COMi, its rate and acceleration [m, m/s, m/s²]
        r_E, dr_E: (3,)  right foot node point E and its rate [m, m/s]; r_E includes the
                         force controller's height correction Δ_T r_E,3 (eq. 3.40)
        r_F, dr_F: (3,)  left foot node point F and its rate [m, m/s]; r_F includes
                         Δ_T r_F,3 (eq. 3.41)
        beta, dbeta, ddbeta: ()  torso tilt Ti beta_i relative to Ti and its derivatives
                         [rad, rad/s, rad/s²] (same sign as phi_i)
        alpha_r, alpha_l: ()  foot tilt corrections Ti alpha_ri, Ti alpha_li [rad]
        dalpha_r, dalpha_l: ()  their rates [rad/s]  (u_cont of eq. 2.12)
    Measured ankle wrenches (KMS only, u_KMS of eq. 2.11; ignored by KON):
        F_K, M_K: (3,)  force [N] and moment [N m] of the right foot on the robot at K, in Ti,
                        reduced to the plane as in eq. E.12–E.15 (V keeps F_2, F_3, M_1; S keeps
                        F_1, F_3, M_2)
        F_L, M_L: (3,)  the same for the left foot at L
    Disturbances (the simulator's, or the estimator's external-force extension):
        F_ext: (3,)  unplanned force at the COM, in I [N] (a push); zeros normally
        ground: (4,) ground height z_I under the contact points A, B, C, D [m] (a board);
                     zeros for flat ground (KON only); or (k, 4): the ground under each of
                     k pads per point (the sole's corners), each with its own contact law
        dground: (4,) or (k, 4), its rate [m/s] (zeros for a ground at rest): the contact
                     damper sees dg_N = dr_j,3 - dground_j
    Plane data (optional, see :func:`jaxest.biped.dynamics.as_front_plane`):
        geometry: :class:`jaxest.biped.dynamics.PlaneGeometry` or None (None: the plane's
                  own, from the robot)
    """

    r_com: Array
    dr_com: Array
    ddr_com: Array
    r_E: Array
    dr_E: Array
    r_F: Array
    dr_F: Array
    beta: Array
    dbeta: Array
    ddbeta: Array
    alpha_r: Array
    alpha_l: Array
    dalpha_r: Array
    dalpha_l: Array
    F_K: Array
    M_K: Array
    F_L: Array
    M_L: Array
    F_ext: Array
    ground: Array
    dground: Array
    geometry: Any = None  # jaxest.biped.dynamics.PlaneGeometry | None




def matvec(A: Array, v: Array) -> Array:
    """A v for (..., 3, 3) and (..., 3), as elementwise products and sums.

    The same arithmetic as ``A @ v``, but XLA fuses it with the elementwise code around it; a
    ``dot`` is a separate call on CPU, and under ``jax.jacfwd`` every one became a batched
    product over the tangents. This is the most frequent operation of the state function.
    """
    return A[..., 0] * v[..., None, 0] + A[..., 1] * v[..., None, 1] + A[..., 2] * v[..., None, 2]


def _check_plane(plane: str) -> None:
    if plane not in ("V", "S"):
        raise ValueError(f"plane must be 'V' or 'S', got {plane!r}")


def horizontal_index(plane: Plane) -> int:
    """Index of the in-plane horizontal axis: 1 (y) for V, 0 (x) for S (eq. D.34 / D.35)."""
    _check_plane(plane)
    return 1 if plane == "V" else 0


def _mat(rows: list[list[Array]]) -> Array:
    return jnp.stack([jnp.stack(r, axis=-1) for r in rows], axis=-2)


def rotation(angle: Array, plane: Plane) -> Array:
    """Planar rotation matrix of the thesis, shape (..., 3, 3).

    V (B.2–B.4):  [[1, 0, 0], [0, cos, sin], [0, -sin, cos]]   (rotation by ``angle`` about -x)
    S (B.22–B.24): [[cos, 0, sin], [0, 1, 0], [-sin, 0, cos]]  (rotation by ``angle`` about +y)

    With angle = phi_i this is A_ITi; with angle = phi_i + alpha_ri (alpha_li) it is A_IEi
    (A_IFi), the right (left) foot frame.
    """
    _check_plane(plane)
    a = jnp.asarray(angle, dtype=jnp.float64)
    c, s = jnp.cos(a), jnp.sin(a)
    o, z = jnp.ones_like(c), jnp.zeros_like(c)
    if plane == "V":
        return _mat([[o, z, z], [z, c, s], [z, -s, c]])
    return _mat([[c, z, s], [z, o, z], [-s, z, c]])


def rotation_derivative(angle: Array, plane: Plane) -> Array:
    """d rotation / d angle, shape (..., 3, 3) (eq. D.28 / D.29 for A_ITV / A_ITS)."""
    _check_plane(plane)
    a = jnp.asarray(angle, dtype=jnp.float64)
    c, s = jnp.cos(a), jnp.sin(a)
    z = jnp.zeros_like(c)
    if plane == "V":
        return _mat([[z, z, z], [z, -s, c], [z, -c, -s]])
    return _mat([[-s, z, c], [z, z, z], [-c, z, -s]])


def rotation_IT(phi: Array, plane: Plane) -> Array:
    """A_ITV (B.2) or A_ITS (B.22): T-frame vectors into I, shape (..., 3, 3)."""
    return rotation(phi, plane)


def axis_vector(value: Array, plane: Plane) -> Array:
    """The planar rotation axis scaled by ``value``: (-value, 0, 0) in V, (0, value, 0) in S.

    With value = dphi_i this is omega_Ti (B.6 / B.26, identical in T and I); with ddphi_i it is
    domega_Ti (B.6 / B.26, E.9).
    """
    _check_plane(plane)
    v = jnp.asarray(value, dtype=jnp.float64)
    z = jnp.zeros_like(v)
    return jnp.stack([-v, z, z] if plane == "V" else [z, v, z], axis=-1)


def omega_T(dphi: Array, plane: Plane) -> Array:
    """Angular velocity of Ti, omega_TV = (-dphi_V, 0, 0) (B.6) / omega_TS = (0, dphi_S, 0)
    (B.26)."""
    return axis_vector(dphi, plane)


def split_state(x: Array) -> tuple[Array, Array, Array, Array, Array, Array]:
    """(phi, z, h, dphi, dz, dh) from x_i (6,), h = y_V (V) or x_S (S), eq. B.1."""
    x = jnp.asarray(x, dtype=jnp.float64)
    return x[..., 0], x[..., 1], x[..., 2], x[..., 3], x[..., 4], x[..., 5]


def frame_T(x: Array, plane: Plane) -> tuple[Array, Array]:
    """Position and velocity of Ti's origin in I, (B.5) / (B.25), each (3,).

    V: r_TV = (0, y_V, z_V); S: r_TS = (x_S, 0, z_S).
    """
    _check_plane(plane)
    _, z, h, _, dz, dh = split_state(x)
    zero = jnp.zeros_like(z)
    if plane == "V":
        return jnp.stack([zero, h, z], -1), jnp.stack([zero, dh, dz], -1)
    return jnp.stack([h, zero, z], -1), jnp.stack([dh, zero, dz], -1)


def frame_T_acceleration(ddq: Array, plane: Plane) -> Array:
    """ddr_Ti in I from ddq_i = (ddphi, ddz, ddh), (B.5) / (B.25), shape (3,)."""
    _check_plane(plane)
    ddq = jnp.asarray(ddq, dtype=jnp.float64)
    ddz, ddh = ddq[..., 1], ddq[..., 2]
    zero = jnp.zeros_like(ddz)
    if plane == "V":
        return jnp.stack([zero, ddh, ddz], -1)
    return jnp.stack([ddh, zero, ddz], -1)


def point_in_I(x: Array, r_P: Array, dr_P: Array, plane: Plane) -> tuple[Array, Array]:
    """Position and velocity in I of a point P given in Ti with its rate in Ti.

    I r_P = I r_T + A_IT Ti r_P                                   (B.7–B.9, B.27–B.29)
    I dr_P = I dr_T + A_IT (Ti dr_P + Ti omega_T x Ti r_P)        (B.13, B.46, B.47, B.33, ...)

    Args: x (6,), r_P (3,) [m], dr_P (3,) [m/s]. Returns ((3,), (3,)).
    """
    phi, dphi = split_state(x)[0], split_state(x)[3]
    A = rotation_IT(phi, plane)
    w = omega_T(dphi, plane)
    rT, drT = frame_T(x, plane)
    r_P = jnp.asarray(r_P, dtype=jnp.float64)
    dr_P = jnp.asarray(dr_P, dtype=jnp.float64)
    r = rT + matvec(A, r_P)
    dr = drT + matvec(A, dr_P + jnp.cross(w, r_P))
    return r, dr


# ----------------------------------------------------------------------------------------------
# Centre of mass and body rotation
# ----------------------------------------------------------------------------------------------
def com_position(x: Array, u: PlaneInput, plane: Plane) -> Array:
    """I r_COMi = I r_Ti + A_ITi Ti r_COMi [m], (B.7) / (B.27), shape (3,)."""
    return point_in_I(x, u.r_com, u.dr_com, plane)[0]


def com_velocity(x: Array, u: PlaneInput, plane: Plane) -> Array:
    """I dr_COMi [m/s], (B.13) / (B.33), shape (3,)."""
    return point_in_I(x, u.r_com, u.dr_com, plane)[1]


def com_acceleration(x: Array, ddq: Array, u: PlaneInput, plane: Plane) -> Array:
    """I ddr_COMi [m/s²], (B.15) / (B.35), shape (3,).

    ddr_T + A_IT (ddr_COM + domega_T x r_COM + 2 omega_T x dr_COM + omega_T x (omega_T x r_COM)),
    with ddq = (ddphi, ddz, ddh) the generalised accelerations (e.g. from the equations of
    motion) and the plan's COM position/velocity/acceleration in Ti.
    """
    phi, dphi = split_state(x)[0], split_state(x)[3]
    ddq = jnp.asarray(ddq, dtype=jnp.float64)
    A = rotation_IT(phi, plane)
    w = omega_T(dphi, plane)
    dw = axis_vector(ddq[..., 0], plane)
    r, dr, ddr = (jnp.asarray(v, dtype=jnp.float64) for v in (u.r_com, u.dr_com, u.ddr_com))
    rel = ddr + jnp.cross(dw, r) + 2.0 * jnp.cross(w, dr) + jnp.cross(w, jnp.cross(w, r))
    return frame_T_acceleration(ddq, plane) + matvec(A, rel)


def omega_body(x: Array, u: PlaneInput, plane: Plane) -> Array:
    """Angular velocity of the body, I omega_mV = (-dphi_V - dbeta_V, 0, 0) (B.12) /
    I omega_mS = (0, dphi_S + dbeta_S, 0) (B.32) [rad/s], shape (3,)."""
    return axis_vector(split_state(x)[3] + jnp.asarray(u.dbeta, dtype=jnp.float64), plane)


def domega_body(ddphi: Array, u: PlaneInput, plane: Plane) -> Array:
    """Angular acceleration of the body (B.14) / (B.34) [rad/s²], shape (3,)."""
    return axis_vector(jnp.asarray(ddphi, dtype=jnp.float64) + u.ddbeta, plane)


def k_terms(phi: Array, r_com: Array, plane: Plane) -> tuple[Array, Array, Array]:
    """Helper terms of the mass matrix, k_i1, k_i2 (B.17 / B.37) and k_i3 (D.47 / D.48).

    With r = Ti r_COMi and h = 2 (y) for V, 1 (x) for S (1-based thesis indices):
        k_i1 = r_3 cos(phi) - r_h sin(phi),   k_i2 = -r_3 sin(phi) - r_h cos(phi),
        k_i3 = k_i1^2 + k_i2^2 = r_h^2 + r_3^2.
    (k_i1, k_i2) = d(I r_COM)_(h, z) / d phi, the lever of the COM about Ti's origin in I.
    """
    hi = horizontal_index(plane)
    r = jnp.asarray(r_com, dtype=jnp.float64)
    c, s = jnp.cos(phi), jnp.sin(phi)
    rh, r3 = r[..., hi], r[..., 2]
    k1 = r3 * c - rh * s
    k2 = -r3 * s - rh * c
    return k1, k2, k1**2 + k2**2


def jacobian_translation(phi: Array, r_com: Array, plane: Plane) -> Array:
    """I J_Ti = d(I dr_COMi)/d(dq_i), shape (3, 3), (D.9) / (D.17).

    V: [[0, 0, 0], [k1, 0, 1], [k2, 1, 0]];  S: [[k1, 0, 1], [0, 0, 0], [k2, 1, 0]].
    """
    k1, k2, _ = k_terms(phi, r_com, plane)
    o, z = jnp.ones_like(k1), jnp.zeros_like(k1)
    if plane == "V":
        return _mat([[z, z, z], [k1, z, o], [k2, o, z]])
    return _mat([[k1, z, o], [z, z, z], [k2, o, z]])


def jacobian_rotation(plane: Plane) -> Array:
    """I J_Ri = d(I omega_mi)/d(dq_i), shape (3, 3), (D.4) / (D.12).

    V: [[-1, 0, 0], 0, 0];  S: [0, [1, 0, 0], 0].
    """
    _check_plane(plane)
    J = jnp.zeros((3, 3), dtype=jnp.float64)
    return J.at[0, 0].set(-1.0) if plane == "V" else J.at[1, 0].set(1.0)


# ----------------------------------------------------------------------------------------------
# Feet: node points, force-sensor points, contact points
# ----------------------------------------------------------------------------------------------
def foot_nodes(x: Array, u: PlaneInput, plane: Plane) -> tuple[Array, Array, Array, Array]:
    """(r_E, dr_E, r_F, dr_F) in I, each (3,), eq. B.8, B.9, B.46, B.47 / B.28, B.29, B.66, B.67.

    ``u.r_E``/``u.r_F`` already include the force controller's height corrections (eq. 3.40,
    3.41) when built by :func:`jaxest.biped.dynamics.plane_input`.
    """
    rE, drE = point_in_I(x, u.r_E, u.dr_E, plane)
    rF, drF = point_in_I(x, u.r_F, u.dr_F, plane)
    return rE, drE, rF, drF


def foot_angles(x: Array, u: PlaneInput) -> tuple[Array, Array, Array, Array]:
    """Foot-frame angles and rates (phi + alpha_r, phi + alpha_l, dphi + dalpha_r,
    dphi + dalpha_l) of A_IEi / A_IFi (B.3, B.4, B.23, B.24) and of eq. B.48–B.51, B.68–B.71."""
    phi, dphi = split_state(x)[0], split_state(x)[3]
    return (
        phi + u.alpha_r,
        phi + u.alpha_l,
        dphi + u.dalpha_r,
        dphi + u.dalpha_l,
    )


def sensor_offsets(robot: RobotParams, plane: Plane) -> tuple[Array, Array]:
    """Offsets of K from E and of L from F in the foot frames, each (3,).

    V: Ev r_KV = (0, v, w), Fv r_LV = (0, -v, w)   (B.10, B.11)
    S: Es r_KS = (u, 0, w), Fs r_LS = (u, 0, w)    (B.30, B.31)
    """
    _check_plane(plane)
    z = jnp.zeros_like(jnp.asarray(robot.w, dtype=jnp.float64))
    if plane == "V":
        return jnp.stack([z, z + robot.v, z + robot.w]), jnp.stack([z, z - robot.v, z + robot.w])
    return jnp.stack([z + robot.u, z, z + robot.w]), jnp.stack([z + robot.u, z, z + robot.w])


def sensor_points(x: Array, u: PlaneInput, robot: RobotParams, plane: Plane) -> tuple[Array, Array]:
    """Force-sensor points (r_K, r_L) in I [m], each (3,), eq. B.10, B.11 / B.30, B.31.

    r_K = r_E + A_IE E r_K,  r_L = r_F + A_IF F r_L.
    """
    rE, _, rF, _ = foot_nodes(x, u, plane)
    ar, al, _, _ = foot_angles(x, u)
    oK, oL = sensor_offsets(robot, plane) if u.geometry is None else _front(
        u.geometry.sensor, robot.w)
    return rE + matvec(rotation(ar, plane), oK), rF + matvec(rotation(al, plane), oL)


def contact_offsets(robot: RobotParams, plane: Plane) -> Array:
    """Offsets of the contact points A, B (from E) and C, D (from F) in the foot frames, (4, 3).

    V (B.42–B.45): A (0, -b2, 0), B (0, b1, 0), C (0, -b1, 0), D (0, b2, 0)
    S (B.62–B.65): A (-l1, 0, 0), B (l2, 0, 0), C (-l1, 0, 0), D (l2, 0, 0)
    """
    _check_plane(plane)
    z = jnp.zeros_like(jnp.asarray(robot.b1, dtype=jnp.float64))
    if plane == "V":
        rows = [[z, -robot.b2 + z, z], [z, robot.b1 + z, z],
                [z, -robot.b1 + z, z], [z, robot.b2 + z, z]]
    else:
        rows = [[-robot.l1 + z, z, z], [robot.l2 + z, z, z],
                [-robot.l1 + z, z, z], [robot.l2 + z, z, z]]
    return _mat(rows)


def _front(horizontal: Array, vertical: Array = 0.0) -> Array:
    """Offsets (k, 3) in the front plane's foot frame from their horizontal (y) parts (k,)
    and a common vertical part: the points of an input's :class:`PlaneGeometry`."""
    h = jnp.asarray(horizontal, dtype=jnp.float64)
    z = jnp.zeros_like(h)
    return jnp.stack([z, h, z + vertical], -1)


def contact_points(x: Array, u: PlaneInput, robot: RobotParams,
                   plane: Plane) -> tuple[Array, Array]:
    """Positions and velocities in I of the contact points A, B, C, D, each (4, 3).

    r_j = r_E|F + A_IE|IF(phi + alpha) o_j                              (B.42–B.45, B.62–B.65)
    dr_j = dr_E|F + (dphi + dalpha) dA_IE|IF/d(angle) o_j               (B.48–B.51, B.68–B.71)

    with o_j from :func:`contact_offsets` (A, B about the right node E with alpha_r; C, D about the
    left node F with alpha_l). Row order A, B, C, D.
    """
    rE, drE, rF, drF = foot_nodes(x, u, plane)
    ar, al, dar, dal = foot_angles(x, u)
    o = contact_offsets(robot, plane) if u.geometry is None else _front(u.geometry.contact)
    Rr, Rl = rotation(ar, plane), rotation(al, plane)
    dRr, dRl = rotation_derivative(ar, plane), rotation_derivative(al, plane)
    r = jnp.stack([rE + matvec(Rr, o[0]), rE + matvec(Rr, o[1]),
                   rF + matvec(Rl, o[2]), rF + matvec(Rl, o[3])])
    dr = jnp.stack(
        [
            drE + dar * matvec(dRr, o[0]),
            drE + dar * matvec(dRr, o[1]),
            drF + dal * matvec(dRl, o[2]),
            drF + dal * matvec(dRl, o[3]),
        ]
    )
    return r, dr


def contact_gaps(x: Array, u: PlaneInput, robot: RobotParams,
                 plane: Plane) -> tuple[Array, Array, Array]:
    """Contact inputs (g_N, dg_N, dg_T) of A, B, C, D, each (4,), eq. D.34 / D.35 (g_N and
    dg_N (k, 4) for a ground (k, 4): one row per pad).

    g_N = I r_j,3 - ground_j (height above the ground, z_I = 0 unless ``u.ground`` raises it),
    dg_N = I dr_j,3 - dground_j, dg_T = I dr_j,2 (V, y) or I dr_j,1 (S, x).
    """
    r, dr = contact_points(x, u, robot, plane)
    hi = horizontal_index(plane)
    return r[:, 2] - u.ground, dr[:, 2] - u.dground, dr[:, hi]
