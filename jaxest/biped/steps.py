"""The estimator's inputs: a log's aligned arrays turned into the
:class:`~jaxest.core.types.Steps` the filter scans over (:func:`prepare_steps`): per step the
plane inputs of both planes, the stance switch and the IMU data in I (:class:`BipedInput`,
:class:`ImuStep`), and the measurement vector with its mask where the measurement model reads
the sensor directly.
"""

from __future__ import annotations

from typing import Callable, Literal, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

import jaxest  # noqa: F401  (float64)
from jaxest.biped import dynamics as dyn
from jaxest.biped import imu as imu_mod
from jaxest.biped.config import EstimatorConfig
from jaxest.core.data import StepRows, make_steps, map_rows_host, map_rows_lazy
from jaxest.core.notch import notch_imu
from jaxest.core.types import Array, Steps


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
    x_prev, x_pred: (n,) filled in by the filter's ``prepare_update`` for
                  ``acc_evaluation="previous"``, the only reader; (0,) in the prepared data.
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


# --------------------------------------------------------------------------- data
def _forward_fill_index(mask: np.ndarray) -> np.ndarray:
    """(T,) index of the last True at or before each step; before the first True, the first
    True (a sensor that starts after the plan lends its first sample to the prior instead of
    a NaN); 0 when there is none."""
    idx = np.where(mask, np.arange(mask.shape[0]), -1)
    filled = np.maximum.accumulate(idx)
    return np.where(filled < 0, int(np.argmax(mask)), filled)


def plan_stance(feet: Array, swing_height: float) -> Array:
    """The plan's stance, (T, 2) bool (right, left): the planned foot height (T, 2) [m] below
    a fifth of ``swing_height`` (numpy or jax arrays)."""
    return feet < 0.2 * swing_height


FT_NOISE_SIGMAS = 5.0
"""A foot counts as loaded (:func:`sensed_stance`) only where its normal force exceeds the
sensor's offset by at least this many of its noise sigmas."""

FT_MIN_AGREEMENT = 0.8
"""A foot's sensed stance (:func:`sensed_stance`) is used only where it agrees with the
plan's on at least this share of the steps; otherwise the sensor is taken as unusable (a
dead channel, another unit or axis) and the plan's stance stands."""


class SensedStance(NamedTuple):
    """:func:`sensed_stance`'s result: ``stance`` (T, 2) bool (right, left) and, per foot,
    where it comes from (``source``, two texts: ``"sensor"``, ``"sensor, reversed sign"``,
    ``"plan: no samples"`` or ``"plan: the sensor agrees with the plan on N % of the
    steps"``)."""

    stance: np.ndarray
    source: tuple[str, str]


