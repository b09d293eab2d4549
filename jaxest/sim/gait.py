"""Walking pattern generator: every ``/plan`` field of LOG_FORMAT.md, with stance switches.

The generator is parametric (:class:`GaitParams`, every leaf a float that may be traced) and
array based: :func:`make_plan` evaluates a closed-form gait on the grid ``t_i = i dt``
(``i = 0 .. T-1``, ``T`` static) and runs under ``jit`` and ``vmap`` (over gait parameters too;
the number of footsteps that fit into ``T`` samples is bounded statically by
:data:`MIN_STEP_DURATION`).

Construction (all in a fixed gait frame W, z up, ground at z = 0; W's origin is the COM's
ground projection at t = 0):

* time line: standing for ``stand_time``; then steps k = 0, 1, ... of ``step_duration`` Ts,
  each a single-support phase (SS, the first ``(1 - double_support) Ts``) followed by a
  double-support phase (DS). Step 0 swings the left foot (the right foot is the first stance
  foot); steps alternate. After ``n_steps`` steps the robot stands again.
* progress: a speed factor r(t) in [0, 1] (quintic smooth ramps over ``ramp_start`` steps
  from the first lift-off and over ``ramp_stop`` steps ending at mid-SS of the last step) and
  its integral R(t) [s]. The path heading is psi(t) = turn_rate R(t), the path point
  p(t) = int speed (cos psi, sin psi) dt in closed form (constant curvature; turning on the spot
  when speed = 0).
* COM (horizontal): the bounded solution of the linear inverted pendulum (LIPM,
  x - (h/g) x'' = p) for a piecewise-linear ZMP reference p(t): p rests on the stance sole
  centre during SS (laterally ``sway`` from the path centre line) and moves linearly to the
  next sole centre during DS; it starts at the midpoint of the feet and returns there after
  the last step. The solution is closed form, a sum of ramp responses
  max(u, 0) + exp(-omega |u|)/(2 omega), omega = sqrt(g/h), one pair per transfer segment; it
  is C2, previews the footsteps (the weight shift starts before the first lift-off) and keeps
  the ZMP of the plan exactly on the sole centre during SS.
  COM height: com_height + com_bob env(t) cos(2 pi (t - t_m0)/Ts) (env: smooth on/off windows
  around the first and the last step).
* footholds: foothold j (j >= 1) is placed where the reference path is at mid-SS of step j,
  p + Rot(psi) (node_offset, +-step_width/2) (node_offset = -foot_center puts the sole centre,
  not the node point, under the COM line: LOLA's node E lies l2 = 45 mm behind the toe and
  l1 = 235 mm in front of the heel); j = 0 and j = -1 are the initial right and left feet.
  Feet yaw with the path heading at their foothold.
* swing foot: horizontal position and yaw blend with the quintic smoothstep S5(u) (zero
  velocity and acceleration at lift-off and touch-down), height lift_height * 64 u^3 (1-u)^3,
  u = phase / SS duration. The feet and the COM are C2 in time.
* torso: yaw = path heading; tilt (beta_V, beta_S) = (torso_roll sin(pi ...), torso_pitch
  sin(2 pi ...)) times env (zero by default).
* planning frame T = the stance foothold (node point on the ground, foothold yaw). T moves to
  the next foothold at mid-DS of every step ("after a completed step": the new foot has landed
  and carries load). On that sample every field is already in the new T, ``switch`` is True,
  ``switch_shift`` is the planned shift of T's origin (in the old T, which the planner takes
  for I before the switch; the simulator replaces it by the exact shift in I) and
  ``switch_yaw`` the heading change.

Velocities and accelerations are exact time derivatives of the positions (forward-mode
autodiff in t of the closed-form gait), so they match finite differences.

Named scenarios (:func:`scenario`, :data:`SCENARIOS`) return a :class:`GaitParams` and a
:class:`Disturbance` (pushes, a board, parameter errors), the latter used by
:mod:`jaxest.sim.simulate`.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import jaxest  # noqa: F401  (enables jax_enable_x64 before any array is created)
import jax
import jax.numpy as jnp

from jaxest import schema
from jaxest.biped.params import LOLA

Array = Any

MIN_STEP_DURATION = 0.3
"""[s] smallest step duration for which the static footstep buffer of :func:`make_plan` is
sized (``max(T dt / MIN_STEP_DURATION + 3, MIN_FOOTHOLDS)`` footholds); with shorter steps the
robot stands still once the buffer is used up."""

G = 9.81  # [m/s^2] gravity of the LIPM that shapes the planned COM

PLAN_FIELDS = tuple(name for name, _ in (*schema.PLAN_FIELDS, *schema.SWITCH_FIELDS))
"""Keys of the dict returned by :func:`make_plan`: the jaxest.Plan fields and the switch arrays
(:data:`jaxest.schema.PLAN_FIELDS`, :data:`jaxest.schema.SWITCH_FIELDS`)."""


class GaitParams(NamedTuple):
    """Parameters of the walking pattern (floats; any leaf may be traced / vmapped).

    speed:          [m/s] steady forward speed (step length = speed * step_duration)
    step_duration:  [s] duration Ts of one step (SS + DS); >= MIN_STEP_DURATION
    double_support: [-] DS fraction of a step, in (0, 1)
    step_width:     [m] lateral distance of the two feet node points
    lift_height:    [m] peak swing-foot lift
    com_height:     [m] planned COM height above the soles (T's origin)
    sway:           [m] lateral excursion of the ZMP reference from the path centre line in
                    SS (step_width/2 = on the sole centre; 0 = no lateral sway)
    turn_rate:      [rad/s] heading rate at full speed (curves); yaw appears at switches
    stand_time:     [s] standing before the first lift-off
    ramp_start:     [steps] length of the speed ramp-up
    ramp_stop:      [steps] length of the speed ramp-down (ends at mid-SS of the last step)
    n_steps:        [-] number of steps, then standing (use a large value to walk to the end)
    com_bob:        [m] vertical COM oscillation amplitude (twice per stride)
    torso_pitch:    [rad] amplitude of the planned torso tilt beta_S (twice per stride)
    torso_roll:     [rad] amplitude of the planned torso tilt beta_V (once per stride)
    foot_center:    [m] x of the sole centre relative to the node point ((l2 - l1)/2 for LOLA)
    """

    speed: Array = 0.5
    step_duration: Array = 0.8
    double_support: Array = 0.2
    step_width: Array = 0.25
    lift_height: Array = 0.05
    com_height: Array = 0.9
    sway: Array = 0.125
    turn_rate: Array = 0.0
    stand_time: Array = 1.0
    ramp_start: Array = 2.0
    ramp_stop: Array = 2.0
    n_steps: Array = 1.0e4
    com_bob: Array = 0.0
    torso_pitch: Array = 0.0
    torso_roll: Array = 0.0
    foot_center: Array = float(0.5 * (LOLA.l2 - LOLA.l1))


class Disturbance(NamedTuple):
    """Unplanned disturbances and truth-parameter errors of a simulation (floats, vmappable).

    push_time:     [s] start of a half-sine force pulse at the COM
    push_duration: [s] its duration
    push_force:    (3,) [N] its peak value, in the current frame I (zeros: no push)
    board_height:  [m] height of a board on the floor (0: flat floor)
    board_x0:      [m] start of the board along x of the initial frame I (full width in y)
    board_length:  [m] its length along x
    board_edge:    [m] width of the smooth (C1) edges of the height field
    mass_scale, inertia_scale, contact_scale: [-] truth parameters = nominal * scale (mass m;
                   theta_V, theta_S and theta_z; contact stiffness c_cont and damping d_cont);
                   the log's robot metadata keeps the nominal values (thesis sec. 4.3)
    """

    push_time: Array = 0.0
    push_duration: Array = 0.15
    push_force: Array = (0.0, 0.0, 0.0)
    board_height: Array = 0.0
    board_x0: Array = 2.0
    board_length: Array = 1.0
    board_edge: Array = 0.005
    mass_scale: Array = 1.0
    inertia_scale: Array = 1.0
    contact_scale: Array = 1.0


# ----------------------------------------------------------------------------------------------
# Smooth primitives
# ----------------------------------------------------------------------------------------------
def smooth5(u: Array) -> Array:
    """Quintic smoothstep S5(clip(u, 0, 1)) = 10u^3 - 15u^4 + 6u^5 (C2: zero rate and
    curvature at both ends)."""
    u = jnp.clip(u, 0.0, 1.0)
    return u**3 * (10.0 - 15.0 * u + 6.0 * u**2)


def _int_smooth5(u: Array) -> Array:
    """int_0^u S5 for any u (0 below 0, 1/2 + (u - 1) above 1)."""
    uc = jnp.where((u > 0.0) & (u < 1.0), u, 0.5)
    inner = uc**4 * (2.5 - 3.0 * uc + uc**2)
    return jnp.where(u <= 0.0, 0.0, jnp.where(u >= 1.0, u - 0.5, inner))


def _rot2(psi: Array) -> Array:
    c, s = jnp.cos(psi), jnp.sin(psi)
    return jnp.stack([jnp.stack([c, -s]), jnp.stack([s, c])])


def _f(x: Array) -> Array:
    return jnp.asarray(x, dtype=jnp.float64)


class _Timing(NamedTuple):
    Ts: Array
    ss: Array  # SS duration
    t0: Array  # first lift-off
    n: Array  # number of steps (float, integer valued, <= buffer)
    tau_up: Array
    tau_dn: Array
    t_dn: Array  # start of the ramp-down
    t_m0: Array  # mid-SS of step 0


def _timing(g: GaitParams, n_max: int) -> _Timing:
    Ts = _f(g.step_duration)
    ss = (1.0 - _f(g.double_support)) * Ts
    t0 = _f(g.stand_time)
    n = jnp.clip(jnp.floor(_f(g.n_steps)), 0.0, float(n_max))
    tau_up = jnp.maximum(_f(g.ramp_start) * Ts, 1e-3)
    tau_dn = jnp.maximum(_f(g.ramp_stop) * Ts, 1e-3)
    t_m0 = t0 + 0.5 * ss
    t_dn_end = t_m0 + (n - 1.0) * Ts  # mid-SS of the last step
    return _Timing(Ts, ss, t0, n, tau_up, tau_dn, t_dn_end - tau_dn, t_m0)


def _progress(g: GaitParams, tm: _Timing, t: Array) -> tuple[Array, Array]:
    """(r(t) speed factor [-], R(t) = int r dt [s]); the ramp-down only if n >= 1."""
    walk = (tm.n >= 1.0).astype(jnp.float64)
    r = smooth5((t - tm.t0) / tm.tau_up) - smooth5((t - tm.t_dn) / tm.tau_dn)
    R = tm.tau_up * _int_smooth5((t - tm.t0) / tm.tau_up) - tm.tau_dn * _int_smooth5(
        (t - tm.t_dn) / tm.tau_dn
    )
    return walk * r, walk * R


def _path(g: GaitParams, R: Array) -> tuple[Array, Array]:
    """Path point p (2,) [m] and heading psi [rad] after progress R [s] (constant curvature)."""
    v, w = _f(g.speed), _f(g.turn_rate)
    x = w * R
    px = v * R * jnp.sinc(x / jnp.pi)
    py = v * R * jnp.sin(0.5 * x) * jnp.sinc(x / (2.0 * jnp.pi))
    return jnp.stack([px, py]), x


def _envelope(tm: _Timing, t: Array) -> Array:
    """Sway on/off window: on during the Ts before the first virtual zero crossing (just before
    the first lift-off, while both feet are down), off during the Ts after the zero crossing
    in the last DS."""
    z0 = tm.t_m0 - 0.5 * tm.Ts
    z1 = tm.t_m0 + (tm.n - 0.5) * tm.Ts
    on = smooth5((t - (z0 - tm.Ts)) / tm.Ts)
    off = 1.0 - smooth5((t - z1) / tm.Ts)
    return jnp.where(tm.n >= 1.0, on * off, 0.0)


def footholds(g: GaitParams, n_max: int) -> Array:
    """Footholds j = -1 .. n_max + 1 in W, shape (n_max + 3, 4): (x, y, z = 0, yaw).

    Row j + 1 holds foothold j: j = -1 initial left foot, j = 0 initial right foot, j >= 1 the
    landing point of step j - 1 (right foot for even j, left for odd j).
    """
    tm = _timing(g, n_max)
    j = jnp.arange(-1, n_max + 2, dtype=jnp.float64)
    t_place = jnp.where(j >= 1.0, tm.t_m0 + j * tm.Ts, 0.0)
    _, R = _progress(g, tm, t_place)
    p, psi = jax.vmap(lambda RR: _path(g, RR))(R)
    side = jnp.where(jnp.mod(j, 2.0) == 0.0, -1.0, 1.0)  # right: -1 (-y), left: +1
    off = jnp.stack([-_f(g.foot_center) + 0.0 * j, side * 0.5 * _f(g.step_width)], axis=-1)
    c, s = jnp.cos(psi), jnp.sin(psi)
    xy = p + jnp.stack([c * off[:, 0] - s * off[:, 1], s * off[:, 0] + c * off[:, 1]], axis=-1)
    return jnp.concatenate([xy, jnp.zeros_like(j)[:, None], psi[:, None]], axis=-1)


class _FootBlend(NamedTuple):
    j_from: Array  # int foothold index (j, not row)
    j_to: Array
    u: Array  # swing phase in [0, 1] (0 for a stance foot)


def _step_state(tm: _Timing, t: Array) -> tuple[Array, Array, Array]:
    """(k step index (float, may be <0 or >= n), swinging-step flag, swing phase u)."""
    k = jnp.floor((t - tm.t0) / tm.Ts)
    active = (k >= 0.0) & (k < tm.n)
    u = jnp.clip((t - tm.t0 - k * tm.Ts) / tm.ss, 0.0, 1.0)
    return k, active, u


def _foot_blend(tm: _Timing, t: Array, parity: int) -> _FootBlend:
    """Which footholds foot ``parity`` (0 right, 1 left) blends between at time t."""
    k, active, u = _step_state(tm, t)
    swinging = active & (jnp.mod(k + 1.0, 2.0) == parity)
    kc = jnp.clip(k, 0.0, tm.n)
    j_last = kc - jnp.mod(kc - parity, 2.0)
    j_from = jnp.where(swinging, k - 1.0, j_last)
    j_to = jnp.where(swinging, k + 1.0, j_last)
    return _FootBlend(j_from.astype(jnp.int32), j_to.astype(jnp.int32), jnp.where(swinging, u, 0.0))


def stance_index(g: GaitParams, t: Array, n_max: int) -> Array:
    """Foothold index sigma(t) of the planning frame T (int32): 0 until mid-DS of step 0, then
    k + 1 after mid-DS of step k, at most n_steps."""
    tm = _timing(g, n_max)
    sig = jnp.floor((t - tm.t0) / tm.Ts + 0.5 * _f(g.double_support))
    return jnp.clip(sig, 0.0, tm.n).astype(jnp.int32)


def _lipm_ramp(u: Array, omega: Array) -> Array:
    """Bounded LIPM response to a unit ZMP ramp max(u, 0): max(u, 0) + exp(-omega |u|)/(2 omega).

    It solves x - x''/omega^2 = max(u, 0) and is C2 (value 1/(2 omega), slope 1/2 and curvature
    omega/2 at u = 0)."""
    # branch-wise with ``where`` so that the derivative at u = 0 is exact (max/abs ties are not)
    up = jnp.where(u >= 0.0, u, 0.0)
    un = jnp.where(u < 0.0, u, 0.0)
    return jnp.where(
        u >= 0.0, up + jnp.exp(-omega * up) / (2.0 * omega), jnp.exp(omega * un) / (2.0 * omega)
    )


def _zmp_segments(g: GaitParams, fh: Array, tm: _Timing) -> tuple[Array, Array, Array, Array]:
    """Piecewise-linear ZMP reference as transfer segments.

    The ZMP rests at the stance sole centre (shifted towards the path centre line so that its
    lateral distance from the line is ``sway``) during SS and moves linearly during DS:
    segment 0 shifts from the midpoint of the initial feet to the first stance foot during the
    DS-long interval before the first lift-off, segment k + 1 (k = 0 .. n-2) moves from
    foothold k to k + 1 during the DS of step k, the last one back to the midpoint of the final
    two footholds. Returns (P_start (2,), slope (n_seg, 2) [m/s], t_a (n_seg,), t_b (n_seg,)).
    """
    n_rows = fh.shape[0]  # footholds j = -1 .. n_max + 1
    j = jnp.arange(-1, n_rows - 1, dtype=jnp.float64)
    c, s_ = jnp.cos(fh[:, 3]), jnp.sin(fh[:, 3])
    fc = _f(g.foot_center)
    side = jnp.where(jnp.mod(j, 2.0) == 0.0, -1.0, 1.0)
    inset = 0.5 * _f(g.step_width) - _f(g.sway)  # towards the centre line
    lat = -side * inset
    centre = fh[:, :2] + jnp.stack([c * fc - s_ * lat, s_ * fc + c * lat], axis=-1)  # (rows, 2)
    mid0 = 0.5 * (centre[0] + centre[1])
    dsT = tm.Ts - tm.ss
    # segment 0
    a0, b0 = mid0, centre[1]
    ta0, tb0 = tm.t0 - dsT, tm.t0
    # segments for steps k = 0 .. n_max: from foothold k to k+1 (rows k+1 -> k+2)
    k = jnp.arange(0, n_rows - 2, dtype=jnp.float64)
    A = centre[1:-1]
    B = centre[2:]
    last = k == tm.n - 1.0
    B = jnp.where(last[:, None], 0.5 * (A + B), B)
    B = jnp.where((k < tm.n)[:, None], B, A)  # inactive: no motion
    ta = tm.t0 + k * tm.Ts + tm.ss
    tb = tm.t0 + (k + 1.0) * tm.Ts
    walk = tm.n >= 1.0
    b0 = jnp.where(walk, b0, a0)
    P_a = jnp.concatenate([a0[None], A])
    P_b = jnp.concatenate([b0[None], B])
    t_a = jnp.concatenate([ta0[None], ta])
    t_b = jnp.concatenate([tb0[None], tb])
    slope = (P_b - P_a) / (t_b - t_a)[:, None]
    return mid0, slope, t_a, t_b


def _world(g: GaitParams, fh: Array, n_max: int, t: Array) -> Array:
    """Planned quantities in W at time t as one vector (17,):
    com (3), right node (3), left node (3), beta (2) = (beta_V, beta_S), torso yaw, right yaw,
    left yaw, right swing phase u, left swing phase u, sway envelope."""
    tm = _timing(g, n_max)
    _, R = _progress(g, tm, t)
    _, psi = _path(g, R)
    env = _envelope(tm, t)
    Ts, h = tm.Ts, _f(g.com_height)
    ph = jnp.pi * (t - tm.t_m0) / Ts
    omega = jnp.sqrt(G / h)
    P0, slope, t_a, t_b = _zmp_segments(g, fh, tm)
    resp = _lipm_ramp(t - t_a, omega) - _lipm_ramp(t - t_b, omega)  # (n_seg,)
    com_xy = P0 + jnp.sum(slope * resp[:, None], axis=0)
    com_z = h + _f(g.com_bob) * env * jnp.cos(2.0 * ph)
    beta = jnp.stack([_f(g.torso_roll) * env * jnp.sin(ph),
                      _f(g.torso_pitch) * env * jnp.sin(2.0 * ph)])

    def foot(parity: int) -> tuple[Array, Array, Array]:
        b = _foot_blend(tm, t, parity)
        a, z = fh[b.j_from + 1], fh[b.j_to + 1]
        s = smooth5(b.u)
        xy = a[:2] + (z[:2] - a[:2]) * s
        height = _f(g.lift_height) * 64.0 * b.u**3 * (1.0 - b.u) ** 3
        yaw = a[3] + (z[3] - a[3]) * s
        return jnp.concatenate([xy, height[None]]), yaw, b.u

    rp, ry, ru = foot(0)
    lp, ly, lu = foot(1)
    return jnp.concatenate(
        [jnp.concatenate([com_xy, com_z[None]]), rp, lp, beta,
         jnp.stack([psi, ry, ly, ru, lu, env])]
    )  # fmt: skip


MIN_FOOTHOLDS = 40
"""Smallest footstep buffer, so that plans of logs up to ~11 s are identical prefixes of each
other (the LIPM COM of a sample depends, very weakly, on all buffered footholds)."""


def n_footholds(T: int, dt: float) -> int:
    """Static size of the footstep buffer for a log of T samples at dt."""
    return max(int(math.ceil(T * dt / MIN_STEP_DURATION)) + 3, MIN_FOOTHOLDS)


def make_plan_full(gait: GaitParams, T: int, dt: float = 0.002) -> tuple[dict, dict]:
    """The plan (see :func:`make_plan`) and internal extras the simulator needs.

    extras (all (T,) unless noted; yaw angles relative to the current T):
        torso_yaw_rate, torso_yaw_acceleration [rad/s, rad/s^2];
        right_foot_yaw, left_foot_yaw [rad], right_foot_yaw_rate, left_foot_yaw_rate [rad/s];
        stance (int32) foothold index of T; shift_T (T, 3) planned shift of T's origin in the
        old T (zeros off switches); footholds (n+3, 4) in W; right_from, right_to, left_from,
        left_to (int32 foothold indices), right_u, left_u (swing phases), t (T,) [s].
    """
    n_max = n_footholds(T, dt)
    fh = footholds(gait, n_max)
    t = jnp.arange(T, dtype=jnp.float64) * dt
    fw = lambda tt: _world(gait, fh, n_max, tt)  # noqa: E731

    def derivs(tt):
        def vel(t1):
            return jax.jvp(fw, (t1,), (jnp.ones_like(t1),))

        (p, v), (_, a) = jax.jvp(vel, (tt,), (jnp.ones_like(tt),))
        return p, v, a

    P, V, A = jax.vmap(derivs)(t)
    sig = stance_index(gait, t, n_max)
    F = fh[sig + 1]  # (T, 4) current T frame in W
    psiT = F[:, 3]
    c, s = jnp.cos(psiT), jnp.sin(psiT)

    def to_T(vec, origin=None):  # (T, 3) W -> T
        if origin is not None:
            vec = vec - origin
        x = c * vec[:, 0] + s * vec[:, 1]
        y = -s * vec[:, 0] + c * vec[:, 1]
        return jnp.stack([x, y, vec[:, 2]], axis=-1)

    o = F[:, :3]
    z4, z2 = jnp.zeros((T, 4)), jnp.zeros((T, 2))
    prev = jnp.concatenate([sig[:1], sig[:-1]])
    switch = sig != prev
    Fp = fh[prev + 1]
    d = F[:, :2] - Fp[:, :2]
    cp, sp = jnp.cos(Fp[:, 3]), jnp.sin(Fp[:, 3])
    shift = jnp.stack([cp * d[:, 0] + sp * d[:, 1], -sp * d[:, 0] + cp * d[:, 1]], axis=-1)
    shift = jnp.where(switch[:, None], shift, 0.0)
    dyaw = jnp.where(switch, F[:, 3] - Fp[:, 3], 0.0)

    plan = {
        "com_position": to_T(P[:, 0:3], o),
        "com_velocity": to_T(V[:, 0:3]),
        "com_acceleration": to_T(A[:, 0:3]),
        "right_foot_position": to_T(P[:, 3:6], o),
        "right_foot_velocity": to_T(V[:, 3:6]),
        "left_foot_position": to_T(P[:, 6:9], o),
        "left_foot_velocity": to_T(V[:, 6:9]),
        "torso_tilt": P[:, 9:11],
        "torso_tilt_rate": V[:, 9:11],
        "torso_tilt_acceleration": A[:, 9:11],
        "torso_yaw": P[:, 11] - psiT,
        "foot_tilt_correction": z4,
        "foot_tilt_correction_rate": z4,
        "foot_height_correction": z2,
        "switch": switch,
        "switch_shift": shift,
        "switch_yaw": dyaw,
    }
    tm = _timing(gait, n_max)
    rb = jax.vmap(lambda tt: _foot_blend(tm, tt, 0))(t)
    lb = jax.vmap(lambda tt: _foot_blend(tm, tt, 1))(t)
    extras = {
        "t": t,
        "torso_yaw_rate": V[:, 11],
        "torso_yaw_acceleration": A[:, 11],
        "right_foot_yaw": P[:, 12] - psiT,
        "left_foot_yaw": P[:, 13] - psiT,
        "right_foot_yaw_rate": V[:, 12],
        "left_foot_yaw_rate": V[:, 13],
        "stance": sig,
        "shift_T": jnp.concatenate([shift, jnp.zeros((T, 1))], axis=-1),
        "footholds": fh,
        "right_from": rb.j_from,
        "right_to": rb.j_to,
        "right_u": rb.u,
        "left_from": lb.j_from,
        "left_to": lb.j_to,
        "left_u": lb.u,
    }
    return plan, extras


def make_plan(gait: GaitParams, T: int, dt: float = 0.002) -> dict:
    """Plan of ``T`` samples at ``dt`` [s] (T static), every field in the current frame T.

    Returns a dict of arrays (keys :data:`PLAN_FIELDS`):
        com_position, com_velocity, com_acceleration: (T, 3) [m, m/s, m/s^2]
        right_foot_position, right_foot_velocity, left_foot_position, left_foot_velocity:
            (T, 3) node points E, F [m, m/s]
        torso_tilt, torso_tilt_rate, torso_tilt_acceleration: (T, 2) (beta_V, beta_S)
        torso_yaw: (T,) [rad] planned heading of the upper body relative to I (= T's heading)
        foot_tilt_correction, foot_tilt_correction_rate: (T, 4) zeros (filled by the
            simulator's controller), order (alpha_rV, alpha_lV, alpha_rS, alpha_lS)
        foot_height_correction: (T, 2) zeros (filled by the simulator on uneven ground)
        switch: (T,) bool, True on the first sample expressed in a new T
        switch_shift: (T, 2) [m] planned shift of T's origin (old T axes); zeros elsewhere
        switch_yaw: (T,) [rad] heading change of T; zeros elsewhere
    """
    return make_plan_full(gait, T, dt)[0]


# ----------------------------------------------------------------------------------------------
# Named scenarios
# ----------------------------------------------------------------------------------------------
_WALK = GaitParams(com_bob=0.004, torso_pitch=0.01, torso_roll=0.005)
_PUSH_T = 4.0

SCENARIOS: tuple[str, ...] = (
    "stand",
    "walk",
    "step_in_place",
    "curve",
    "push_x_50",
    "push_x_75",
    "push_x_100",
    "push_y_75",
    "board",
    "mass_0.9",
    "mass_1.1",
    "inertia_0.75",
    "inertia_2",
    "contact_0.8",
    "contact_1.2",
)
"""Named scenarios (thesis chapter 4):

* ``stand``: standing still (both feet down, no sway).
* ``walk``: 1 s standing, then straight walking at 0.5 m/s (0.8 s steps, 20 % DS, 2-step ramp),
  small COM bob (4 mm) and torso tilt (10 mrad pitch, 5 mrad roll) - about 4.5 m in 10 s.
* ``step_in_place``: stepping on the spot (speed 0) after 1 s standing.
* ``curve``: 0.4 m/s with a left turn of 0.15 rad/s (0.12 rad of yaw per switch).
* ``push_x_50|75|100``, ``push_y_75``: walk plus a half-sine push of that peak [N] at the COM
  along x_I / y_I, at t = 4 s for 0.15 s.
* ``board``: walk (8 cm lift) over a 4 cm board lying across the path from x = 1.86 to 3.06 m
  of the initial frame I (three footholds land on it, none on an edge); the simulator's height
  controller raises the feet that land on it (foot_height_correction).
* ``mass_0.9``, ``mass_1.1``, ``inertia_0.75``, ``inertia_2``, ``contact_0.8``,
  ``contact_1.2``: walk with the truth mass / inertias / contact stiffness and damping scaled
  (thesis sec. 4.3); the log's metadata keeps the nominal values.
"""


def scenario(name: str) -> tuple[GaitParams, Disturbance]:
    """(GaitParams, Disturbance) of a named scenario (see :data:`SCENARIOS`).

    Besides the listed names, any push ``push_x|y_<N>`` and parameter error
    ``mass_|inertia_|contact_<scale>`` is understood, and scenarios combine with ``+``
    (``mass_1.1+inertia_2``, ``board+push_y_75``): the gait of the first part that changes
    it, every disturbance that a part sets.
    """
    if "+" in name:
        parts = [scenario(p) for p in name.split("+")]
        gait = next((g for g, _ in parts if g != _WALK), parts[0][0])
        base = Disturbance()
        merged = {k: v for _, d in parts for k, v in d._asdict().items()
                  if v != getattr(base, k)}
        return gait, base._replace(**merged)
    d = Disturbance()
    if name == "stand":
        return GaitParams(speed=0.0, n_steps=0.0, sway=0.0), d
    if name == "walk":
        return _WALK, d
    if name == "step_in_place":
        return _WALK._replace(speed=0.0), d
    if name == "curve":
        return _WALK._replace(speed=0.4, turn_rate=0.15), d
    if name.startswith("push_"):
        _, axis, mag = name.split("_")
        if axis not in ("x", "y"):
            raise ValueError(f"unknown scenario {name!r}")
        f = (float(mag), 0.0, 0.0) if axis == "x" else (0.0, float(mag), 0.0)
        return _WALK, d._replace(push_time=_PUSH_T, push_duration=0.15, push_force=f)
    if name == "board":
        # edges between footholds (no foot straddles them): feet at x = 2.16, 2.56, 2.96 land
        # on the board; higher lift so that the swing foot clears its edges
        return _WALK._replace(lift_height=0.08), d._replace(
            board_height=0.04, board_x0=1.86, board_length=1.2
        )
    for prefix, field in (("mass_", "mass_scale"), ("inertia_", "inertia_scale"),
                          ("contact_", "contact_scale")):  # fmt: skip
        if name.startswith(prefix):
            return _WALK, d._replace(**{field: float(name[len(prefix):])})
    raise ValueError(f"unknown scenario {name!r}; known: {', '.join(SCENARIOS)}")
