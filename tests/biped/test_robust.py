"""jaxest's default estimator (``EstimatorConfig()``, "robust") against independent references:
the thesis's configuration bit for bit where it is asked for, the 3-D simulator's exact
stance-switch transform and rigid-body geometry, finite differences of the whole model, and
the truth of the board log."""

import dataclasses
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxest import io, pipeline
from jaxest.biped import dynamics as dyn
from jaxest.biped import estimator as E
from jaxest.sim import simulate as S
from jaxest.core import model as core_model

HERE = Path(__file__).resolve().parent
DATA = HERE.parents[1] / "data"


def test_thesis_configuration_reproduces_the_previous_default():
    """``EstimatorConfig.thesis()`` is what ``EstimatorConfig()`` was before jaxest's own
    estimator became the default (commit 87658f5): the stored estimate of data/walk.mcap at
    twelve steps, to rounding. (Measured bit-identical on the development machine.)"""
    ref = json.loads((HERE / "thesis_walk_reference.json").read_text())
    cfg = E.EstimatorConfig.thesis()
    assert E.ESTIMATORS["thesis"] == cfg and cfg.n == 12 and cfg.m == 12
    log = io.read_log(DATA / "walk.mcap")
    steps = pipeline.steps_from_log(log, cfg)
    est = pipeline.estimate_steps([steps], [pipeline.params_from_log(log, "SIM", cfg)],
                                  pipeline.noise_for("SIM", cfg), cfg)[0]
    np.testing.assert_allclose(est.mean[ref["steps"]], np.asarray(ref["mean"]), rtol=1e-9,
                               atol=1e-13)


def test_configurations_round_trip_and_old_files_mean_the_thesis():
    for cfg in (E.EstimatorConfig(), E.EstimatorConfig.thesis(),
                E.EstimatorConfig(imu_mode="mask", terrain=False)):
        d = json.loads(json.dumps(E.config_to_dict(cfg)))
        assert E.config_from_dict(d) == cfg
    assert E.config_to_dict(E.EstimatorConfig())["estimator"] == "robust"
    old = {"model": "KON", "meas": "FULL", "external_force": True, "n": 14, "m": 12,
           "imu_mode": "hold", "imu_notch": "auto", "theta": 0.0, "solver": "newton"}
    cfg = E.config_from_dict(old)  # a tuned file written before the robust estimator
    assert cfg.meas == "FULL" and cfg.external_force and not cfg.terrain
    assert cfg.theta.theta == 0.0 and cfg.imu_notch is not None and cfg.n == 14
    with pytest.raises(ValueError, match="terrain"):
        E.EstimatorConfig(model="KMS")
    assert E.EstimatorConfig(model="KMS", terrain=False, sole="node").n == 14
    legacy = {**E.config_to_dict(E.EstimatorConfig()), "sole_centre": True,
              "pads_per_point": 2.0}
    del legacy["sole"]  # a tuned file of the robust estimator before the corners
    assert E.config_from_dict(legacy) == E.EstimatorConfig(sole="centre", pads_per_point=2.0)
    for cfg in (E.EstimatorConfig(), E.EstimatorConfig.thesis()):  # before ThetaConfig.confirm
        d = E.config_to_dict(cfg)
        del d["theta"]["confirm"]
        assert E.config_from_dict(d) == cfg
    assert E.EstimatorConfig.thesis().theta.confirm and not E.EstimatorConfig().theta.confirm


def test_noise_gain_scales_the_process_noise_per_step():
    """The core's ``noise_gain`` hook: Q_k = diag(g) Q diag(g) for additive noise."""
    from jaxest.core import ekf
    from jaxest.core.types import Gaussian, Noise

    A = jnp.array([[1.0, 0.1], [0.0, 1.0]])
    plain = core_model.StateSpaceModel(lambda p, x, u, t, dt: A @ x, lambda p, x, u, t: x[:1])
    gained = dataclasses.replace(plain, noise_gain=lambda p, u, t, dt: jnp.stack([1.0, u]))
    Q = jnp.array([[2.0, 0.5], [0.5, 3.0]])
    b = Gaussian(jnp.array([1.0, 2.0]), jnp.eye(2))
    noise = Noise(Q, jnp.eye(1))
    for g in (0.0, 0.5, 2.0):
        pred, _, _ = ekf.predict(gained, None, noise, b, jnp.asarray(g), 0.0, 0.1)
        G = jnp.diag(jnp.array([1.0, g]))
        np.testing.assert_allclose(pred.cov, A @ A.T + G @ Q @ G, rtol=1e-14)
    pred, _, _ = ekf.predict(plain, None, noise, b, jnp.asarray(1.0), 0.0, 0.1)
    np.testing.assert_allclose(pred.cov, A @ A.T + Q, rtol=1e-14)


