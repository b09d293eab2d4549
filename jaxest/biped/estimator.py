"""The biped state estimator, assembled from the core EKF and the biped models: the thesis's
(``EstimatorConfig.thesis()``) and jaxest's default (``EstimatorConfig()``, "robust").

One joint filter carries both planes: the state is ``x = (x_V, x_S)`` (12,) with
``x_V = (phi_V, z_V, y_V, dphi_V, dz_V, dy_V)`` and ``x_S = (phi_S, z_S, x_S, dphi_S, dz_S,
dx_S)`` (LOG_FORMAT.md conventions), optionally followed by the external-force extension
``(F_y, F_x)`` (2,) [N] and the terrain states ``(g_r, g_l)`` (2,) [m]. In the thesis the two
planes' dynamics are independent; the joint state is needed because the stance switch (eq.
3.38/3.39) mixes y_V with x_S, and a joint covariance lets that mix be propagated exactly.
Both planes' model runs as one ``vmap`` of the front plane's over the two planes' inputs
(:func:`jaxest.biped.dynamics.as_front_plane`), so that a program holds one copy of it.

The variants (all static) are :class:`~jaxest.biped.config.EstimatorConfig`'s fields,
listed in :mod:`jaxest.biped.config` with the parameters and their presets; the inputs the
filter scans over are made by :func:`~jaxest.biped.steps.prepare_steps`
(:mod:`jaxest.biped.steps`). This module holds the model: the stance switch, the transition,
the measurement models and :func:`make_model`; it re-exports the names of the other two, so
that ``from jaxest.biped import estimator as E`` reaches the whole estimator.
"""

from __future__ import annotations

import functools
from typing import cast

import jax
import jax.numpy as jnp

import jaxest  # noqa: F401  (float64)
from jaxest.biped import dynamics as dyn
from jaxest.biped import imu as imu_mod
from jaxest.biped import kinematics as kin
from jaxest.biped.config import (  # noqa: F401  (re-exported)
    ESTIMATORS,
    N_BASE,
    N_PLANE,
    EstimatorConfig,
    EstimatorParams,
    config_from_dict,
    config_to_dict,
    default_params,
    initial_belief,
    noise_preset,
)
from jaxest.biped.params import BipedParams
from jaxest.biped.steps import (  # noqa: F401  (re-exported)
    BipedInput, ImuStep, SensedStance, prepare_step_rows, prepare_steps, sensed_stance)
from jaxest.core.model import StateSpaceModel
from jaxest.core.theta import ThetaInfo, theta_step
from jaxest.core.types import Array, Gaussian, Steps


# --------------------------------------------------------------------------- stance switch
def _rot2(yaw: Array) -> Array:
    """The matrix of eq. 3.38/3.39: vectors in I' expressed in I'' rotated by yaw about z."""
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    return jnp.array([[c, s], [-s, c]])


def _rotate_tilt(phi_S: Array, phi_V: Array, yaw: Array) -> tuple[Array, Array]:
    """(phi_S, phi_V) after I rotates by yaw about z: T's z axis n ~ (tan phi_S, tan phi_V, 1)
    keeps its direction, its horizontal part is expressed in the rotated axes.

    Written as phi + (arctan(R n) - arctan(n)), not arctan(R n): at yaw = 0, R n is n exactly,
    so the change is exactly 0 and the angles (and their rates, under jvp) come back bit for
    bit; arctan(tan phi) need not round back to phi."""
    n = jnp.stack([jnp.tan(phi_S), jnp.tan(phi_V)])
    change = jnp.arctan(_rot2(yaw) @ n) - jnp.arctan(n)
    return phi_S + change[0], phi_V + change[1]


