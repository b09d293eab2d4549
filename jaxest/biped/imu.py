"""IMU preprocessing: from the standard ``/imu`` log fields to the estimator's measurements.

This module implements the transformation of the IMU ("IMS") data of appendix E of the thesis
(P. Seiwald, "Entwicklung eines Zustandsschätzers für zweibeinige Laufroboter", TU München 2015,
eq. E.1–E.9) starting from the fields that the log contract (LOG_FORMAT.md) fixes for
``jaxest.Imu``:

* ``orientation``: unit quaternion ``(x, y, z, w)`` (scalar last) that rotates IMU-frame vectors
  into a gravity-aligned frame (z up). Its yaw is arbitrary and is discarded.
* ``angular_velocity``: gyroscope rate ``omega`` in rad/s, IMU frame (body rates).
* ``linear_acceleration``: specific force ``f`` in m/s^2, IMU frame; reads ``(0, 0, +g)`` when
  level and at rest, i.e. ``f = R^T (a + g e_z)`` with ``a`` the acceleration in I.

and from the plan (``jaxest.Plan``): ``torso_yaw`` (``phi_z``, the planned yaw of the IMU frame
relative to I), ``torso_tilt``/``torso_tilt_rate`` (``beta_V, beta_S`` relative to T and their
rates) and the ideal COM trajectory in T (needed by eq. E.6/E.7 only).

Pipeline (each stage is a pure function, usable on its own):

1. :func:`imu_in_inertial_frame` – the quantities of table E.1 expressed in I: the inclination
   angles ``phi_IMS,-x``, ``phi_IMS,+y`` (measured from ``z_I``), their rates from the gyro, and
   the gravity-free acceleration of the IMU (= COM, appendix E assumption) in I (first term of
   eq. E.6/E.7).
2. :func:`plane_inclinations` – eq. E.1–E.4: ``phi_VIMS``, ``phi_SIMS`` and their rates.
3. :func:`plane_accelerations` – eq. E.6/E.7 with E.9: the acceleration of the planning frame
   origin (TV resp. TS) in I, i.e. the measured ``(y_V'', z~_V'')`` and ``(x_S'', z~_S'')``.
4. :func:`weighted_vertical_acceleration` – eq. E.8.
5. :func:`imu_measurements` – all of the above in one call, returning :class:`ImuMeasurements`
   (the measurement quantities of eq. 3.28).

Orientation in I (the inclination convention of appendix E / LOG_FORMAT.md)
-----------------------------------------------------------------------------
The thesis defines ``phi_z`` as the angle between the x axes about ``+z_I`` (appendix E, text
before fig. E.1), i.e. the heading of the IMU x axis projected onto the horizontal plane. That is
exactly the first angle of a Z-Y-X (yaw-pitch-roll) decomposition, ``psi = atan2(R_10, R_00)``.
We therefore replace the quaternion's heading by the plan's: ``R' = R_z(phi_z - psi(R)) R``
(:func:`quat_replace_yaw`). The IMU z axis in I is ``n = R' e_z``, and

    phi_IMS,+y = atan2(n_x, n_z),        phi_IMS,-x = atan2(n_y, n_z).

These are *not* the Euler roll/pitch angles: with ``phi_z != 0`` the tilt about the IMU's own
axes is distributed onto the I axes by the heading.

Rates (full rotation)
---------------------
With body rates ``omega``, ``dR'/dt = R' [omega]_x`` as long as the difference between the
plan's yaw and the true heading is constant over time (the quaternion's own yaw offset may drift
arbitrarily: a left factor ``R_z(.)`` does not change body rates). Then
``dn/dt = R' (omega x e_z)`` and, differentiating the atan2 definitions,

    dphi_IMS,+y = (n_z dn_x - n_x dn_z) / (n_x^2 + n_z^2),
    dphi_IMS,-x = (n_z dn_y - n_y dn_z) / (n_y^2 + n_z^2).

Approximation switch
--------------------
``approximation="full"`` (default) uses the full orientation ``R'`` everywhere.
``approximation="thesis"`` reproduces eq. E.5, which rotates the IMU data into I with the yaw
only, ``A_IIMS = R_z(phi_z)`` ("Auf eine Drehung um die x- oder y-Achse wird ... verzichtet"):

* accelerations: gravity is first removed in the IMU frame with the measured tilt,
  ``a_IMS = f - g R'^T e_z`` (the thesis's ``x''_IMS, y''_IMS, z''_IMS`` are gravity-free, since
  eq. E.6 compares them with gravity-free model accelerations), then ``a_I ~= R_z(phi_z) a_IMS``.
  The error is of first order in the tilt times ``|a|`` (second order for the vertical part of a
  vertical acceleration); it vanishes at zero tilt and at rest.
* rates: ``omega_I ~= R_z(phi_z) omega``, ``dphi_IMS,-x ~= -omega_I,x``,
  ``dphi_IMS,+y ~= omega_I,y``. The error is of second order in the tilt (times ``|omega|``).
* the inclination angles themselves are the same in both modes (the thesis takes them from the
  IMU directly; there is nothing to approximate).

JAX notes
---------
All functions are pure and broadcast over leading (time/batch) axes: a field documented as
``[..., 3]`` may carry any leading shape, and all inputs of one call must broadcast against each
other. ``approximation`` is a Python string and must be static under :func:`jax.jit` (close over
it or pass it via ``static_argnames``). Everything is differentiable (away from the degenerate
orientations where ``n`` is horizontal or the IMU x axis is vertical). Import :mod:`jaxest`
first so that float64 is enabled.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Literal, NamedTuple

import jax.numpy as jnp

import jaxest  # noqa: F401  (enables jax_enable_x64 before arrays are created)

Array = Any  # a jax.Array (or anything jnp.asarray accepts)
Approximation = Literal["full", "thesis"]

#: Gravitational acceleration of table F.1 (m/s^2); pass the log's ``g`` where it differs.
G_DEFAULT = 9.81
#: Weighting of front and side view in z_I direction, table F.3.
GAMMA_DEFAULT = 0.5

_APPROXIMATIONS = ("full", "thesis")


# --------------------------------------------------------------------------------------------
# PyTree containers
# --------------------------------------------------------------------------------------------


class ImuSample(NamedTuple):
    """One ``/imu`` message (or a stack of them along leading axes), fields as in LOG_FORMAT.md.

    orientation:         [..., 4] quaternion (x, y, z, w), IMU frame -> gravity-aligned frame.
                         Need not be normalised; its yaw is ignored.
    angular_velocity:    [..., 3] rad/s, gyroscope body rates in the IMU frame.
    linear_acceleration: [..., 3] m/s^2, specific force in the IMU frame ((0, 0, +g) at rest).
    """

    orientation: Array
    angular_velocity: Array
    linear_acceleration: Array


class ImuPlan(NamedTuple):
    """The plan fields the IMU preprocessing needs (names as in ``jaxest.Plan``, all in T).

    torso_yaw:        [...]    rad, planned yaw phi_z of the IMU frame relative to I (app. E).
    torso_tilt:       [..., 2] rad, (beta_V, beta_S), upper-body inclination relative to T.
    torso_tilt_rate:  [..., 2] rad/s, their rates.
    com_position:     [..., 3] m, ideal COM position r_COM in T (eq. E.6/E.7 only).
    com_velocity:     [..., 3] m/s, its rate.
    com_acceleration: [..., 3] m/s^2, its second derivative.
    """

    torso_yaw: Array
    torso_tilt: Array
    torso_tilt_rate: Array
    com_position: Array
    com_velocity: Array
    com_acceleration: Array

    @classmethod
    def from_plan(cls, plan: Any) -> "ImuPlan":
        """Pick the six fields from any plan container (a mapping or an object with attributes).

        Works with a ``jaxest.Plan`` message decoded into a dict as well as with another module's
        NamedTuple that uses the LOG_FORMAT.md field names.
        """
        if isinstance(plan, Mapping):
            return cls(*(jnp.asarray(plan[name]) for name in cls._fields))
        return cls(*(jnp.asarray(getattr(plan, name)) for name in cls._fields))


class ImuInertial(NamedTuple):
    """The IMU quantities of table E.1, expressed in I (heading = the plan's torso_yaw).

    phi_mx:       [...]    rad, phi_IMS,-x = atan2(n_y, n_z), inclination about -x_I.
    phi_py:       [...]    rad, phi_IMS,+y = atan2(n_x, n_z), inclination about +y_I.
    dphi_mx:      [...]    rad/s, time derivative of phi_mx.
    dphi_py:      [...]    rad/s, time derivative of phi_py.
    acceleration: [..., 3] m/s^2, gravity-free acceleration of the IMU (= COM) in I, the term
                  A_IIMS (x''_IMS, y''_IMS, z''_IMS) of eq. E.6/E.7.
    """

    phi_mx: Array
    phi_py: Array
    dphi_mx: Array
    dphi_py: Array
    acceleration: Array


class ImuMeasurements(NamedTuple):
    """The prepared measurements of eq. 3.28 (plus intermediate results).

    phi_V:  [...] rad,     phi_VIMS (eq. E.1).
    dphi_V: [...] rad/s,   dphi_VIMS (eq. E.3).
    ddz_V:  [...] m/s^2,   z''_VIMS after the weighting of eq. E.8 (equal to ddz_S).
    ddy_V:  [...] m/s^2,   y''_VIMS (eq. E.6, second component).
    phi_S:  [...] rad,     phi_SIMS (eq. E.2).
    dphi_S: [...] rad/s,   dphi_SIMS (eq. E.4).
    ddz_S:  [...] m/s^2,   z''_SIMS after eq. E.8 (equal to ddz_V).
    ddx_S:  [...] m/s^2,   x''_SIMS (eq. E.7, first component).
    acceleration_V: [..., 3] m/s^2, (x''_VIMS, y''_VIMS, z~''_VIMS), eq. E.6 before E.8.
    acceleration_S: [..., 3] m/s^2, (x''_SIMS, y''_SIMS, z~''_SIMS), eq. E.7 before E.8.
    imu: :class:`ImuInertial`, the table E.1 quantities in I.
    """

    phi_V: Array
    dphi_V: Array
    ddz_V: Array
    ddy_V: Array
    phi_S: Array
    dphi_S: Array
    ddz_S: Array
    ddx_S: Array
    acceleration_V: Array
    acceleration_S: Array
    imu: ImuInertial

    @property
    def z_acc_V(self) -> Array:
        """[..., 4] front-view measurement vector of eq. 3.29: (phi, dphi, z'', y'')_VIMS."""
        return jnp.stack([self.phi_V, self.dphi_V, self.ddz_V, self.ddy_V], axis=-1)

    @property
    def z_acc_S(self) -> Array:
        """[..., 4] side-view measurement vector of eq. 3.29: (phi, dphi, z'', x'')_SIMS."""
        return jnp.stack([self.phi_S, self.dphi_S, self.ddz_S, self.ddx_S], axis=-1)


# --------------------------------------------------------------------------------------------
# Small rotation / quaternion helpers (quaternions stored (x, y, z, w), Hamilton product)
# --------------------------------------------------------------------------------------------


def _check_approximation(approximation: str) -> None:
    if approximation not in _APPROXIMATIONS:
        raise ValueError(
            f"approximation must be one of {_APPROXIMATIONS}, got {approximation!r}"
        )


def _matvec(matrix: Array, vector: Array) -> Array:
    """Broadcasting ``matrix @ vector`` for [..., 3, 3] and [..., 3]."""
    return jnp.matmul(matrix, vector[..., None])[..., 0]


def quat_normalize(q: Array) -> Array:
    """[..., 4] -> [..., 4]: the quaternion scaled to unit norm (undefined for q = 0)."""
    q = jnp.asarray(q)
    return q / jnp.linalg.norm(q, axis=-1, keepdims=True)


def quat_multiply(p: Array, q: Array) -> Array:
    """Hamilton product ``p ⊗ q`` of [..., 4] quaternions (x, y, z, w); rotates by q, then p."""
    p = jnp.asarray(p)
    q = jnp.asarray(q)
    pv, pw = p[..., :3], p[..., 3:]
    qv, qw = q[..., :3], q[..., 3:]
    w = pw * qw - jnp.sum(pv * qv, axis=-1, keepdims=True)
    v = pw * qv + qw * pv + jnp.cross(pv, qv)
    return jnp.concatenate([v, w], axis=-1)


def quat_from_yaw(yaw: Array) -> Array:
    """[...] rad -> [..., 4]: the rotation by ``yaw`` about +z, as (x, y, z, w)."""
    half = 0.5 * jnp.asarray(yaw)
    zero = jnp.zeros_like(half)
    return jnp.stack([zero, zero, jnp.sin(half), jnp.cos(half)], axis=-1)


def quat_to_rotation_matrix(q: Array) -> Array:
    """[..., 4] (x, y, z, w) -> [..., 3, 3] rotation matrix ``R`` with ``v_world = R v_body``.

    The quaternion is normalised first; ``q`` and ``-q`` give the same matrix. Formula of the
    lecture notes (Ott, Hartl-Nesic, eq. 3.73) with the scalar stored last.
    """
    q = quat_normalize(q)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    row0 = jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1)
    row1 = jnp.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1)
    row2 = jnp.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1)
    return jnp.stack([row0, row1, row2], axis=-2)


def rotation_matrix_z(angle: Array) -> Array:
    """[...] rad -> [..., 3, 3]: the rotation by ``angle`` about +z (eq. E.5's A_IIMS)."""
    angle = jnp.asarray(angle)
    c, s = jnp.cos(angle), jnp.sin(angle)
    zero, one = jnp.zeros_like(c), jnp.ones_like(c)
    return jnp.stack(
        [
            jnp.stack([c, -s, zero], -1),
            jnp.stack([s, c, zero], -1),
            jnp.stack([zero, zero, one], -1),
        ],
        axis=-2,
    )


def quat_yaw(q: Array) -> Array:
    """[..., 4] -> [...] rad: heading ``phi_z`` of the body x axis about +z (appendix E).

    This is the angle between the world x axis and the horizontal projection of the body x
    axis, ``atan2(R_10, R_00)`` – the yaw of a Z-Y-X (yaw-pitch-roll) decomposition.
    """
    q = quat_normalize(q)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return jnp.arctan2(2 * (x * y + z * w), 1 - 2 * (y * y + z * z))


def quat_replace_yaw(q: Array, yaw: Array) -> Array:
    """Give the orientation ``q`` the heading ``yaw`` (see :func:`quat_yaw`), keeping its tilt.

    Returns the unit quaternion ``q_z(yaw - quat_yaw(q)) ⊗ q``: a rotation about the world z
    axis applied on the left, so the body z axis keeps its inclination from the vertical.
    """
    q = quat_normalize(q)
    return quat_multiply(quat_from_yaw(jnp.asarray(yaw) - quat_yaw(q)), q)


def quat_remove_yaw(q: Array) -> Array:
    """The orientation ``q`` with its heading set to zero (pure tilt), as a unit quaternion."""
    return quat_replace_yaw(q, jnp.zeros(jnp.shape(q)[:-1]))


def orientation_in_inertial_frame(orientation: Array, torso_yaw: Array) -> Array:
    """[..., 4], [...] -> [..., 3, 3]: ``A_IIMS`` with the plan's heading, IMU -> I.

    The measured tilt of ``orientation`` combined with the heading ``phi_z = torso_yaw``
    (appendix E: "phi_z ... nicht aus der Messung, sondern aus der Vorgabe des
    Planungsprozesses"). This is the full version of eq. E.5.
    """
    return quat_to_rotation_matrix(quat_replace_yaw(orientation, torso_yaw))


def inclination_angles(n: Array) -> tuple[Array, Array]:
    """IMU z axis ``n`` in I, [..., 3] -> (phi_IMS,-x, phi_IMS,+y), each [...] rad.

    ``phi_-x = atan2(n_y, n_z)``, ``phi_+y = atan2(n_x, n_z)`` (appendix E, LOG_FORMAT.md),
    the same signs as the state angles phi_V (about -x, B.2) and phi_S (about +y, B.22).
    """
    return jnp.arctan2(n[..., 1], n[..., 2]), jnp.arctan2(n[..., 0], n[..., 2])


def inclination_rates(n: Array, n_dot: Array) -> tuple[Array, Array]:
    """Time derivatives of :func:`inclination_angles` given ``n`` and ``dn/dt`` ([..., 3]).

    ``d/dt atan2(a, b) = (b a' - a b') / (a^2 + b^2)``.
    """
    nx, ny, nz = n[..., 0], n[..., 1], n[..., 2]
    dx, dy, dz = n_dot[..., 0], n_dot[..., 1], n_dot[..., 2]
    dphi_mx = (nz * dy - ny * dz) / (ny * ny + nz * nz)
    dphi_py = (nz * dx - nx * dz) / (nx * nx + nz * nz)
    return dphi_mx, dphi_py


# --------------------------------------------------------------------------------------------
# Appendix E
# --------------------------------------------------------------------------------------------


def imu_in_inertial_frame(
    sample: ImuSample,
    torso_yaw: Array,
    *,
    g: float | Array = G_DEFAULT,
    approximation: Approximation = "full",
) -> ImuInertial:
    """Table E.1 quantities in I: inclinations, their rates and the gravity-free acceleration.

    Args:
      sample: the IMU sample(s), see :class:`ImuSample`.
      torso_yaw: [...] rad, the plan's ``phi_z`` (heading given to the orientation).
      g: gravitational acceleration in m/s^2 (table F.1; the log's ``jaxest.robot`` ``g``).
      approximation: ``"full"`` – rotate with the complete orientation ``R'`` (tilt and plan
        heading); ``"thesis"`` – eq. E.5, rotate with ``R_z(phi_z)`` only (see module doc).

    Returns:
      :class:`ImuInertial`. Angles are identical in both modes.
      Full mode: ``a_I = R' f - g e_z``; ``dn/dt = R' (omega x e_z)`` into
      :func:`inclination_rates`. Thesis mode: ``a_I = R_z(phi_z) (f - g R'^T e_z)``;
      ``dphi_-x = -(R_z omega)_x``, ``dphi_+y = (R_z omega)_y``.
    """
    _check_approximation(approximation)
    omega = jnp.asarray(sample.angular_velocity)
    f = jnp.asarray(sample.linear_acceleration)
    torso_yaw = jnp.asarray(torso_yaw)

    rot = orientation_in_inertial_frame(sample.orientation, torso_yaw)  # A_IIMS, [..., 3, 3]
    n = rot[..., :, 2]  # IMU z axis in I
    phi_mx, phi_py = inclination_angles(n)
    g = jnp.asarray(g)

    if approximation == "full":
        gravity = jnp.stack([jnp.zeros_like(g), jnp.zeros_like(g), g], axis=-1)
        acceleration = _matvec(rot, f) - gravity
        # omega x e_z = (omega_y, -omega_x, 0); dn/dt = R' (omega x e_z)
        n_dot = omega[..., 1:2] * rot[..., :, 0] - omega[..., 0:1] * rot[..., :, 1]
        dphi_mx, dphi_py = inclination_rates(n, n_dot)
    else:
        rot_z = rotation_matrix_z(torso_yaw)
        # z_I expressed in the IMU frame is the third row of R' (independent of the heading).
        up_in_imu = rot[..., 2, :]
        a_imu = f - g[..., None] * up_in_imu
        acceleration = _matvec(rot_z, a_imu)
        omega_i = _matvec(rot_z, omega)
        dphi_mx = -omega_i[..., 0]
        dphi_py = omega_i[..., 1]

    shape = jnp.broadcast_shapes(jnp.shape(phi_mx), jnp.shape(dphi_mx))
    return ImuInertial(
        phi_mx=jnp.broadcast_to(phi_mx, shape),
        phi_py=jnp.broadcast_to(phi_py, shape),
        dphi_mx=jnp.broadcast_to(dphi_mx, shape),
        dphi_py=jnp.broadcast_to(dphi_py, shape),
        acceleration=acceleration,
    )


def plane_inclinations(
    imu: ImuInertial, torso_tilt: Array, torso_tilt_rate: Array
) -> tuple[Array, Array, Array, Array]:
    """Eq. E.1–E.4: inclination of the planning frame (TV, TS) relative to I and its rate.

    ``phi_VIMS = phi_IMS,-x - beta_V`` (E.1), ``phi_SIMS = phi_IMS,+y - beta_S`` (E.2),
    ``dphi_VIMS = dphi_IMS,-x - dbeta_V`` (E.3), ``dphi_SIMS = dphi_IMS,+y - dbeta_S`` (E.4; the
    printed E.4 subtracts ``beta_S`` instead of its rate, a typo).

    Args:
      imu: output of :func:`imu_in_inertial_frame`.
      torso_tilt: [..., 2] rad, (beta_V, beta_S) relative to T.
      torso_tilt_rate: [..., 2] rad/s.

    Returns:
      ``(phi_V, dphi_V, phi_S, dphi_S)``, each [...].
    """
    beta = jnp.asarray(torso_tilt)
    dbeta = jnp.asarray(torso_tilt_rate)
    return (
        imu.phi_mx - beta[..., 0],
        imu.dphi_mx - dbeta[..., 0],
        imu.phi_py - beta[..., 1],
        imu.dphi_py - dbeta[..., 1],
    )


def _rotation_tv(phi_v: Array) -> Array:
    """A_ITV of eq. B.2 (rotation by phi_V about -x), [...] -> [..., 3, 3]."""
    c, s = jnp.cos(phi_v), jnp.sin(phi_v)
    zero, one = jnp.zeros_like(c), jnp.ones_like(c)
    return jnp.stack(
        [
            jnp.stack([one, zero, zero], -1),
            jnp.stack([zero, c, s], -1),
            jnp.stack([zero, -s, c], -1),
        ],
        axis=-2,
    )


def _rotation_ts(phi_s: Array) -> Array:
    """A_ITS of eq. B.22 (rotation by phi_S about +y), [...] -> [..., 3, 3]."""
    c, s = jnp.cos(phi_s), jnp.sin(phi_s)
    zero, one = jnp.zeros_like(c), jnp.ones_like(c)
    return jnp.stack(
        [
            jnp.stack([c, zero, s], -1),
            jnp.stack([zero, one, zero], -1),
            jnp.stack([-s, zero, c], -1),
        ],
        axis=-2,
    )


def _relative_com_acceleration(
    omega: Array, omega_dot: Array, r: Array, r_dot: Array, r_ddot: Array
) -> Array:
    """The bracket of eq. B.15/B.35: r'' + w' x r + 2 w x r' + w x (w x r), all in T."""
    return (
        r_ddot
        + jnp.cross(omega_dot, r)
        + 2.0 * jnp.cross(omega, r_dot)
        + jnp.cross(omega, jnp.cross(omega, r))
    )


def plane_accelerations(
    acceleration: Array,
    x_V: Array,
    x_S: Array,
    com_position: Array,
    com_velocity: Array,
    com_acceleration: Array,
    ddphi_V: Array = 0.0,
    ddphi_S: Array = 0.0,
) -> tuple[Array, Array]:
    """Eq. E.6/E.7: acceleration of the planning frame origin in I, per plane.

    Solves eq. B.15 (front view) and B.35 (side view) for ``I r''_T``, with the IMU at the COM:

        (x'', y'', z~'')_VIMS = a_I - A_ITV (r'' + w'_TV x r + 2 w_TV x r' + w_TV x (w_TV x r))
        (x'', y'', z~'')_SIMS = a_I - A_ITS (r'' + w'_TS x r + 2 w_TS x r' + w_TS x (w_TS x r))

    with ``w_TV = (-dphi_V, 0, 0)``, ``w_TS = (0, dphi_S, 0)`` (B.6, B.26), and the angular
    accelerations of eq. E.9, ``w'_TV = (-ddphi_V, 0, 0)``, ``w'_TS = (0, ddphi_S, 0)``. The
    thesis sets them to zero (end of appendix E: including them degraded the estimates); that is
    the default here. Pass the predicted ``ddphi`` to include them.

    Args:
      acceleration: [..., 3] m/s^2, gravity-free IMU (COM) acceleration in I
        (:attr:`ImuInertial.acceleration`).
      x_V: [..., 6] front-view state (phi_V, z_V, y_V, dphi_V, dz_V, dy_V); only phi_V, dphi_V
        are used (the "current state vector" of appendix E: the caller chooses the estimate or
        the prediction).
      x_S: [..., 6] side-view state (phi_S, z_S, x_S, dphi_S, dz_S, dx_S); only phi_S, dphi_S.
      com_position: [..., 3], ideal COM position in T.
      com_velocity: [..., 3], its velocity.
      com_acceleration: [..., 3], its acceleration.
      ddphi_V: [...] rad/s^2, front-view angular acceleration for eq. E.9 (default 0).
      ddphi_S: [...] rad/s^2, side-view angular acceleration (default 0).

    Returns:
      ``(acceleration_V, acceleration_S)``, each [..., 3] in I. Of these the estimator uses
      ``(y'', z~'')`` of the front view and ``(x'', z~'')`` of the side view.
    """
    a_i = jnp.asarray(acceleration)
    x_V = jnp.asarray(x_V)
    x_S = jnp.asarray(x_S)
    r = jnp.asarray(com_position)
    r_dot = jnp.asarray(com_velocity)
    r_ddot = jnp.asarray(com_acceleration)

    phi_v, dphi_v = x_V[..., 0], x_V[..., 3]
    phi_s, dphi_s = x_S[..., 0], x_S[..., 3]
    ddphi_v = jnp.broadcast_to(jnp.asarray(ddphi_V, dtype=phi_v.dtype), phi_v.shape)
    ddphi_s = jnp.broadcast_to(jnp.asarray(ddphi_S, dtype=phi_s.dtype), phi_s.shape)
    zv = jnp.zeros_like(phi_v)
    zs = jnp.zeros_like(phi_s)

    omega_v = jnp.stack([-dphi_v, zv, zv], axis=-1)
    omega_dot_v = jnp.stack([-ddphi_v, zv, zv], axis=-1)
    omega_s = jnp.stack([zs, dphi_s, zs], axis=-1)
    omega_dot_s = jnp.stack([zs, ddphi_s, zs], axis=-1)

    rel_v = _relative_com_acceleration(omega_v, omega_dot_v, r, r_dot, r_ddot)
    rel_s = _relative_com_acceleration(omega_s, omega_dot_s, r, r_dot, r_ddot)
    acc_v = a_i - _matvec(_rotation_tv(phi_v), rel_v)
    acc_s = a_i - _matvec(_rotation_ts(phi_s), rel_s)
    return acc_v, acc_s


def weighted_vertical_acceleration(
    ddz_tilde_V: Array, ddz_tilde_S: Array, gamma: float | Array = GAMMA_DEFAULT
) -> Array:
    """Eq. E.8: ``z''_VIMS = z''_SIMS = gamma z~''_VIMS + (1 - gamma) z~''_SIMS``.

    ``gamma`` in [0, 1] (table F.3: 0.5); it couples the two planes slightly (appendix E).
    """
    gamma = jnp.asarray(gamma)
    return gamma * jnp.asarray(ddz_tilde_V) + (1.0 - gamma) * jnp.asarray(ddz_tilde_S)


def imu_measurements(
    sample: ImuSample,
    plan: ImuPlan,
    x_V: Array,
    x_S: Array,
    *,
    gamma: float | Array = GAMMA_DEFAULT,
    g: float | Array = G_DEFAULT,
    approximation: Approximation = "full",
    ddphi_V: Array = 0.0,
    ddphi_S: Array = 0.0,
) -> ImuMeasurements:
    """All of appendix E's IMU transformation (eq. E.1–E.9) for one step or a stack of steps.

    Args:
      sample: :class:`ImuSample` (``/imu`` fields).
      plan: :class:`ImuPlan` (``/plan`` fields; :meth:`ImuPlan.from_plan` builds one).
      x_V: [..., 6] front-view state; its angle and angular rate enter eq. E.6/E.7 (the
        thesis uses the current estimate).
      x_S: [..., 6] side-view state, the same.
      gamma: weighting of eq. E.8 (table F.3: 0.5).
      g: gravitational acceleration, m/s^2.
      approximation: ``"full"`` or ``"thesis"`` (eq. E.5's yaw-only rotation), see module doc.
      ddphi_V: front-view angular acceleration for eq. E.9 (the thesis uses 0).
      ddphi_S: side-view angular acceleration (the thesis uses 0).

    Returns:
      :class:`ImuMeasurements` with the eq. 3.28 quantities; ``.z_acc_V``/``.z_acc_S`` stack
      them in the order of eq. 3.29.
    """
    imu = imu_in_inertial_frame(sample, plan.torso_yaw, g=g, approximation=approximation)
    phi_v, dphi_v, phi_s, dphi_s = plane_inclinations(
        imu, plan.torso_tilt, plan.torso_tilt_rate
    )
    acc_v, acc_s = plane_accelerations(
        imu.acceleration,
        x_V,
        x_S,
        plan.com_position,
        plan.com_velocity,
        plan.com_acceleration,
        ddphi_V=ddphi_V,
        ddphi_S=ddphi_S,
    )
    ddz = weighted_vertical_acceleration(acc_v[..., 2], acc_s[..., 2], gamma)
    return ImuMeasurements(
        phi_V=phi_v,
        dphi_V=dphi_v,
        ddz_V=ddz,
        ddy_V=acc_v[..., 1],
        phi_S=phi_s,
        dphi_S=dphi_s,
        ddz_S=ddz,
        ddx_S=acc_s[..., 0],
        acceleration_V=acc_v,
        acceleration_S=acc_s,
        imu=imu,
    )