def test_stance_switch_height_matches_the_simulators_exact_transform():
    """The new origin's height and vertical velocity (``switch_height``) against the 3-D
    simulator's exact switch: T' moved by a shift in its own xy plane (the plan's), with T
    tilted and rotating. The height is exact; the rate holds the shift's horizontal part
    fixed, which leaves a relative error of the order of the tilt (up to 3e-3 at these
    20 mrad tilts)."""
    rng = np.random.default_rng(0)
    for _ in range(5):
        phi = rng.normal(scale=0.02, size=2)  # (phi_V, phi_S)
        dphi = rng.normal(scale=0.3, size=2)
        shift_T = np.array([rng.uniform(-0.4, 0.4), rng.uniform(-0.3, 0.3), 0.0])
        dpsi = rng.uniform(-0.2, 0.2)
        # simulator state q = (phi_V, phi_S, x, y, z), dq
        xs = jnp.concatenate([jnp.asarray(phi), jnp.zeros(3), jnp.asarray(dphi), jnp.zeros(3)])
        x2, D, dD = S._switch_transform(xs, jnp.asarray(shift_T), jnp.asarray(dpsi))
        x = jnp.zeros(12).at[0].set(phi[0]).at[3].set(dphi[0]).at[6].set(phi[1])
        x = x.at[9].set(dphi[1])
        out = E.stance_switch(x, D[:2], jnp.asarray(dpsi), height=True)
        for iz, iv in ((1, 4), (7, 10)):
            np.testing.assert_allclose(out[iz], D[2], rtol=1e-12, atol=1e-15)
            np.testing.assert_allclose(out[iv], dD[2], rtol=1e-2, atol=1e-9)
        plain = E.stance_switch(x, D[:2], jnp.asarray(dpsi))
        assert plain[1] == 0.0 and plain[4] == 0.0  # the thesis moves neither


@pytest.mark.parametrize("sole", ["centre", "corners"])
def test_sole_heights_match_the_rigid_foot_to_first_order(sole):
    """With ``sole="centre"`` a plane's contact points sit where the rigid 3-D sole's edges
    are: the front view's at the sole's centre along x, tilted by the side view's angle (and
    the other way round); with ``"corners"`` each point is its edge's two corners (heel and
    toe for the front view's, the sole's two sides for the side view's), a row each. To first
    order in the angles (the simulator's rotation, independent of the estimator's planar
    kinematics)."""
    robot = E.default_params().biped.robot
    cfg = E.EstimatorConfig(sole=sole, terrain=False, external_force=False)
    x = jnp.zeros(12).at[0].set(0.004).at[6].set(-0.006)  # phi_V, phi_S
    u = dyn.static_input(r_com=[-0.1, 0.0, 0.9], r_E=[0.0, 0.0, 0.0], r_F=[0.3, 0.25, 0.0])
    bi = E.BipedInput(V=u, S=u, switch_shift=jnp.zeros(2), switch_yaw=jnp.asarray(0.0),
                      imu=None, x_prev=jnp.zeros(12), x_pred=jnp.zeros(12),
                      swing=jnp.zeros(2))
    params = E.default_params("SIM", cfg)
    uV, uS = E._with_states(cfg, bi, x, params.biped)
    from jaxest.biped import kinematics as kin

    gV, _, _ = kin.contact_gaps(x[:6], uV, robot, "V")
    gS, _, _ = kin.contact_gaps(x[6:], uS, robot, "S")
    R = np.asarray(S.incl_rotation(jnp.asarray(0.004), jnp.asarray(-0.006), jnp.asarray(0.0)))

    def height(p):  # a point given in T, in the 3-D rotation
        return float((R @ np.asarray(p, float))[2])

    def want(cx, cyr, cyl):  # front view: edges at x = cx; side view: heel / toe at y = cy
        return ([height([cx, -robot.b2, 0]), height([cx, robot.b1, 0]),
                 height([0.3 + cx, 0.25 - robot.b1, 0]), height([0.3 + cx, 0.25 + robot.b2, 0])],
                [height([-robot.l1, cyr, 0]), height([robot.l2, cyr, 0]),
                 height([0.3 - robot.l1, 0.25 + cyl, 0]), height([0.3 + robot.l2, 0.25 + cyl, 0])])

    if sole == "centre":
        cy = 0.5 * (robot.b1 - robot.b2)
        want_V, want_S = want(0.5 * (robot.l2 - robot.l1), cy, -cy)
    else:  # row 0: heel corners (V), the sides at -b2 (right) and -b1 (left) (S); row 1 the others
        (v0, s0) = want(-robot.l1, -robot.b2, -robot.b1)
        (v1, s1) = want(robot.l2, robot.b1, robot.b2)
        want_V, want_S = [v0, v1], [s0, s1]
        assert gV.shape == gS.shape == (2, 4)
    np.testing.assert_allclose(gV, want_V, atol=2e-6)  # O(phi^2 x 0.4 m) = 1e-5 m * 0.1
    np.testing.assert_allclose(gS, want_S, atol=2e-6)