def stance_switch(
    x: Array, shift: Array, yaw: Array, *, tilt: bool = True, height: bool = False,
    force_index: int | None | str = "auto",
) -> Array:
    """Transform the joint estimate at a stance switch, eq. 3.38/3.39.

    x: (n,) joint state in the old I/T; shift: (2,) Δr_T in I' [m]; yaw: Δphi_z [rad].
    Positions (x_S, y_V) are shifted and then rotated, velocities (dx_S, dy_V) rotated, the
    external force (F_y, F_x) rotated; with ``tilt`` the inclinations and their rates too.
    With ``height`` the new origin's height and vertical velocity too: the shift lies in the
    old T's xy plane, so its vertical part is ``-(dx tan phi_S + dy tan phi_V)`` (of order
    phi x step length, a few tenths of a mm), and its rate adds the tilt rates times the shift
    (phi' x step length, several mm/s: the new origin moves with the rotating body); the
    thesis transforms neither. ``force_index``: where (F_y, F_x) sit ("auto": index 12 if
    the state is longer than 12, the thesis's layout). With shift = 0 and yaw = 0 this is the
    identity, exactly.
    """
    if height:
        cS, cV = jnp.cos(x[6]), jnp.cos(x[0])
        dz = -(shift[0] * jnp.tan(x[6]) + shift[1] * jnp.tan(x[0]))
        ddz = -(shift[0] * x[9] / cS**2 + shift[1] * x[3] / cV**2)
        x = x.at[1].add(dz).at[7].add(dz).at[4].add(ddz).at[10].add(ddz)
    R = _rot2(yaw)
    pos = R @ (jnp.stack([x[8], x[2]]) + shift)
    vel = R @ jnp.stack([x[11], x[5]])
    x = x.at[8].set(pos[0]).at[2].set(pos[1]).at[11].set(vel[0]).at[5].set(vel[1])
    if tilt:
        (phi_S, phi_V), (dphi_S, dphi_V) = jax.jvp(
            lambda a, b: _rotate_tilt(a, b, yaw), (x[6], x[0]), (x[9], x[3])
        )
        x = x.at[6].set(phi_S).at[0].set(phi_V).at[9].set(dphi_S).at[3].set(dphi_V)
    if force_index == "auto":
        force_index = N_BASE if x.shape[0] > N_BASE else None
    if force_index is not None:  # external force (F_y, F_x) in I
        i = cast(int, force_index)  # "auto" is resolved above
        F = R @ jnp.stack([x[i + 1], x[i]])
        x = x.at[i + 1].set(F[0]).at[i].set(F[1])
    return x


def _switch(config: "EstimatorConfig", x: Array, u: "BipedInput") -> Array:
    """:func:`stance_switch` at the steps where the plan switches (a nonzero shift or yaw),
    the estimate untouched elsewhere. At zero shift and yaw the switch is the identity, value
    and derivative, exactly, so the ``cond`` changes no result; it skips the switch's sixty
    or so kernels on the other steps of a log (under ``vmap`` both branches run)."""
    def switch(x):
        return stance_switch(x, u.switch_shift, u.switch_yaw, tilt=config.switch_tilt,
                             height=config.switch_height, force_index=config.force_index)

    switching = jnp.any(u.switch_shift != 0.0) | (u.switch_yaw != 0.0)
    return jax.lax.cond(switching, switch, lambda x: x, x)


# --------------------------------------------------------------------------- the model
def _with_states(config: "EstimatorConfig", u: BipedInput, x: Array,
                 params: BipedParams | None = None) -> tuple[dyn.PlaneInput, dyn.PlaneInput]:
    """Plane inputs with the estimated external force (extension) added to the logged one,
    and the estimated ground heights under the feet (terrain states) as the contact's
    ground (A, B under the right foot, C, D under the left)."""
    uV, uS = u.V, u.S
    if config.force_index is not None:
        i = config.force_index
        zero = jnp.zeros((), x.dtype)
        uV = uV._replace(F_ext=uV.F_ext + jnp.stack([zero, x[i], zero]))
        uS = uS._replace(F_ext=uS.F_ext + jnp.stack([x[i + 1], zero, zero]))
    if config.ground_index is not None:
        i = config.ground_index
        g = jnp.stack([x[i], x[i], x[i + 1], x[i + 1]])
        uV = uV._replace(ground=uV.ground + g)
        uS = uS._replace(ground=uS.ground + g)
    if config.sole != "node":
        assert params is not None  # the estimator passes its parameters
        uV, uS = _sole_heights(params.robot, x, uV, uS, corners=config.sole == "corners")
    return uV, uS


