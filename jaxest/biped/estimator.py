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

Variants (all static, in :class:`EstimatorConfig`; the default estimator's values in
brackets where they differ from the thesis's):

* ``model``: ``"KON"`` modelled contact (sec. 2.3, the thesis's choice) or ``"KMS"`` measured
  ankle wrenches (sec. 2.2).
* ``meas``: ``"FULL"`` (eq. 3.34-3.37: angles, rates and IMU accelerations integrated with the
  trapezoidal rule from the last estimate; Z = I), ``"ACC"`` (eq. 3.29-3.31: angles, rates and
  the accelerations of T's origin; Z from autodiff of f) or [``"IMU"``]: the inclinations,
  rates and the COM accelerations the accelerometer measures, predicted by the model with
  every term of eq. B.15/B.35; nothing depends on the previous estimate.
* ``theta``: the theta method of the transition (eq. 2.14-2.19, :mod:`jaxest.core.theta`).
  Default implicit Euler with Newton: the contact law's friction mode has
  lambda = -3.5e4 1/s in stance, so explicit Euler (the thesis's table F.3 choice) multiplies
  that mode by |1 + dt lambda| = 69 per 2 ms step in the prediction and in P.
* ``imu_mode``: ``"hold"`` (the thesis: the 200 Hz IMU sample is re-used at every 500 Hz step)
  or ``"mask"`` (each sample is used once; steps without one are pure predictions).
* ``acc_evaluation`` (ACC only): ``"predicted"`` (exact EKF) or ``"previous"`` (the thesis's
  time-saving approximation eq. 3.32/3.33: value and Jacobian of z_acc taken at the previous
  estimate).
* ``imu_approximation``: ``"full"`` rotation or the thesis's yaw-only rotation of appendix E.
* ``switch_tilt``: also rotate the inclinations (phi_V, phi_S) and their rates at a stance
  switch with yaw (the thesis transforms positions and velocities only).
* ``external_force``: the thesis's proposed extension (ch. 5): an unknown horizontal force at
  the COM, ``(F_y, F_x)`` in I, as a random-walk state.
* ``reset``: automatic reset of x and P to the prior when the estimated COM height leaves the
  band ``planned height +- reset_tolerance`` (floating, or sinking into the ground).
* ``imu_notch``: ``None`` (the thesis) or [a :class:`~jaxest.core.notch.NotchConfig`]: the
  structure's resonances are removed from the gyro and accelerometer samples by causal
  notches before the filter sees them (found per log, or at fixed frequencies).
* ``switch_height`` [True]: at a stance switch also move the heights by the shift's vertical
  part and the vertical velocities by the tilt rates times the shift (:func:`stance_switch`).
* ``terrain`` [True]: the ground height under each foot as a state, a random walk while its
  foot swings (``swing_height``: the planned foot height of a full swing) that relaxes to the
  floor in the air (``ground_relax`` [s]), with the stance-gap rows (:func:`stance_gaps`).
* ``sole_centre`` [True]: each plane's contact points at the sole's centre line, moved by the
  other plane's tilt (:func:`_sole_centre_heights`).
* ``pads_per_point`` [2]: the contact law's stiffness and damping are table F.2's times this.
* ``settled_prior`` [True]: the prior's heights at the contact's static penetration.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, Literal, NamedTuple, cast

import jax
import jax.numpy as jnp
import numpy as np

import jaxest  # noqa: F401  (float64)
from jaxest.biped import contact as _contact
from jaxest.biped import dynamics as dyn
from jaxest.biped import imu as imu_mod
from jaxest.biped import kinematics as kin
from jaxest.biped import params as bparams
from jaxest.biped.params import BipedParams
from jaxest.core.data import make_steps
from jaxest.core.model import StateSpaceModel
from jaxest.core.notch import NotchConfig, notch_imu
from jaxest.core.theta import ThetaConfig, ThetaInfo, theta_step
from jaxest.core.types import Array, Gaussian, Noise, Steps

N_PLANE = 6
N_BASE = 12


@dataclasses.dataclass(frozen=True)
class EstimatorConfig:
    """Static choices of the estimator (see the module docstring).

    ``EstimatorConfig()`` is jaxest's default estimator (``ESTIMATORS["robust"]``);
    ``EstimatorConfig.thesis()`` is the thesis's own configuration (KON, z_full, the thesis's
    IMU hold, none of the extensions), which reproduces its findings. Both take overrides.
    """

    model: Literal["KON", "KMS"] = "KON"
    meas: Literal["FULL", "ACC", "IMU"] = "IMU"
    theta: ThetaConfig = ThetaConfig(theta=1.0, solver="newton", tol=1e-9, max_iter=20)
    imu_mode: Literal["hold", "mask"] = "hold"
    acc_evaluation: Literal["predicted", "previous"] = "predicted"
    imu_approximation: Literal["full", "thesis"] = "full"
    switch_tilt: bool = True
    exact_friction: bool = False
    external_force: bool = True
    reset: bool = False
    reset_tolerance: float = 0.1
    imu_notch: NotchConfig | None = NotchConfig()
    switch_height: bool = True
    terrain: bool = True
    swing_height: float = 0.005
    ground_relax: float = 0.1
    sole_centre: bool = True
    pads_per_point: float = 2.0
    settled_prior: bool = True

    @classmethod
    def thesis(cls, **overrides) -> "EstimatorConfig":
        """The thesis's estimator (sec. 3.2/3.3): KON, z_full, the IMU sample held at every
        step, table F.2's contact law per planar point, no notch, none of jaxest's
        extensions; with ``overrides`` (e.g. ``meas="ACC"``)."""
        base: dict[str, Any] = dict(meas="FULL", external_force=False, imu_notch=None,
                                    switch_height=False, terrain=False, sole_centre=False,
                                    pads_per_point=1.0, settled_prior=False)
        base.update(overrides)
        return cls(**base)

    def __post_init__(self):
        if self.model not in ("KON", "KMS"):
            raise ValueError(f"model must be 'KON' or 'KMS', got {self.model!r}")
        if self.meas not in ("FULL", "ACC", "IMU"):
            raise ValueError(f"meas must be 'FULL', 'ACC' or 'IMU', got {self.meas!r}")
        if self.imu_mode not in ("hold", "mask"):
            raise ValueError(f"imu_mode must be 'hold' or 'mask', got {self.imu_mode!r}")
        if self.model == "KMS" and (self.terrain or self.sole_centre):
            raise ValueError("terrain and sole_centre model the ground contact: they need "
                             "model='KON' (KMS is driven by the measured wrenches)")

    @property
    def n(self) -> int:
        """State dimension: 12, plus 2 with the external-force extension, plus 2 with the
        terrain states."""
        return N_BASE + (2 if self.external_force else 0) + (2 if self.terrain else 0)

    @property
    def m(self) -> int:
        """Measurement dimension: 12 (FULL) or 8 (ACC, IMU), plus 4 with ``terrain`` (the
        stance feet's gaps, :func:`stance_gaps`)."""
        return (12 if self.meas == "FULL" else 8) + (4 if self.terrain else 0)

    @property
    def force_index(self) -> int | None:
        """Index of F_y (F_x follows) in the state, or None."""
        return N_BASE if self.external_force else None

    @property
    def ground_index(self) -> int | None:
        """Index of the right foot's ground height (the left foot's follows), or None."""
        return N_BASE + (2 if self.external_force else 0) if self.terrain else None


ESTIMATORS: dict[str, EstimatorConfig] = {
    "robust": EstimatorConfig(),
    "thesis": EstimatorConfig.thesis(),
}
"""The named estimators (``jaxest filter --estimator NAME``): ``robust`` is jaxest's default,
``thesis`` the thesis's own configuration."""


def config_to_dict(config: EstimatorConfig) -> dict:
    """Every field of ``config`` as JSON-ready values (``theta`` and ``imu_notch`` as dicts,
    ``imu_notch`` None when off), with ``"estimator"``: the name of the named estimator it
    equals, else the one it was derived from ("robust" or "thesis", by ``meas``)."""
    out = {}
    for f in dataclasses.fields(config):
        v = getattr(config, f.name)
        if hasattr(v, "_asdict"):  # ThetaConfig
            v = dict(v._asdict())
        elif dataclasses.is_dataclass(v):  # NotchConfig
            assert not isinstance(v, type)  # a field's value: an instance
            v = {k: list(x) if isinstance(x, tuple) else x
                 for k, x in dataclasses.asdict(v).items()}
        out[f.name] = v
    name = next((k for k, c in ESTIMATORS.items() if c == config),
                "robust" if config.meas == "IMU" else "thesis")
    return {"estimator": name, **out}


def config_from_dict(d: dict) -> EstimatorConfig:
    """The configuration :func:`config_to_dict` wrote. Fields it does not name keep the value
    of its ``"estimator"``; without that key (files written before jaxest's own estimator),
    the thesis's. Older spellings are read too: ``theta`` as the theta-method parameter (with
    ``solver``), ``imu_notch`` as the command line's ``off``/``auto``/frequencies; other
    keys (``n``, ``m``, ``source``) are ignored."""
    from jaxest.core.notch import parse_notch

    base = ESTIMATORS.get(d.get("estimator", "thesis"))
    if base is None:
        raise ValueError(f"unknown estimator {d['estimator']!r}; known: {', '.join(ESTIMATORS)}")
    kw = {}
    for f in dataclasses.fields(EstimatorConfig):
        if f.name not in d:
            continue
        v = d[f.name]
        if f.name == "theta":
            if isinstance(v, dict):
                v = ThetaConfig(**v)
            else:
                v = base.theta._replace(theta=float(v), solver=d.get("solver", base.theta.solver))
        elif f.name == "imu_notch":
            if isinstance(v, dict):
                notch: dict[str, Any] = {k: tuple(x) if isinstance(x, list) else x
                                         for k, x in v.items()}
                v = NotchConfig(**notch)
            elif isinstance(v, str):
                v = parse_notch(v)
        kw[f.name] = v
    return dataclasses.replace(base, **kw)


class EstimatorParams(NamedTuple):
    """The differentiable numbers of the estimator (a PyTree).

    biped: robot and contact parameters (tables F.1, F.2).
    gamma: () weighting of the two planes' vertical accelerations and COM heights (E.8, 3.42).
    x0:    (n,) state the reset extension restarts from; P0: (n, n) its covariance.
    """

    biped: BipedParams
    gamma: Array
    x0: Array
    P0: Array


class ImuStep(NamedTuple):
    """IMU data prepared for one step (from :func:`prepare_steps`).

    phi:      (2,) (phi_VIMS, phi_SIMS) [rad], eq. E.1/E.2.
    dphi:     (2,) their rates [rad/s], eq. E.3/E.4.
    acc:      (3,) gravity-free COM acceleration in the current I [m/s^2] (E.6/E.7 first term).
    acc_prev: (3,) the previous sample's, expressed in the current I (eq. 3.39 for z_full).
    """

    phi: Array
    dphi: Array
    acc: Array
    acc_prev: Array


class BipedInput(NamedTuple):
    """Everything one step of the estimator needs besides the state (leading axis T in Steps).

    V, S:         :class:`~jaxest.biped.dynamics.PlaneInput` of the front and side plane.
    switch_shift: (2,) shift of T's origin in I before the switch [m] (zeros if none).
    switch_yaw:   () rotation of I about z at the switch [rad] (0 if none).
    imu:          :class:`ImuStep`.
    x_prev, x_pred: (n,) filled in by the filter for ``acc_evaluation="previous"``.
    swing:        (2,) swing indicator of the right and left foot in [0, 1] (the planned
                  foot height over ``swing_height``, clipped): the gain of the terrain states'
                  random walk.
    """

    V: dyn.PlaneInput
    S: dyn.PlaneInput
    switch_shift: Array
    switch_yaw: Array
    imu: ImuStep
    x_prev: Array
    x_pred: Array
    swing: Array


# --------------------------------------------------------------------------- stance switch
def _rot2(yaw: Array) -> Array:
    """The matrix of eq. 3.38/3.39: vectors in I' expressed in I'' rotated by yaw about z."""
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    return jnp.array([[c, s], [-s, c]])


def _rotate_tilt(phi_S: Array, phi_V: Array, yaw: Array) -> tuple[Array, Array]:
    """(phi_S, phi_V) after I rotates by yaw about z: T's z axis n ~ (tan phi_S, tan phi_V, 1)
    keeps its direction, its horizontal part is expressed in the rotated axes."""
    nxy = _rot2(yaw) @ jnp.stack([jnp.tan(phi_S), jnp.tan(phi_V)])
    return jnp.arctan(nxy[0]), jnp.arctan(nxy[1])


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
    return stance_switch(x, u.switch_shift, u.switch_yaw, tilt=config.switch_tilt,
                         height=config.switch_height, force_index=config.force_index)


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
    if config.sole_centre:
        assert params is not None  # the estimator passes its parameters
        uV, uS = _sole_centre_heights(params.robot, x, uV, uS)
    return uV, uS


def _sole_centre_heights(robot, x: Array, uV: dyn.PlaneInput, uS: dyn.PlaneInput):
    """First-order 3-D geometry the planar models lack, applied as a ground offset (and
    rate) of each contact point. A plane's contact points stand for edges of the sole seen
    along the other axis, whose centre lies at the sole's centre line, not at the node point:
    (l2 - l1)/2 along x for the front view's points, (b1 - b2)/2 along y (mirrored for the
    left foot) for the side view's; and the node points themselves lie off T's origin along
    that axis (the plan's x for the front view, y for the side view). A tilt in the other
    plane moves both vertically: a point at offset o along the other plane's horizontal
    axis rises by -o sin(angle) (LOG_FORMAT.md's tilt conventions). (Weighting the offset by
    the other plane's centre of pressure instead of the sole's centre was tried: worse.)"""
    cx = 0.5 * (robot.l2 - robot.l1)
    cy = 0.5 * (robot.b1 - robot.b2)  # right foot; the left foot is mirrored

    def offsets(phi, dphi, u_other, nodes, dnodes, centre):
        # nodes: (2,) plan positions of E, F along the other axis in T; centre: (2,) the
        # edge's centre from the node in the foot frame; phi the other plane's tilt
        a = jnp.stack([phi + u_other.alpha_r, phi + u_other.alpha_l])
        da = jnp.stack([dphi + u_other.dalpha_r, dphi + u_other.dalpha_l])
        h = -nodes * jnp.sin(phi) - centre * jnp.sin(a)
        dh = -dnodes * jnp.sin(phi) - nodes * jnp.cos(phi) * dphi - centre * jnp.cos(a) * da
        return h, dh

    hV, dhV = offsets(x[6], x[9], uS, jnp.stack([uV.r_E[0], uV.r_F[0]]),
                      jnp.stack([uV.dr_E[0], uV.dr_F[0]]), jnp.stack([cx, cx]))
    hS, dhS = offsets(x[0], x[3], uV, jnp.stack([uS.r_E[1], uS.r_F[1]]),
                      jnp.stack([uS.dr_E[1], uS.dr_F[1]]), jnp.stack([cy, -cy]))
    rep = lambda v: jnp.stack([v[0], v[0], v[1], v[1]])  # noqa: E731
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
    penetration, so that only a foot the model holds in the air while the plan has it on
    the ground is measured. Measured as 0 during the planned stance of each foot (terrain
    only): the step that makes an unknown ground height observable at once at touchdown,
    where the contact force, zero above the ground, has no gradient to the ground.
    """
    uV, uS = _with_states(config, u, x, p.biped)
    return _gaps(p, x, uV, uS)


def _gaps(p: EstimatorParams, x: Array, uV: dyn.PlaneInput, uS: dyn.PlaneInput) -> Array:
    """:func:`stance_gaps` from the plane inputs with the estimated states applied."""
    robot = p.biped.robot
    gV, gS = jax.vmap(lambda xi, ui: kin.contact_gaps(xi, ui, robot, "V")[0])(
        jnp.stack([x[:6], x[6:12]]), _both_planes(robot, uV, uS))  # heights: mirror-invariant
    tau = GAP_SCALE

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
            z = row.z.at[:8].set(jnp.stack(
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
        z = row.z.at[:N_BASE].set(jnp.stack(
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


# --------------------------------------------------------------------------- presets
def noise_preset(source: str, config: EstimatorConfig, *, force_std: float | None = None
                 ) -> Noise:
    """Q and R of both planes for the configured variant: the thesis's tables F.5/F.6 for
    z_full and z_acc, jaxest's own for the IMU measurement model (:func:`params.preset
    <jaxest.biped.params.preset>`).

    Extension blocks: the external-force states a random walk of ``force_std`` [N] per step
    (default: 20 N with the thesis's tables, :data:`~jaxest.biped.params.IMU_FORCE_Q` with
    jaxest's); the terrain states :data:`~jaxest.biped.params.GROUND_Q` per step of swing,
    their stance-gap rows :data:`~jaxest.biped.params.GAP_R`.
    """
    pv = bparams.preset(source, config.model, config.meas, "V")
    ps = bparams.preset(source, config.model, config.meas, "S")
    Q = [pv.Q, ps.Q]
    R = [pv.R, ps.R]
    if config.external_force:
        fq = (bparams.IMU_FORCE_Q if config.meas == "IMU" else 20.0**2) if force_std is None \
            else force_std**2
        Q.append(np.eye(2) * fq)
    if config.terrain:
        Q.append(np.eye(2) * bparams.GROUND_Q)
        R.append(np.eye(4) * bparams.GAP_R)
    return jax.device_put(Noise(_block_diag(*Q), _block_diag(*R)))


def _block_diag(*blocks) -> np.ndarray:
    """The block-diagonal matrix of square host matrices (numpy: these are constants, and
    eager jax would run a small compiled program for each)."""
    mats = [np.asarray(b, np.float64) for b in blocks]
    n = sum(b.shape[0] for b in mats)
    out = np.zeros((n, n))
    i = 0
    for b in mats:
        out[i:i + b.shape[0], i:i + b.shape[0]] = b
        i += b.shape[0]
    return out


@jax.jit
def _settled_height(biped: BipedParams) -> Array:
    """The contact's static penetration [m] with the weight on both feet (4 points)."""
    return _contact.static_penetration(biped.robot.m * biped.robot.g / 4.0, biped.contact)


def default_params(
    source: str = "SIM",
    config: EstimatorConfig = EstimatorConfig(),
    biped: BipedParams = bparams.DEFAULT,
    *,
    force_std0: float = 50.0,
    ground_std0: float = 1e-3,
) -> EstimatorParams:
    """Parameters with the thesis's values: tables F.1-F.3 and P0 of table F.7.

    The contact law's stiffness and damping are table F.2's times ``config.pads_per_point``
    (the pads one planar contact point stands for). ``x0`` is the prior's mean and the reset
    target (inclinations and rates are replaced by the measurement): zero offsets of T in
    I; with ``config.settled_prior`` its heights are the contact's static penetration with
    the weight on both feet (the model at rest), so that the filter does not start with a
    fall onto the springs.
    """
    pv = bparams.preset(source, config.model, config.meas, "V")
    ps = bparams.preset(source, config.model, config.meas, "S")
    blocks = [pv.P0, ps.P0]
    if config.external_force:
        blocks.append(np.eye(2) * force_std0**2)
    if config.terrain:
        blocks.append(np.eye(2) * ground_std0**2)
    if config.pads_per_point != 1.0:
        c = biped.contact
        biped = biped._replace(contact=c._replace(c_cont=c.c_cont * config.pads_per_point,
                                                  d_cont=c.d_cont * config.pads_per_point))
    x0 = np.zeros(config.n)
    if config.settled_prior and config.model == "KON":
        x0[[1, 7]] = _settled_height(biped)
    return EstimatorParams(
        biped=biped,
        gamma=jax.device_put(np.float64(bparams.FILTER.gamma)),
        x0=jax.device_put(x0),
        P0=jax.device_put(_block_diag(*blocks)),
    )


def initial_belief(params: EstimatorParams, steps: Steps) -> Gaussian:
    """Prior at step 0: the first IMU inclinations and rates, zero offsets (T at I's origin,
    on the ground), and the preset P0 (the thesis's eq. F.2 pattern with z = 0)."""
    imu = steps.u.imu
    x0 = params.x0.at[0].set(imu.phi[0, 0]).at[6].set(imu.phi[0, 1])
    x0 = x0.at[3].set(imu.dphi[0, 0]).at[9].set(imu.dphi[0, 1])
    return Gaussian(x0, params.P0)


# --------------------------------------------------------------------------- data
def _forward_fill_index(mask: np.ndarray) -> np.ndarray:
    """(T,) index of the last True at or before each step; before the first True, the first
    True (a sensor that starts after the plan lends its first sample to the prior instead of
    a NaN); 0 when there is none."""
    idx = np.where(mask, np.arange(mask.shape[0]), -1)
    filled = np.maximum.accumulate(idx)
    return np.where(filled < 0, int(np.argmax(mask)), filled)


def _previous_sample_index(mask: np.ndarray, last: np.ndarray, hold: bool) -> np.ndarray:
    """Index of the sample before the current one: the thesis's held value of step k-1
    (``hold``) or the previous distinct sample."""
    if hold:
        return np.concatenate([last[:1], last[:-1]])
    samples = np.flatnonzero(mask)
    if samples.size == 0:
        return last
    ordinal = np.maximum(np.cumsum(mask) - 1, 0)
    return samples[np.maximum(ordinal - 1, 0)]


def prepare_steps(
    plan: dict,
    imu: dict,
    imu_mask: Array,
    t: Array,
    dt: Array,
    config: EstimatorConfig = EstimatorConfig(),
    *,
    ft_right: dict | None = None,
    ft_left: dict | None = None,
    ft_mask: Array | None = None,
    g: float = 9.81,
) -> Steps:
    """Turn a log's aligned arrays into the :class:`Steps` the estimator scans over.

    plan: the ``jaxest.Plan`` fields, each (T, ...), plus ``switch`` (T,) bool,
          ``switch_shift`` (T, 2), ``switch_yaw`` (T,).
    imu:  ``orientation`` (T, 4), ``angular_velocity`` (T, 3), ``linear_acceleration`` (T, 3),
          aligned to the plan steps; ``imu_mask`` (T,) True where a new sample arrived.
    ft_right, ft_left: ``force``/``torque`` (T, 3) in T (KMS only), held between samples.
    t, dt: (T,) step times and intervals [s].

    Each held or previous IMU sample is converted to I with the current step's torso yaw,
    which expresses it in the current I (what eq. 3.39 asks for at a stance switch). With
    ``config.imu_notch``, the gyro and accelerometer samples are notched first
    (:func:`jaxest.core.notch.notch_imu`).
    """
    mask = np.asarray(imu_mask, bool)
    finite = np.all(np.isfinite(np.asarray(imu["orientation"])), -1) & np.all(
        np.isfinite(np.asarray(imu["linear_acceleration"])), -1) & np.all(
        np.isfinite(np.asarray(imu["angular_velocity"])), -1)
    mask = mask & finite
    if config.imu_notch is not None:
        imu, _ = notch_imu(imu, mask, np.asarray(t), config.imu_notch)
    last = _forward_fill_index(mask)
    prev = _previous_sample_index(mask, last, config.imu_mode == "hold")

    def sample(idx):
        return imu_mod.ImuSample(*(np.asarray(imu[k])[idx] for k in
                                   ("orientation", "angular_velocity", "linear_acceleration")))

    def held(ft):
        if ft is None:
            return None
        fm = np.ones(mask.shape, bool) if ft_mask is None else np.asarray(ft_mask, bool)
        fm = fm & np.all(np.isfinite(np.asarray(ft["force"])), -1)
        i = _forward_fill_index(fm)
        return {k: np.asarray(ft[k])[i] for k in ("force", "torque")}

    if config.imu_mode == "hold":
        rows = np.cumsum(mask) > 0  # from the first sample on, every step
    else:
        rows = mask
    host = ({k: np.asarray(v) for k, v in plan.items()}, sample(last), sample(prev),
            held(ft_right), held(ft_left), rows, np.asarray(t, np.float64),
            np.broadcast_to(np.asarray(dt, np.float64), mask.shape))
    T = mask.shape[0]
    if T == 0:
        return _steps_arrays(config, float(g), *host)
    # One program per (config, padded length): lengths are rounded up to whole blocks, the
    # padding repeats the last step and is cut off again on the host.
    T_pad = -(-T // _PREPARE_BLOCK) * _PREPARE_BLOCK
    padded = jax.tree_util.tree_map(
        lambda a: np.pad(a, [(0, T_pad - T)] + [(0, 0)] * (a.ndim - 1), mode="edge"), host)
    steps = jax.device_get(_prepare_program(config, float(g), *padded))
    return jax.device_put(jax.tree_util.tree_map(lambda a: a[:T], steps))


_PREPARE_BLOCK = 1024


def _steps_arrays(config: EstimatorConfig, g: float, plan: dict, cur: imu_mod.ImuSample,
                  prev: imu_mod.ImuSample, right: dict | None, left: dict | None,
                  rows: Array, t: Array, dt: Array) -> Steps:
    """The array part of :func:`prepare_steps`, one traceable function of the host's
    gathered samples: ``cur`` / ``prev`` the current and previous IMU sample of each step,
    ``right`` / ``left`` the held wrenches (or None), ``rows`` (T,) bool the steps that
    carry a measurement."""
    yaw = jnp.asarray(plan["torso_yaw"])
    new = imu_mod.imu_in_inertial_frame(cur, yaw, g=g, approximation=config.imu_approximation)
    old = imu_mod.imu_in_inertial_frame(prev, yaw, g=g, approximation=config.imu_approximation)
    phi_V, dphi_V, phi_S, dphi_S = imu_mod.plane_inclinations(
        new, jnp.asarray(plan["torso_tilt"]), jnp.asarray(plan["torso_tilt_rate"]))
    imu_step = ImuStep(
        phi=jnp.stack([phi_V, phi_S], -1),
        dphi=jnp.stack([dphi_V, dphi_S], -1),
        acc=new.acceleration,
        acc_prev=old.acceleration,
    )
    uV = dyn.plane_input(plan, "V", right, left)
    uS = dyn.plane_input(plan, "S", right, left)
    T = rows.shape[0]
    n = config.n
    feet = jnp.stack([jnp.asarray(plan["right_foot_position"])[:, 2],
                      jnp.asarray(plan["left_foot_position"])[:, 2]], -1)
    u = BipedInput(
        V=uV,
        S=uS,
        switch_shift=jnp.asarray(plan["switch_shift"], jnp.float64),
        switch_yaw=jnp.asarray(plan["switch_yaw"], jnp.float64),
        imu=imu_step,
        x_prev=jnp.zeros((T, n)),
        x_pred=jnp.zeros((T, n)),
        swing=jnp.clip(feet / config.swing_height, 0.0, 1.0),
    )
    z = jnp.zeros((T, config.m))
    zmask = jnp.broadcast_to(jnp.asarray(rows)[:, None], z.shape)
    if config.meas == "IMU":  # the sensor's own quantities, no previous estimate involved
        a = imu_step.acc
        z = z.at[:, :8].set(jnp.stack(
            [imu_step.phi[:, 0], imu_step.dphi[:, 0], a[:, 1], a[:, 2],
             imu_step.phi[:, 1], imu_step.dphi[:, 1], a[:, 0], a[:, 2]], -1))
    k = 8 if config.meas != "FULL" else 12
    if config.terrain:  # a foot's gap is measured while the plan has it on the ground
        stance = feet < 0.2 * config.swing_height
        zmask = zmask.at[:, k:k + 4].set(jnp.concatenate([stance, stance], -1))
    return make_steps(z, mask=zmask, u=u, t=t, dt=dt)


_prepare_program = jax.jit(_steps_arrays, static_argnums=(0, 1))