def test_corners_carry_a_contact_law_each():
    """With ``sole="corners"`` the contact force of a point is the sum of its two corners'
    laws: level and pressed in, twice one law's force (the two corners at one height); with
    the side view tilted so that the heels lift off, the toes' alone; and the settled prior
    is the penetration that carries the weight on the 8 corners."""
    from jaxest.biped import contact as C

    cfg = E.EstimatorConfig(terrain=False, external_force=False)
    params = E.default_params("SIM", cfg)
    pen = float(params.x0[1])
    law = lambda g: float(C.normal_force(jnp.asarray(g), jnp.asarray(0.0), params.biped.contact))  # noqa: E731
    robot = params.biped.robot
    np.testing.assert_allclose(8 * law(pen), robot.m * robot.g, rtol=1e-9)
    u = dyn.static_input(r_com=[0.0, 0.0, 0.9], r_E=[0.0, -0.1, 0.0], r_F=[0.0, 0.1, 0.0])
    bi = E.BipedInput(V=u, S=u, switch_shift=jnp.zeros(2), switch_yaw=jnp.asarray(0.0),
                      imu=None, x_prev=jnp.zeros(12), x_pred=jnp.zeros(12),
                      swing=jnp.zeros(2))
    from jaxest.biped import kinematics as kin

    for phi_S in (0.0, 0.02):
        x = jnp.zeros(12).at[1].set(pen).at[7].set(pen).at[6].set(phi_S)
        uV, uS = E._with_states(cfg, bi, x, params.biped)
        F = np.asarray(dyn.contact_point_forces(x[:6], uV, params.biped, "V"))  # A, B, C, D
        gV, _, _ = kin.contact_gaps(x[:6], uV, robot, "V")
        heel, toe = [law(g) for g in gV[0]], [law(g) for g in gV[1]]
        np.testing.assert_allclose(F[:, 2], np.add(heel, toe), rtol=1e-12)
        if phi_S == 0.0:  # level: both corners at the point's height
            np.testing.assert_allclose(F[:, 2], 2 * law(pen), rtol=1e-12)
        else:  # the toes sink, the heels lift off and carry nothing
            assert max(heel) == 0.0 and min(toe) > 2 * law(pen)