def _sole_heights(robot, x: Array, uV: dyn.PlaneInput, uS: dyn.PlaneInput, *,
                  corners: bool):
    """First-order 3-D geometry the planar models lack, applied as a ground offset (and
    rate) of each contact point. A plane's contact points stand for edges of the sole seen
    along the other axis, and the node points themselves lie off T's origin along that axis
    (the plan's x for the front view, y for the side view). A tilt in the other plane moves
    them vertically: a point at offset o along the other plane's horizontal axis rises by
    -o sin(angle) (LOG_FORMAT.md's tilt conventions).

    ``corners=False``: each edge at its centre, (l2 - l1)/2 along x for the front view's
    points, (b1 - b2)/2 along y (mirrored for the left foot) for the side view's; ground
    offsets (4,). ``corners=True``: each edge as its two corners, at -l1 and l2 along x (the
    heel and the toe) for the front view's, at -b2 and b1 (right foot; -b1 and b2 left) for
    the side view's; ground offsets (2, 4), one row per corner, each with its own contact
    law (:func:`~jaxest.biped.dynamics.contact_point_forces` sums them). Only the corners see
    a foot rolling over its heel or toe, or standing on one side of its sole, as the 3-D
    sole does. (Weighting the offset by the other plane's centre of pressure instead of the
    sole's centre was tried: worse.)"""
    if corners:
        cx = jnp.stack([jnp.stack([-robot.l1, -robot.l1]), jnp.stack([robot.l2, robot.l2])])
        cy = jnp.stack([jnp.stack([-robot.b2, -robot.b1]), jnp.stack([robot.b1, robot.b2])])
    else:
        c = 0.5 * (robot.b1 - robot.b2)  # right foot; the left foot is mirrored
        cx = jnp.stack([0.5 * (robot.l2 - robot.l1)] * 2)
        cy = jnp.stack([c, -c])

    def offsets(phi, dphi, u_other, nodes, dnodes, centre):
        # nodes: (2,) plan positions of E, F along the other axis in T; centre: (..., 2) the
        # edge's centre or corners from the node in the foot frame; phi the other plane's tilt
        a = jnp.stack([phi + u_other.alpha_r, phi + u_other.alpha_l])
        da = jnp.stack([dphi + u_other.dalpha_r, dphi + u_other.dalpha_l])
        h = -nodes * jnp.sin(phi) - centre * jnp.sin(a)
        dh = -dnodes * jnp.sin(phi) - nodes * jnp.cos(phi) * dphi - centre * jnp.cos(a) * da
        return h, dh

    hV, dhV = offsets(x[6], x[9], uS, jnp.stack([uV.r_E[0], uV.r_F[0]]),
                      jnp.stack([uV.dr_E[0], uV.dr_F[0]]), cx)
    hS, dhS = offsets(x[0], x[3], uV, jnp.stack([uS.r_E[1], uS.r_F[1]]),
                      jnp.stack([uS.dr_E[1], uS.dr_F[1]]), cy)
    rep = lambda v: jnp.stack([v[..., 0], v[..., 0], v[..., 1], v[..., 1]], -1)  # noqa: E731
    uV = uV._replace(ground=uV.ground - rep(hV), dground=uV.dground - rep(dhV))
    uS = uS._replace(ground=uS.ground - rep(hS), dground=uS.dground - rep(dhS))
    return uV, uS


def _plane_rates(config: EstimatorConfig):
    """``rates(p, x, uV, uS, t) -> (dx_V/dt, dx_S/dt)``, each (6,): both planes' state
    functions as one vmapped front-plane model (:func:`_both_planes`)."""
    f = dyn.state_function(config.model, "V", exact_friction=config.exact_friction)

    def rates(p: EstimatorParams, x: Array, uV, uS, t):
        d = jax.vmap(lambda xi, ui: f(xi, ui, t, p.biped))(
            jnp.stack([x[:6], x[6:12]]), _both_planes(p.biped.robot, uV, uS))
        return d[0], d[1]

    return rates