def sensed_stance(force_z: np.ndarray, sampled: np.ndarray, feet: np.ndarray, *,
                  weight: float, fraction: float, swing_height: float) -> SensedStance:
    """Which feet stand on the ground, (T, 2) bool (right, left), from the force sensors.

    force_z: (T, 2) [N] each foot's normal force (``/ft/*``'s ``force[2]``, in T);
    sampled: (T, 2) bool, True where a sample arrived; feet: (T, 2) [m] the plan's foot
    heights; weight [N] the robot's.

    Per foot, the sensor's offset and noise are the median and the scaled median absolute
    deviation of its force while the plan has the foot in full swing (planned height at
    least ``swing_height``; an offset of 0 and no noise where fewer than 50 such samples).
    The foot is loaded while its last finite sample exceeds the offset by ``fraction``
    times ``weight`` or :data:`FT_NOISE_SIGMAS` sigmas, whichever is larger (or falls below
    it by as much, for a sensor that reports the force on the ground instead, LOG_FORMAT.md's
    sign reversed: the sign that agrees with the plan is taken). Before a
    foot's first sample, and for a foot without any, the plan's stance (:func:`plan_stance`,
    what the estimator uses without sensors); also for a foot
    whose sensed stance agrees with the plan's on fewer than :data:`FT_MIN_AGREEMENT` of the
    steps.
    """
    feet = np.asarray(feet, np.float64)
    stance = plan_stance(feet, swing_height)
    source = ["plan: no samples", "plan: no samples"]
    for j in range(2):
        f = np.asarray(force_z[:, j], np.float64)
        ok = np.asarray(sampled[:, j], bool) & np.isfinite(f)
        if not ok.any():
            continue
        air = ok & (feet[:, j] >= swing_height)
        offset = sigma = 0.0
        if air.sum() >= 50:
            offset = float(np.median(f[air]))
            sigma = 1.4826 * float(np.median(np.abs(f[air] - offset)))
        load = f[_forward_fill_index(ok)] - offset
        threshold = max(fraction * weight, FT_NOISE_SIGMAS * sigma)
        started = np.cumsum(ok) > 0
        # the contract's sign (the force on the robot), else the ground's side of it
        agreement = []
        for sign in (1.0, -1.0):
            sensed = np.where(started, sign * load > threshold, stance[:, j])
            agreement.append(float(np.mean(sensed == stance[:, j])))
            if agreement[-1] >= FT_MIN_AGREEMENT:
                stance[:, j] = sensed
                source[j] = "sensor" if sign > 0 else "sensor, reversed sign"
                break
        else:
            source[j] = (f"plan: the sensor agrees with the plan on {100 * max(agreement):.0f} "
                         "% of the steps")
    return SensedStance(stance, (source[0], source[1]))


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
    stance: Array | None = None,
    g: float = 9.81,
) -> Steps:
    """Turn a log's aligned arrays into the :class:`Steps` the estimator scans over.

    plan: the ``jaxest.Plan`` fields, each (T, ...), plus ``switch`` (T,) bool,
          ``switch_shift`` (T, 2), ``switch_yaw`` (T,).
    imu:  ``orientation`` (T, 4), ``angular_velocity`` (T, 3), ``linear_acceleration`` (T, 3),
          aligned to the plan steps; ``imu_mask`` (T,) True where a new sample arrived.
    ft_right, ft_left: ``force``/``torque`` (T, 3) in T (KMS only), held between samples.
    stance: (T, 2) bool, the steps at which each foot's stance-gap rows are measured
            (terrain; :func:`sensed_stance`); None: the plan's stance.
    t, dt: (T,) step times and intervals [s].

    Each held or previous IMU sample is converted to I with the current step's torso yaw,
    which expresses it in the current I (what eq. 3.39 asks for at a stance switch). With
    ``config.imu_notch``, the gyro and accelerometer samples are notched first
    (:func:`jaxest.core.notch.notch_imu`).

    Returns numpy arrays on the host (the filter moves one time chunk at a time to the
    device), computed in blocks of rows (:func:`jaxest.core.data.map_rows_host`); a field
    that is the same at every step (KON's zero wrenches, a flat plan's ground) is a read-only
    broadcast view of one row, so a 10-minute log's steps take 0.2 GB instead of 0.32.
    """
    layout = StepsLayout.of(config)
    host, T = _host_rows(plan, imu, imu_mask, t, dt, config, ft_right, ft_left, ft_mask,
                         stance)
    if T == 0:
        return _steps_arrays(layout, float(g), *host(0, 0))
    # One program per (layout, padded length), and one for every log longer than a block;
    # the steps stay on the host; the filter moves them to the device one chunk at a time.
    return map_rows_host(lambda h: _prepare_program(layout, float(g), *h), host, T,
                         multiple=_PREPARE_BLOCK)


def prepare_step_rows(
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
    stance: Array | None = None,
    g: float = 9.81,
) -> StepRows:
    """:func:`prepare_steps` made a window of rows at a time
    (:class:`~jaxest.core.data.StepRows`), for a filter that runs in time chunks: the
    notches and sample indices are computed for the whole log here, the rows of a window
    when it is asked for, in the blocks :func:`prepare_steps` computes
    (:func:`~jaxest.core.data.map_rows_lazy`: the same programs, bit for bit the same rows;
    one block of up to 16384 rows held at a time)."""
    layout = StepsLayout.of(config)
    host, T = _host_rows(plan, imu, imu_mask, t, dt, config, ft_right, ft_left, ft_mask,
                         stance)
    return StepRows(T, map_rows_lazy(lambda h: _prepare_program(layout, float(g), *h), host, T,
                                     multiple=_PREPARE_BLOCK))


