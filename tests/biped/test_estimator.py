"""The assembled biped estimator on a synthetic standing log: stance switch, measurement
models, extensions (the thesis's findings on walking logs are in test_findings.py)."""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxest import examples as ex
from jaxest.biped import estimator as E
from jaxest.biped import params as P
from jaxest.core import filter

DT = 0.002


def standing_log(T, seed=0, acc_std=0.05, gyro_std=0.01):
    """A robot standing still in double support, IMU at 200 Hz in the 500 Hz loop.
    Truth: every offset and rate is zero (up to the static contact penetration)."""
    x_mid = (-P.LOLA.l1 + P.LOLA.l2) / 2
    z3 = np.zeros((T, 3))
    plan = {
        "com_position": np.tile([x_mid, 0.0, 0.9], (T, 1)), "com_velocity": z3,
        "com_acceleration": z3, "right_foot_position": np.tile([0, -0.1, 0.0], (T, 1)),
        "right_foot_velocity": z3, "left_foot_position": np.tile([0, 0.1, 0.0], (T, 1)),
        "left_foot_velocity": z3, "torso_tilt": np.zeros((T, 2)),
        "torso_tilt_rate": np.zeros((T, 2)), "torso_tilt_acceleration": np.zeros((T, 2)),
        "torso_yaw": np.zeros(T), "foot_tilt_correction": np.zeros((T, 4)),
        "foot_tilt_correction_rate": np.zeros((T, 4)), "foot_height_correction": np.zeros((T, 2)),
        "switch": np.zeros(T, bool), "switch_shift": np.zeros((T, 2)), "switch_yaw": np.zeros(T),
    }
    rng = np.random.default_rng(seed)
    imu = {
        "orientation": np.tile([0, 0, 0, 1.0], (T, 1)),
        "angular_velocity": gyro_std * rng.normal(size=(T, 3)),
        "linear_acceleration": np.tile([0, 0, 9.81], (T, 1)) + acc_std * rng.normal(size=(T, 3)),
    }
    mask = np.asarray(ex.rate_mask(T))
    t = DT * np.arange(1, T + 1)
    return plan, imu, mask, t, np.full(T, DT)


def run(config, T=2500, source="SIM"):
    plan, imu, mask, t, dt = standing_log(T)
    steps = E.prepare_steps(plan, imu, mask, t, dt, config)
    params = E.default_params(source, config)
    noise = E.noise_preset(source, config)
    init = E.initial_belief(params, steps)
    model = E.make_model(config)
    res = jax.jit(filter)(model, params, noise, init, steps)
    return res, steps, params, model


@pytest.fixture(scope="module")
def full_run():
    return run(E.EstimatorConfig.thesis())


@pytest.fixture(scope="module")
def acc_run():
    return run(E.EstimatorConfig.thesis(meas="ACC"), T=300)


def test_stance_switch_is_eq_3_38_3_39():
    rng = np.random.default_rng(1)
    x = jnp.asarray(rng.normal(size=12)) * 0.1
    shift, yaw = jnp.array([0.3, -0.1]), 0.4
    y = E.stance_switch(x, shift, yaw, tilt=False)
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.array([[c, s], [-s, c]])
    np.testing.assert_allclose([y[8], y[2]], R @ (np.array([x[8], x[2]]) + shift), rtol=1e-14)
    np.testing.assert_allclose([y[11], y[5]], R @ np.array([x[11], x[5]]), rtol=1e-14)
    untouched = [0, 1, 3, 4, 6, 7, 9, 10]
    np.testing.assert_array_equal(np.asarray(y)[untouched], np.asarray(x)[untouched])
    # identity without a switch, bit for bit
    assert np.array_equal(np.asarray(E.stance_switch(x, jnp.zeros(2), 0.0)), np.asarray(x))
    # with tilt: T's z axis keeps its direction in space
    yt = E.stance_switch(x, shift, yaw, tilt=True)
    n_old = np.array([np.tan(x[6]), np.tan(x[0])])
    n_new = np.array([np.tan(yt[6]), np.tan(yt[0])])
    np.testing.assert_allclose(n_new, R @ n_old, rtol=1e-12)


