"""3-D single-rigid-body simulator of a LOLA-like biped: synthetic logs with ground truth.

Independent of the estimator's planar models (:mod:`jaxest.biped.dynamics`): one 3-D body with
both planes coupled, eight sole-corner contacts with 2-D friction, a foot-tilt controller,
pushes, a board on the floor and truth-parameter errors. Only the contact *law* of the thesis
(:func:`jaxest.biped.contact.normal_force`, :func:`~jaxest.biped.contact.friction_coefficient`)
and the implicit integrator (:func:`jaxest.core.theta.theta_step`) are shared.

The simulator in three modules: :mod:`jaxest.sim.body`, the body's model (kinematics,
contact, equations of motion, the stance switch's exact transformation);
:mod:`jaxest.sim.sensors`, the IMU and the force sensors; and this one, the plan, the
foot controller and the integration that make a :class:`SimLog` (:func:`simulate`,
:func:`simulate_scenario`). It re-exports the names of the other two and the gait
generator's scenarios (:mod:`jaxest.sim.gait`).

Integration: implicit Euler (``theta_step``, theta = 1, Newton with 3 backtracking halvings,
tol 1e-9 on the update) with ``substeps`` sub-steps per plan step (default 4, 0.5 ms); the
iteration matrix uses a forward-difference state Jacobian
(:func:`~jaxest.sim.body.state_derivative`).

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

Stance switch (plan sample with ``switch``): the true state is transformed exactly
(:mod:`jaxest.sim.body`); the logged switch_shift is the exact shift of T's origin in I.
"""

from __future__ import annotations

from functools import partial
from typing import Any, Callable, NamedTuple

import jaxest  # noqa: F401  (enables jax_enable_x64 before any array is created)
import jax
import jax.numpy as jnp

from jaxest import cache
from jaxest.biped.params import CONTACT, LOLA, BipedParams, RobotParams
from jaxest.core.theta import ThetaConfig, theta_step
from jaxest.sim.body import (  # noqa: F401  (re-exported)
    FD_STEP,
    FRICTION_EPS,
    THETA_Z,
    Array,
    StepInput,
    TruthParams,
    _board_height_world,
    _corner_offsets,
    _switch_transform,
    ground_height,
    incl_rotation,
    push_force,
    state_derivative,
    static_sink,
)
from jaxest.sim.gait import (  # noqa: F401  (re-exported)
    PLAN_FIELDS,
    SCENARIOS,
    Disturbance,
    GaitParams,
    make_plan_full,
    scenario,
    smooth5,
)
from jaxest.sim.sensors import (  # noqa: F401  (re-exported)
    SensorParams,
    noise_free_sensors,
    observe_substeps,
    sensor_samples,
)


class TiltController(NamedTuple):
    """Foot-tilt controller gains (per plane, both feet alike).

    kp [-], kd [s], tau [s] (first-order lag), rate_limit [rad/s], max_tilt [rad].
    """

    kp: Array = 0.2
    kd: Array = 0.01
    tau: Array = 0.01
    rate_limit: Array = 0.5
    max_tilt: Array = 0.1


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
    obs = observe_substeps(tp, Xs, U, tsub)  # leaves (T, S, ...)

    # ---------------- truth at the plan rate ----------------
    X0 = Xs[:, 0]
    x_V = jnp.stack([X0[:, 0], X0[:, 4], X0[:, 3], X0[:, 5], X0[:, 9], X0[:, 8]], -1)
    x_S = jnp.stack([X0[:, 1], X0[:, 4], X0[:, 2], X0[:, 6], X0[:, 9], X0[:, 7]], -1)
    truth = {"x_V": x_V, "x_S": x_S, "com_position": obs["r_C"][:, 0],
             "com_velocity": obs["v_C"][:, 0], "external_force": obs["F_ext"][:, 0]}  # fmt: skip

    # ---------------- the sensors ----------------
    sensed = sensor_samples(key, sensors, obs, yaw_I, T=T, dt=dt, substeps=substeps,
                            imu_rate=imu_rate, ft_rate=ft_rate)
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
        "imu_yaw_offset": sensed.imu_yaw_offset,
    }
    robot_meta = {k_: jnp.asarray(v, f64) for k_, v in nominal_robot().items()}
    return SimLog(
        t_plan=t_plan,
        plan=plan_out,
        t_imu=sensed.t_imu,
        imu=sensed.imu,
        t_ft=sensed.t_ft,
        ft_right=sensed.ft_right,
        ft_left=sensed.ft_left,
        truth=truth,
        robot=robot_meta,
        info=info,
    )


def scenario_program(
    name: str, seed: int = 0, duration: float = 10.0, *, sensors: SensorParams | None = None,
    dt: float = 0.002, substeps: int = 4,
) -> tuple[Callable[..., Any], tuple, str]:
    """What :func:`simulate_scenario` runs, as ``(fn, args, key)``: ``fn(*args)`` is the
    run's :class:`SimLog` fields, and ``key`` names the static choices of its stored
    program (:func:`jaxest.cache.stored_program`). The scenario and seed are data, so one
    program serves every scenario of the same duration."""
    gait, dist = scenario(name)
    T = int(round(duration / dt))
    sensors = SensorParams() if sensors is None else sensors
    args = (jax.random.PRNGKey(seed), gait, dist, sensors)
    return (partial(simulate, T=T, dt=dt, substeps=substeps), args,
            f"simulate T={T} dt={dt} substeps={substeps}")


def simulate_scenario(
    name: str, seed: int = 0, duration: float = 10.0, *, sensors: SensorParams | None = None,
    dt: float = 0.002, substeps: int = 4, traced: Callable[[], None] | None = None,
) -> SimLog:
    """Simulate a named scenario (:data:`SCENARIOS`) for ``duration`` [s] (non-vmapped).

    ``traced``: called once the simulator's program is traced and lowered (where the
    compilation cache is on, else before it runs), while XLA has still to compile it: e.g. to
    start other Python work in a thread that then does not contend with the tracing for the
    interpreter (XLA's compilation releases it)."""
    run, args, key = scenario_program(name, seed, duration, sensors=sensors, dt=dt,
                                      substeps=substeps)
    # the stored program where the command line turned it on: no tracing in a later process
    stored = cache.stored_program(run, args, key=key)
    if traced is not None:
        traced()
    return SimLog(*stored(*args)) if stored else run(*args)