def _both_planes(robot, uV: dyn.PlaneInput, uS: dyn.PlaneInput) -> dyn.PlaneInput:
    """Both planes' inputs as front-plane inputs, stacked on a leading axis of 2
    (:func:`jaxest.biped.dynamics.as_front_plane`): one ``vmap`` then runs both planes'
    model, so that a program holds one copy of it instead of two."""
    return jax.tree_util.tree_map(lambda a, b: jnp.stack([a, b]),
                                  dyn.as_front_plane(uV, robot, "V"),
                                  dyn.as_front_plane(uS, robot, "S"))


def _transition_factory(config: EstimatorConfig):
    f = dyn.state_function(config.model, "V", exact_friction=config.exact_friction)

    def rhs(p: BipedParams, x, u, t):
        return f(x, u, t, p)

    def transition(p: EstimatorParams, x: Array, u: BipedInput, t: Array, dt: Array):
        x = _switch(config, x, u)
        uV, uS = _with_states(config, u, x, p.biped)
        # both planes in one vmap: each plane's Newton iteration stops where it converges
        step = lambda xi, ui: theta_step(rhs, p.biped, xi, ui, t, dt, config.theta)  # noqa: E731
        y, i2 = jax.vmap(step)(jnp.stack([x[:6], x[6:12]]), _both_planes(p.biped.robot, uV, uS))
        xV, xS = y[0], y[1]
        info = ThetaInfo(jnp.max(i2.iterations), jnp.all(i2.converged), jnp.max(i2.step_norm),
                         jnp.max(i2.residual))
        rest = x[N_BASE:]
        if config.ground_index is not None:  # a swinging foot's ground relaxes to the floor
            i = config.ground_index - N_BASE
            decay = 1.0 - jnp.minimum(u.swing * dt / config.ground_relax, 1.0)
            rest = rest.at[i:i + 2].multiply(decay)
            if config.floor_relax is not None:  # a standing foot's: a pull that gives way
                g = rest[i:i + 2]
                pull = jnp.exp(-0.5 * (g / config.floor_scale) ** 2)
                rest = rest.at[i:i + 2].add(-(1.0 - u.swing) * dt / config.floor_relax * pull * g)
        return jnp.concatenate([xV, xS, rest]), info

    return transition


def _acc_measurement(config: EstimatorConfig):
    """h of eq. 3.30/3.31 for both planes: (phi, dphi, ddz, ddh)_V and _S, (8,)."""
    rates = _plane_rates(config)

    def h(p: EstimatorParams, x: Array, u: BipedInput, t: Array) -> Array:
        if config.acc_evaluation == "previous":  # eq. 3.32/3.33: evaluate at x_prev
            x = x - u.x_pred + u.x_prev
        uV, uS = _with_states(config, u, x, p.biped)
        dV, dS = rates(p, x, uV, uS, t)
        z = jnp.stack([x[0], x[3], dV[4], dV[5], x[6], x[9], dS[4], dS[5]])
        return _with_gap_rows(config, p, x, uV, uS, z)

    return h


def _imu_measurement(config: EstimatorConfig):
    """h of the IMU's own quantities for both planes, (8,): per plane the inclination, its
    rate and the COM acceleration in I that the accelerometer measures (V: y, z; S: x, z),
    from the model's accelerations with every term of eq. B.15/B.35 (the angular
    acceleration's included, which E.6/E.7 drop). Nothing in it depends on the previous
    estimate, unlike z_full."""
    rates = _plane_rates(config)

    def h(p: EstimatorParams, x: Array, u: BipedInput, t: Array) -> Array:
        uV, uS = _with_states(config, u, x, p.biped)
        dV, dS = rates(p, x, uV, uS, t)
        aV = kin.com_acceleration(x[:6], dV[3:], uV, "V")
        aS = kin.com_acceleration(x[6:12], dS[3:], uS, "S")
        z = jnp.stack([x[0], x[3], aV[1], aV[2], x[6], x[9], aS[0], aS[2]])
        return _with_gap_rows(config, p, x, uV, uS, z)

    return h


def _full_measurement_factory(config: EstimatorConfig):
    def h(p: EstimatorParams, x: Array, u: BipedInput, t: Array) -> Array:
        """h of eq. 3.37: the physical state itself (Z = I on the 12 base states)."""
        if not config.terrain:
            return x[:N_BASE]
        uV, uS = _with_states(config, u, x, p.biped)
        return _with_gap_rows(config, p, x, uV, uS, x[:N_BASE])

    return h