def test_the_switch_is_applied_only_where_the_plan_switches():
    """``_switch`` (a ``cond``) gives :func:`stance_switch`'s result, value and Jacobian,
    on a step with a shift or a yaw, and the estimate itself, bit for bit, on the others."""
    rng = np.random.default_rng(2)
    x = jnp.asarray(rng.normal(size=16)) * 0.1
    cfg = E.EstimatorConfig()

    class U(NamedTuple):
        switch_shift: jnp.ndarray
        switch_yaw: jnp.ndarray

    for shift, yaw in (([0.3, -0.1], 0.4), ([0.0, 0.2], 0.0), ([0.0, 0.0], -0.1)):
        u = U(jnp.asarray(shift), jnp.asarray(yaw))
        ref = lambda v: E.stance_switch(v, u.switch_shift, u.switch_yaw,  # noqa: E731
                                        tilt=cfg.switch_tilt, height=cfg.switch_height,
                                        force_index=cfg.force_index)
        np.testing.assert_array_equal(E._switch(cfg, x, u), ref(x))
        np.testing.assert_array_equal(jax.jacfwd(lambda v: E._switch(cfg, v, u))(x),
                                      jax.jacfwd(ref)(x))
        assert not np.array_equal(np.asarray(ref(x)), np.asarray(x))
    u = U(jnp.zeros(2), jnp.zeros(()))
    np.testing.assert_array_equal(E._switch(cfg, x, u), x)
    np.testing.assert_array_equal(jax.jacfwd(lambda v: E._switch(cfg, v, u))(x), jnp.eye(16))


def test_standing_estimate_stays_at_the_contact_equilibrium(full_run):
    res, steps, params, _ = full_run
    m = np.asarray(res.filtered.mean)
    assert bool(jnp.all(res.aux.converged)) and int(jnp.max(res.aux.iterations)) <= 8
    # static penetration of both feet on the contact law (about 1.41 mm, double support)
    np.testing.assert_allclose(m[-500:, 1], -1.41e-3, atol=3e-4)
    np.testing.assert_allclose(m[-500:, 7], -1.41e-3, atol=3e-4)
    assert np.max(np.abs(m[:, [0, 6]])) < 2e-3  # inclinations stay near 0 rad


def test_a_long_log_is_prepared_in_blocks_with_the_same_rows():
    """A log longer than a block (16,384 steps) is prepared block by block on the host: its
    rows equal those of a short log's (first block) and of the same inputs started later
    (second, padded block), and KON's zero wrenches hold one row of memory; the rows made on
    demand (``prepare_step_rows``, windows within and across blocks) are the same."""
    T, k = 17_000, 16_000
    plan, imu, mask, t, dt = standing_log(T)
    plan["com_position"] = plan["com_position"] + 0.01 * np.sin(t)[:, None]  # not constant
    config = E.EstimatorConfig()
    long = E.prepare_steps(plan, imu, mask, t, dt, config)
    head_plan = {key: v[:2500] for key, v in plan.items()}
    head = E.prepare_steps(head_plan, {key: v[:2500] for key, v in imu.items()}, mask[:2500],
                           t[:2500], dt[:2500], config)
    tail = E.prepare_steps({key: v[k:] for key, v in plan.items()},
                           {key: v[k:] for key, v in imu.items()}, mask[k:], t[k:], dt[k:],
                           config)
    for a, h, tl in zip(*(jax.tree_util.tree_leaves(s) for s in (long, head, tail))):
        assert isinstance(a, np.ndarray) and a.shape[0] == T
        np.testing.assert_array_equal(a[:2500], h)
        np.testing.assert_array_equal(a[k + 10:], tl[10:])
    assert long.u.V.F_K.strides[0] == 0 and long.u.V.r_com.strides[0] != 0
    rows = E.prepare_step_rows(plan, imu, mask, t, dt, config)  # the same, on demand
    assert rows.length == T
    for s, e in ((0, 1024), (16_000, 17_000), (16_999, 17_000)):
        window = jax.tree_util.tree_leaves(rows.rows(s, e))
        for a, w in zip(jax.tree_util.tree_leaves(long), window):
            np.testing.assert_array_equal(a[s:e], w)