def test_the_whole_models_jacobians_match_finite_differences():
    """Autodiff derivatives of the default estimator's transition (implicit Newton step) and
    measurement (IMU model, terrain and force states, stance-gap rows), the A and Z the
    filter uses, against central differences along random directions, mid-walk."""
    log = io.read_log(DATA / "walk.mcap")
    cfg = E.EstimatorConfig(imu_notch=None)
    steps = pipeline.steps_from_log(log, cfg)
    params = pipeline.params_from_log(log, "SIM", cfg)
    model = E.make_model(cfg)
    k = 1400  # single support, walking
    row = jax.tree_util.tree_map(lambda a: a[k], steps)
    x = jnp.zeros(cfg.n).at[1].set(-1e-3).at[7].set(-1e-3).at[0].set(2e-3).at[3].set(0.01)
    x = x.at[cfg.ground_index].set(2e-4)
    scale = jnp.asarray([1e-3, 1e-4, 1e-3, 1e-2, 1e-3, 1e-3] * 2 + [1.0, 1.0, 1e-4, 1e-4])

    def f(xx):
        return model.transition(params, xx, row.u, row.t - row.dt, row.dt)[0]

    def h(xx):
        return model.observation(params, xx, row.u, row.t)

    rng = np.random.default_rng(0)
    for fun in (f, h):
        jf = jax.jit(fun)
        jvp = jax.jit(lambda xx, v: jax.jvp(fun, (xx,), (v,))[1])
        for _ in range(4):
            v = jnp.asarray(rng.normal(size=cfg.n)) * scale
            eps = 1e-3  # of the scaled direction
            fd = (np.asarray(jf(x + eps * v)) - np.asarray(jf(x - eps * v))) / (2 * eps)
            ad = np.asarray(jvp(x, v))
            np.testing.assert_allclose(ad, fd, rtol=1e-4, atol=1e-4 * np.abs(ad).max())


def test_stance_gaps_count_only_a_hovering_foot():
    cfg = E.EstimatorConfig()
    params = E.default_params("SIM", cfg)
    u = dyn.static_input(r_com=[-0.1, 0.0, 0.9], r_E=[0.0, -0.1, 0.0], r_F=[0.0, 0.1, 0.0])
    bi = E.BipedInput(V=u, S=u, switch_shift=jnp.zeros(2), switch_yaw=jnp.asarray(0.0),
                      imu=None, x_prev=jnp.zeros(cfg.n), x_pred=jnp.zeros(cfg.n),
                      swing=jnp.zeros(2))
    x = jnp.zeros(cfg.n).at[1].set(-1e-3).at[7].set(-1e-3)  # 1 mm into the ground
    assert np.all(np.asarray(E.stance_gaps(cfg, params, x, bi)) < 2e-6)
    lifted = x.at[1].set(0.02).at[7].set(0.02)  # both feet 2 cm in the air
    # the soft minimum of a foot's four equal gaps (two points, two corners each) lies
    # GAP_SCALE ln 4 below them
    np.testing.assert_allclose(E.stance_gaps(cfg, params, lifted, bi),
                               0.02 - E.GAP_SCALE * np.log(4.0), rtol=1e-6)
    # the right foot's ground 3 cm up: its gaps go negative, it counts as in contact
    on_board = x.at[cfg.ground_index].set(0.03)
    g = np.asarray(E.stance_gaps(cfg, params, on_board, bi))
    assert g[0] < 1e-6 and g[2] < 1e-6


def test_terrain_states_walk_only_while_their_foot_swings():
    cfg = E.EstimatorConfig(imu_notch=None)
    log = io.read_log(DATA / "walk.mcap")
    steps = pipeline.steps_from_log(log, cfg)
    params = pipeline.params_from_log(log, "SIM", cfg)
    model = E.make_model(cfg)
    swing = np.asarray(steps.u.swing)
    gi = cfg.ground_index
    k_stance = int(np.flatnonzero((swing[:, 0] == 0) & (swing[:, 1] == 0))[100])
    k_swing = int(np.flatnonzero(swing[:, 0] == 1)[10])
    step = jax.jit(lambda x, row: (model.transition(params, x, row.u, row.t - row.dt,
                                                    row.dt)[0],
                                   model.noise_gain(params, row.u, row.t, row.dt)))
    for k, moves in ((k_stance, False), (k_swing, True)):
        row = jax.tree_util.tree_map(lambda a: a[k], steps)
        x = jnp.zeros(cfg.n).at[gi].set(0.04).at[gi + 1].set(0.04)
        x1, gain = step(x, row)
        if moves:  # relaxes towards the floor, with the random walk on
            assert float(x1[gi]) < 0.04 and float(gain[gi]) == 1.0
        else:
            assert float(x1[gi]) == 0.04 and float(gain[gi]) == 0.0
            assert float(gain[gi + 1]) == 0.0