def _host_rows(plan: dict, imu: dict, imu_mask: Array, t: Array, dt: Array,
               config: EstimatorConfig, ft_right: dict | None, ft_left: dict | None,
               ft_mask: Array | None, stance: Array | None
               ) -> tuple[Callable[[int, int], tuple], int]:
    """``(host, T)``: ``host(s, e)`` the prepare program's inputs of steps s .. e, gathered
    on the host (numpy), for a log of T steps (:func:`prepare_steps`' arguments)."""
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

    def held_index(ft):  # each step's last finite wrench sample
        if ft is None:
            return None
        fm = np.ones(mask.shape, bool) if ft_mask is None else np.asarray(ft_mask, bool)
        return _forward_fill_index(fm & np.all(np.isfinite(np.asarray(ft["force"])), -1))

    if config.imu_mode == "hold":
        rows = np.cumsum(mask) > 0  # from the first sample on, every step
    else:
        rows = mask
    plan = {k: np.asarray(v) for k, v in plan.items()}
    wrenches = [(ft, held_index(ft)) for ft in (ft_right, ft_left)]
    t = np.asarray(t, np.float64)
    dt = np.broadcast_to(np.asarray(dt, np.float64), mask.shape)
    if stance is not None:
        stance = np.asarray(stance, bool)

    def host(s: int, e: int) -> tuple:  # the program's inputs of steps s .. e
        held = [None if ft is None else {k: np.asarray(ft[k])[i[s:e]] for k in ("force", "torque")}
                for ft, i in wrenches]
        return ({k: v[s:e] for k, v in plan.items()}, sample(last[s:e]), sample(prev[s:e]),
                *held, rows[s:e], t[s:e], dt[s:e], None if stance is None else stance[s:e])

    return host, int(mask.shape[0])


_PREPARE_BLOCK = 1024


class StepsLayout(NamedTuple):
    """The fields of an :class:`EstimatorConfig` that :func:`_steps_arrays` reads: its static
    key, so that configurations that differ elsewhere (the notches and the IMU mode, applied
    on the host; the transition's settings) share one compiled program. The raw-IMU
    reference of :mod:`jaxest.evaluation` shares the default estimator's this way."""

    imu_approximation: Literal["full", "thesis"]
    meas: Literal["FULL", "ACC", "IMU"]
    terrain: bool
    swing_height: float
    m: int

    @classmethod
    def of(cls, config: EstimatorConfig) -> "StepsLayout":
        return cls(config.imu_approximation, config.meas, config.terrain,
                   float(config.swing_height), config.m)


def _steps_arrays(layout: StepsLayout, g: float, plan: dict, cur: imu_mod.ImuSample,
                  prev: imu_mod.ImuSample, right: dict | None, left: dict | None,
                  rows: Array, t: Array, dt: Array, stance: Array | None = None) -> Steps:
    """The array part of :func:`prepare_steps`, one traceable function of the host's
    gathered samples: ``cur`` / ``prev`` the current and previous IMU sample of each step,
    ``right`` / ``left`` the held wrenches (or None), ``rows`` (T,) bool the steps that
    carry a measurement, ``stance`` (T, 2) bool or None (:func:`prepare_steps`)."""
    yaw = jnp.asarray(plan["torso_yaw"])
    new = imu_mod.imu_in_inertial_frame(cur, yaw, g=g, approximation=layout.imu_approximation)
    old = imu_mod.imu_in_inertial_frame(prev, yaw, g=g, approximation=layout.imu_approximation)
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
    feet = jnp.stack([jnp.asarray(plan["right_foot_position"])[:, 2],
                      jnp.asarray(plan["left_foot_position"])[:, 2]], -1)
    u = BipedInput(
        V=uV,
        S=uS,
        switch_shift=jnp.asarray(plan["switch_shift"], jnp.float64),
        switch_yaw=jnp.asarray(plan["switch_yaw"], jnp.float64),
        imu=imu_step,
        x_prev=jnp.zeros((T, 0)),  # no room in the data: the filter's prepare fills them
        x_pred=jnp.zeros((T, 0)),
        swing=jnp.clip(feet / layout.swing_height, 0.0, 1.0),
    )
    z = jnp.zeros((T, layout.m))
    zmask = jnp.broadcast_to(jnp.asarray(rows)[:, None], z.shape)
    if layout.meas == "IMU":  # the sensor's own quantities, no previous estimate involved
        a = imu_step.acc
        z = z.at[:, :8].set(jnp.stack(
            [imu_step.phi[:, 0], imu_step.dphi[:, 0], a[:, 1], a[:, 2],
             imu_step.phi[:, 1], imu_step.dphi[:, 1], a[:, 0], a[:, 2]], -1))
    k = 8 if layout.meas != "FULL" else 12
    if layout.terrain:  # a foot's gap is measured while it stands (sensed, else planned)
        if stance is None:
            stance = plan_stance(feet, layout.swing_height)
        zmask = zmask.at[:, k:k + 4].set(jnp.concatenate([stance, stance], -1))
    return make_steps(z, mask=zmask, u=u, t=t, dt=dt)


_prepare_program = jax.jit(_steps_arrays, static_argnums=(0, 1))