def test_z_full_is_the_trapezoidal_integral_from_the_last_estimate():
    cfg = E.EstimatorConfig.thesis()
    plan, imu, mask, t, dt = standing_log(10)
    steps = E.prepare_steps(plan, imu, mask, t, dt, cfg)
    params = E.default_params("SIM", cfg)
    prep = E.make_model(cfg).prepare_update
    row = jax.tree_util.tree_map(lambda a: a[3], steps)
    row = row._replace(u=row.u._replace(imu=row.u.imu._replace(
        acc=jnp.array([0.1, 0.2, 0.3]), acc_prev=jnp.array([0.3, 0.4, 0.5]))))
    x_prev = jnp.arange(12.0) * 0.01
    z = prep(params, x_prev, x_prev, row).z
    u = row.u
    az, ay, ax = E._plane_imu_accelerations(params, u.imu.acc, x_prev, u)
    az0, ay0, ax0 = E._plane_imu_accelerations(params, u.imu.acc_prev, x_prev, u)
    vz = x_prev[4] + DT / 2 * (az + az0)
    np.testing.assert_allclose(z[4], vz, rtol=1e-14)
    np.testing.assert_allclose(z[1], x_prev[1] + DT / 2 * (x_prev[4] + vz), rtol=1e-14)
    vx = x_prev[11] + DT / 2 * (ax + ax0)
    np.testing.assert_allclose(z[11], vx, rtol=1e-14)
    np.testing.assert_allclose(z[0], u.imu.phi[0])


def test_previous_evaluation_point_approximation_runs_close_to_exact(acc_run):
    exact = acc_run[0]
    approx, *_ = run(E.EstimatorConfig.thesis(meas="ACC", acc_evaluation="previous"), T=300)
    d = np.abs(np.asarray(exact.filtered.mean[:300]) - np.asarray(approx.filtered.mean))
    assert d[:, [0, 6]].max() < 1e-3  # inclinations agree to 1 mrad
    assert np.all(np.isfinite(np.asarray(approx.filtered.mean)))


def test_external_force_state_acts_as_a_force_at_the_com():
    """The augmented force state (F_y, F_x) enters the dynamics as a force at the COM in I
    (40 N along +y_I accelerates the front view's horizontal offset by F/m) and follows a
    random walk."""
    cfg = E.EstimatorConfig.thesis(external_force=True)
    assert cfg.n == 14
    model = E.make_model(cfg)
    params = E.default_params("SIM", cfg)
    x = jnp.zeros(14).at[12].set(40.0)
    plan, imu, mask, t, dt = standing_log(5)
    steps = E.prepare_steps(plan, imu, mask, t, dt, cfg)
    row = jax.tree_util.tree_map(lambda a: a[0], steps)
    step = jax.jit(model.transition)
    x1, _ = step(params, x, row.u, 0.0, DT)
    x0, _ = step(params, x.at[12].set(0.0), row.u, 0.0, DT)
    # the force accelerates the front view horizontally by F/m (within the step)
    np.testing.assert_allclose((x1[5] - x0[5]) / DT, 40.0 / P.LOLA.m, rtol=0.05)
    np.testing.assert_allclose(x1[12], 40.0)  # random walk keeps the force


def test_reset_extension_triggers_on_a_floating_estimate():
    cfg = E.EstimatorConfig.thesis(reset=True, reset_tolerance=0.05)
    model = E.make_model(cfg)
    params = E.default_params("SIM", cfg)
    plan, imu, mask, t, dt = standing_log(20)
    steps = E.prepare_steps(plan, imu, mask, t, dt, cfg)
    init = E.initial_belief(params, steps)
    floating = init._replace(mean=init.mean.at[1].set(0.3).at[7].set(0.3))  # 30 cm up
    res = jax.jit(filter)(model, params, E.noise_preset("SIM", cfg), floating, steps)
    assert bool(res.reset[0]) and not bool(jnp.any(res.reset[1:]))
    assert abs(float(res.filtered.mean[-1, 1])) < 0.01