def test_a_standing_foots_ground_is_pulled_to_the_floor_by_a_pull_that_gives_way():
    """``floor_relax``/``floor_scale``: a standing foot's ground offset g moves by
    -dt/floor_relax * g * exp(-g^2 / (2 floor_scale^2)) per step: 1 mm is pulled back, 4 cm (a
    board) is left alone; a swinging foot only relaxes as before; ``floor_relax=None`` (and a
    file written before the pull) has none."""
    cfg = E.EstimatorConfig(imu_notch=None)
    assert cfg.floor_relax == 1.0 and cfg.floor_scale == 2e-3
    log = io.read_log(DATA / "walk.mcap")
    steps = pipeline.steps_from_log(log, cfg)
    params = pipeline.params_from_log(log, "SIM", cfg)
    swing = np.asarray(steps.u.swing)
    k = int(np.flatnonzero((swing[:, 0] == 0) & (swing[:, 1] == 0))[100])
    row = jax.tree_util.tree_map(lambda a: a[k], steps)
    gi, dt = cfg.ground_index, float(row.dt)
    for c in (cfg, dataclasses.replace(cfg, floor_relax=None)):
        model = E.make_model(c)
        x = jnp.zeros(c.n).at[gi].set(1e-3).at[gi + 1].set(0.04)
        x1 = np.asarray(model.transition(params, x, row.u, row.t - row.dt, row.dt)[0])
        want = 1e-3 * (1.0 - dt * np.exp(-0.125)) if c.floor_relax else 1e-3
        assert x1[gi] == pytest.approx(want, rel=1e-12) and x1[gi + 1] == 0.04
    d = E.config_to_dict(cfg)
    assert E.config_from_dict(d) == cfg
    del d["floor_relax"]  # a tuned file written before the pull
    assert E.config_from_dict(d).floor_relax is None


def test_sensed_stance_follows_the_force_sensor_where_it_is_usable():
    """``steps.sensed_stance``: a foot stands while its normal force exceeds the sensor's
    offset (learnt in the plan's full swing) by max(fraction x weight, 5 sigma); a late and
    an early touchdown are seen when they happen; a sensor of the reversed sign is read
    with it; before the first sample, for a foot without samples, and for a sensor that
    disagrees with the plan (a dead channel), the plan's stance stands."""
    T, W = 600, 600.0
    rng = np.random.default_rng(3)
    feet = np.zeros((T, 2))
    feet[100:300, 0] = 0.01  # right: swings from 100 to 300 (the plan lands it at 300)
    feet[300:500, 1] = 0.01  # left: swings from 300 to 500
    plan = feet < 0.2 * 0.005
    force = 20.0 + 3.0 * rng.standard_normal((T, 2))  # offset 20 N, noise 3 N
    force[:100, 0] += W
    force[330:, 0] += W  # the right foot lands 30 steps late
    force[:300, 1] += W
    force[480:, 1] += W  # the left foot lands 20 steps early
    force[150, 0] = 20.0 + 14.0  # under 5 sigma above the offset: noise, not a contact
    sampled = np.ones((T, 2), bool)
    sampled[:50, 0] = False  # the right sensor starts late
    stance, source = E.sensed_stance(force, sampled, feet, weight=W, fraction=0.015,
                                     swing_height=0.005)
    assert source == ("sensor", "sensor")
    want = np.zeros((T, 2), bool)
    want[:100, 0] = want[330:, 0] = True
    want[:300, 1] = want[480:, 1] = True
    np.testing.assert_array_equal(stance, want)
    # a threshold under 5 sigma is raised to it: 0.015 W = 9 N < 15 N, so 34 N stays noise
    assert not stance[150, 0]
    none = E.sensed_stance(force, np.zeros((T, 2), bool), feet, weight=W, fraction=0.015,
                           swing_height=0.005)
    np.testing.assert_array_equal(none.stance, plan)  # no samples: the plan's stance
    assert none.source == ("plan: no samples",) * 2
    dead = force.copy()
    dead[:, 1] = 0.0  # a dead channel never sees the load: the plan's stance for that foot
    stance, source = E.sensed_stance(dead, sampled, feet, weight=W, fraction=0.015,
                                     swing_height=0.005)
    np.testing.assert_array_equal(stance[:, 1], plan[:, 1])
    np.testing.assert_array_equal(stance[:, 0], want[:, 0])
    assert source[0] == "sensor"
    assert source[1].startswith("plan: the sensor agrees with the plan on")
    # a sensor that reports the force on the ground (the contract's sign reversed) is read so
    flipped = E.sensed_stance(40.0 - force, sampled, feet, weight=W, fraction=0.015,
                              swing_height=0.005)
    np.testing.assert_array_equal(flipped.stance, want)
    assert flipped.source == ("sensor, reversed sign",) * 2