GAP_SCALE = 2e-4
"""[m] Smoothing length of the stance-gap rows: the soft minimum over a foot's two contact
points and the soft positive part (:func:`stance_gaps`)."""


def stance_gaps(config: EstimatorConfig, p: EstimatorParams, x: Array, u: BipedInput
                ) -> Array:
    """How far each foot hovers above its ground, (4,) [m]: V right, V left, S right, S left.

    Per plane and foot the lower of its two contact points' gaps (a soft minimum), then its
    positive part (softly, over :data:`GAP_SCALE`): 0 for a foot in contact, whatever its
    penetration, so that only a foot the model holds in the air while it stands is
    measured. Measured as 0 during each foot's stance (terrain only; its force sensor's
    where usable, else the plan's: :func:`~jaxest.biped.steps.sensed_stance`): the step
    that makes an unknown ground height observable at once at touchdown, where the contact
    force, zero above the ground, has no gradient to the ground.
    """
    uV, uS = _with_states(config, u, x, p.biped)
    return _gaps(p, x, uV, uS)


def _gaps(p: EstimatorParams, x: Array, uV: dyn.PlaneInput, uS: dyn.PlaneInput) -> Array:
    """:func:`stance_gaps` from the plane inputs with the estimated states applied."""
    robot = p.biped.robot
    gV, gS = jax.vmap(lambda xi, ui: kin.contact_gaps(xi, ui, robot, "V")[0])(
        jnp.stack([x[:6], x[6:12]]), _both_planes(robot, uV, uS))  # heights: mirror-invariant
    tau = GAP_SCALE
    if gV.ndim == 2:  # corners: an edge's gap is its lower corner's
        gV, gS = (-tau * jax.scipy.special.logsumexp(-g / tau, axis=0) for g in (gV, gS))

    def lower(a, b):
        return -tau * jnp.logaddexp(-a / tau, -b / tau)

    g = jnp.stack([lower(gV[0], gV[1]), lower(gV[2], gV[3]),
                   lower(gS[0], gS[1]), lower(gS[2], gS[3])])
    return tau * jax.nn.softplus(g / tau)


def _with_gap_rows(config: EstimatorConfig, p: EstimatorParams, x: Array, uV: dyn.PlaneInput,
                   uS: dyn.PlaneInput, z: Array) -> Array:
    """z with the stance-gap rows (:func:`stance_gaps`) appended, with ``terrain``; uV, uS
    the plane inputs with the estimated states applied (:func:`_with_states`)."""
    if not config.terrain:
        return z
    return jnp.concatenate([z, _gaps(p, x, uV, uS)])


def _full_measurement(p: EstimatorParams, x: Array, u: BipedInput, t: Array) -> Array:
    """h of eq. 3.37: the physical state itself (Z = I on the 12 base states)."""
    return x[:N_BASE]


def _plane_imu_accelerations(
    p: EstimatorParams, acc_I: Array, x: Array, u: BipedInput
) -> tuple[Array, Array, Array]:
    """Vertical (gamma-weighted, E.8) and the two horizontal accelerations of T's origin."""
    aV, aS = imu_mod.plane_accelerations(
        acc_I, x[:6], x[6:12], u.V.r_com, u.V.dr_com, u.V.ddr_com
    )
    az = p.gamma * aV[2] + (1.0 - p.gamma) * aS[2]
    return az, aV[1], aS[0]