def test_the_gap_rows_are_measured_during_the_sensed_stance():
    """The default estimator measures each foot's stance-gap rows while its force sensor
    carries it (``ft_stance``); ``ft_stance=None``, a log without force sensors and a file
    written before the option (None) keep the plan's stance."""
    log = io.read_log(DATA / "walk.mcap")
    cfg = E.EstimatorConfig()
    gaps = slice(8, 12)
    sensed = pipeline._sensed_stance(log, cfg)
    mask = np.asarray(pipeline.steps_from_log(log, cfg).mask)[:, gaps]
    np.testing.assert_array_equal(mask, np.concatenate([sensed, sensed], -1))
    feet = np.stack([log.right_foot_position[:, 2], log.left_foot_position[:, 2]], -1)
    plan = np.concatenate([feet < 0.2 * cfg.swing_height] * 2, -1)
    assert 0.9 < np.mean(mask == plan) < 1.0  # the sensor moves some touchdowns
    no_ft = log._replace(ft_right_mask=np.zeros_like(log.ft_right_mask),
                         ft_left_mask=np.zeros_like(log.ft_left_mask))
    off = dataclasses.replace(cfg, ft_stance=None)
    for lg, c in ((log, off), (no_ft, cfg)):
        np.testing.assert_array_equal(np.asarray(pipeline.steps_from_log(lg, c).mask)[:, gaps],
                                      plan)
    assert pipeline.stance_text(log, cfg) == "force sensors (right, left)"
    assert pipeline.stance_text(log, off) == "plan (ft_stance off)"
    assert pipeline.stance_text(no_ft, cfg) == "plan (no force sensors)"
    assert pipeline.stance_text(log, E.EstimatorConfig.thesis()) is None  # no gap rows
    dead = log._replace(ft_left_force=np.zeros_like(log.ft_left_force))
    assert pipeline.stance_text(dead, cfg).startswith(
        "right: force sensor; left: plan (the sensor agrees with the plan on")
    d = E.config_to_dict(cfg)
    assert E.config_from_dict(d) == cfg
    del d["ft_stance"]  # a tuned file written before the force-sensed stance
    assert E.config_from_dict(d).ft_stance is None


def test_default_estimator_on_the_board_log():
    """The 4 cm board the plan does not know (data/board.mcap): the default estimator keeps
    the height within millimetres (the thesis's: 41-78 mm on the board, README), the terrain
    states find the board, and the vertical velocity beats reporting zero."""
    log = io.read_log(DATA / "board.mcap")
    cfg = E.EstimatorConfig()
    steps = pipeline.steps_from_log(log, cfg)
    est = pipeline.estimate_steps([steps], [pipeline.params_from_log(log, "SIM", cfg)],
                                  pipeline.noise_for("SIM", cfg), cfg)[0]
    table = pipeline.truth_errors(est, steps, log).table
    for p in "VS":
        assert table[f"z_{p}"]["rmse"] < 5e-3 and table[f"z_{p}"]["peak"] < 15e-3
        assert table[f"dz_{p}"]["rmse"] < 0.6 * table[f"dz_{p}"]["truth_rms"]
    gi = E.EstimatorConfig().ground_index
    assert est.mean[:, gi:gi + 2].max() == pytest.approx(0.04, abs=5e-3)