def _prepare_factory(config: EstimatorConfig):
    """Builds z_k from the IMU data and the last estimate (eq. 3.34-3.36 / 3.29)."""

    def prepare(p: EstimatorParams, x_prev: Array, x_pred: Array, row: Steps) -> Steps:
        u: BipedInput = row.u
        xs = _switch(config, x_prev, u)
        az, ay, ax = _plane_imu_accelerations(p, u.imu.acc, xs, u)
        if config.meas == "ACC":
            z = jnp.asarray(row.z).at[:8].set(jnp.stack(
                [u.imu.phi[0], u.imu.dphi[0], az, ay, u.imu.phi[1], u.imu.dphi[1], az, ax]))
            if config.acc_evaluation == "previous":
                row = row._replace(u=u._replace(x_prev=xs, x_pred=x_pred))
            return row._replace(z=z)
        az0, ay0, ax0 = _plane_imu_accelerations(p, u.imu.acc_prev, xs, u)
        dt = row.dt

        def integrate(pos, vel, a1, a0):  # trapezoidal rule from the last estimate
            v = vel + 0.5 * dt * (a1 + a0)
            return pos + 0.5 * dt * (vel + v), v

        zV, vzV = integrate(xs[1], xs[4], az, az0)
        yV, vyV = integrate(xs[2], xs[5], ay, ay0)
        zS, vzS = integrate(xs[7], xs[10], az, az0)
        xS, vxS = integrate(xs[8], xs[11], ax, ax0)
        z = jnp.asarray(row.z).at[:N_BASE].set(jnp.stack(
            [u.imu.phi[0], zV, yV, u.imu.dphi[0], vzV, vyV,
             u.imu.phi[1], zS, xS, u.imu.dphi[1], vzS, vxS]))
        return row._replace(z=z)

    return prepare


def com_estimate(
    x: Array, u: BipedInput, gamma: Array
) -> tuple[Array, Array]:
    """COM position and velocity in I from the estimate, eq. 3.42 (and its rate).

    x (the COM's x from the side view, y from the front view, z gamma-weighted). Returns
    ``(r_COM (3,), v_COM (3,))`` [m, m/s]; vmap over time for a whole log.
    """
    rV = kin.com_position(x[:6], u.V, "V")
    rS = kin.com_position(x[6:12], u.S, "S")
    vV = kin.com_velocity(x[:6], u.V, "V")
    vS = kin.com_velocity(x[6:12], u.S, "S")
    r = jnp.stack([rS[0], rV[1], gamma * rV[2] + (1.0 - gamma) * rS[2]])
    v = jnp.stack([vS[0], vV[1], gamma * vV[2] + (1.0 - gamma) * vS[2]])
    return r, v


def _reset_factory(config: EstimatorConfig):
    def reset(p: EstimatorParams, belief: Gaussian, row: Steps):
        u: BipedInput = row.u
        r, _ = com_estimate(belief.mean, u, p.gamma)
        planned = u.V.r_com[2]
        bad = (jnp.abs(r[2] - planned) > config.reset_tolerance) | ~jnp.all(
            jnp.isfinite(belief.mean))
        # restart at the prior, keeping the current inclination and rate measurements
        x0 = p.x0.at[0].set(u.imu.phi[0]).at[6].set(u.imu.phi[1])
        x0 = x0.at[3].set(u.imu.dphi[0]).at[9].set(u.imu.dphi[1])
        return Gaussian(x0, p.P0), bad

    return reset


@functools.lru_cache(maxsize=None)
def make_model(config: EstimatorConfig = EstimatorConfig()) -> StateSpaceModel:
    """The estimator as a :class:`~jaxest.core.model.StateSpaceModel` (additive noise).

    Its transition reports a :class:`~jaxest.core.theta.ThetaInfo` per step (the larger
    iteration count of the two planes) in ``FilterResult.aux``. Cached per configuration, so
    the same configuration gives the same model object and ``jax.jit`` reuses its compilation.
    """
    if config.meas == "FULL":
        h = _full_measurement_factory(config) if config.terrain else _full_measurement
    elif config.meas == "ACC":
        h = _acc_measurement(config)
    else:
        h = _imu_measurement(config)
    return StateSpaceModel(
        transition=_transition_factory(config),
        observation=h,
        transition_has_aux=True,
        prepare_update=None if config.meas == "IMU" else _prepare_factory(config),
        reset=_reset_factory(config) if config.reset else None,
        noise_gain=_ground_gain_factory(config) if config.terrain else None,
    )


def _ground_gain_factory(config: EstimatorConfig):
    """The terrain states' random walk is active while their foot swings (``u.swing``)."""
    i = config.ground_index
    assert i is not None  # built with config.terrain only

    def gain(p: EstimatorParams, u: BipedInput, t: Array, dt: Array) -> Array:
        return jnp.ones(config.n, u.swing.dtype).at[i:i + 2].set(u.swing)

    return gain
