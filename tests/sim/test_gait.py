"""Tests of the walking pattern generator jaxest.sim.gait (plan fields of LOG_FORMAT.md)."""

import jaxest  # noqa: F401  (float64 before anything else)

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxest.sim import gait as G

DT = 0.002
T = 2500  # 5 s: 1 s standing + 5 steps

_plan_jit = jax.jit(G.make_plan_full, static_argnums=(1, 2))


@pytest.fixture(scope="module")
def walk():
    g, _ = G.scenario("walk")
    plan, ex = _plan_jit(g, T, DT)
    return g, {k: np.asarray(v) for k, v in plan.items()}, ex


@pytest.fixture(scope="module")
def curve():
    g, _ = G.scenario("curve")
    plan, ex = _plan_jit(g, T, DT)
    return g, {k: np.asarray(v) for k, v in plan.items()}, ex


SHAPES = {
    "com_position": (3,), "com_velocity": (3,), "com_acceleration": (3,),
    "right_foot_position": (3,), "right_foot_velocity": (3,),
    "left_foot_position": (3,), "left_foot_velocity": (3,),
    "torso_tilt": (2,), "torso_tilt_rate": (2,), "torso_tilt_acceleration": (2,),
    "torso_yaw": (), "foot_tilt_correction": (4,), "foot_tilt_correction_rate": (4,),
    "foot_height_correction": (2,), "switch": (), "switch_shift": (2,), "switch_yaw": (),
}  # fmt: skip


def _rz2(psi):
    c, s = np.cos(psi), np.sin(psi)
    return np.array([[c, -s], [s, c]])


def test_plan_fields_and_shapes(walk):
    _, plan, _ = walk
    assert set(plan) == set(G.PLAN_FIELDS) == set(SHAPES)
    for k, shp in SHAPES.items():
        assert plan[k].shape == (T,) + shp, k
        assert np.all(np.isfinite(plan[k])), k
    assert plan["switch"].dtype == bool
    np.testing.assert_array_equal(plan["foot_tilt_correction"], 0.0)
    np.testing.assert_array_equal(plan["foot_height_correction"], 0.0)
    # COM about 0.9 m above the soles, between the feet at t = 0, at rest there
    assert abs(plan["com_position"][0, 2] - 0.9) < 1e-9
    assert np.abs(plan["com_velocity"][0]).max() < 0.01
    # the stance foot is T's origin during single support
    ru, lu = np.asarray(walk[2]["right_u"]), np.asarray(walk[2]["left_u"])
    left_swing = (lu > 0) & (lu < 1)
    right_swing = (ru > 0) & (ru < 1)
    assert left_swing.any() and right_swing.any()
    np.testing.assert_allclose(plan["right_foot_position"][left_swing], 0.0, atol=1e-12)
    np.testing.assert_allclose(plan["left_foot_position"][right_swing], 0.0, atol=1e-12)


def test_switch_count_matches_steps(walk):
    g, plan, _ = walk
    t_end = (T - 1) * DT
    # switch of step k at mid-DS: stand + (k + 1 - ds/2) Ts
    k = np.arange(100)
    t_sw = g.stand_time + (k + 1 - g.double_support / 2) * g.step_duration
    expected = int(np.sum(t_sw <= t_end + 1e-9))
    assert expected == 5
    assert int(plan["switch"].sum()) == expected
    idx = np.nonzero(plan["switch"])[0]
    np.testing.assert_allclose(idx * DT, t_sw[:expected], atol=DT)
    # zeros off the switch steps; steady-state shift = one step length and the step width
    off = ~plan["switch"]
    assert np.all(plan["switch_shift"][off] == 0) and np.all(plan["switch_yaw"] == 0)
    np.testing.assert_allclose(np.abs(plan["switch_shift"][idx[-1]]), [0.4, 0.25], atol=1e-3)


def _check_continuity(plan, names_pos_vel, extra_tol=0.0):
    sw = plan["switch"]
    idx = np.nonzero(sw)[0]
    for pos, vel in names_pos_vel:
        P, V = plan[pos], plan[vel]
        # continuous away from switches: |P_i - P_{i-1}| <= max|V| dt
        step = np.linalg.norm(P[1:] - P[:-1], axis=-1)
        vmax = np.linalg.norm(V, axis=-1).max()
        assert step[~sw[1:]].max() <= vmax * DT * 1.05 + 1e-12, pos
        # at a switch the jump is exactly the frame change: P'' = Rz(-dpsi)(P' - shift)
        for i in idx:
            dpsi = plan["switch_yaw"][i]
            R = _rz2(-dpsi)
            prev = P[i - 1] + V[i - 1] * DT  # extrapolated to t_i in the old T
            pred_xy = R @ (prev[:2] - plan["switch_shift"][i])
            np.testing.assert_allclose(P[i, :2], pred_xy, atol=2e-5 + extra_tol, err_msg=pos)
            np.testing.assert_allclose(P[i, 2], prev[2], atol=2e-5, err_msg=pos)
            np.testing.assert_allclose(V[i, :2], R @ V[i - 1, :2], atol=5e-3, err_msg=vel)


POS_VEL = [
    ("com_position", "com_velocity"),
    ("right_foot_position", "right_foot_velocity"),
    ("left_foot_position", "left_foot_velocity"),
]


def test_continuity_and_switch_jumps_walk(walk):
    _check_continuity(walk[1], POS_VEL)


def test_continuity_and_switch_jumps_curve(curve):
    g, plan, _ = curve
    idx = np.nonzero(plan["switch"])[0]
    assert len(idx) == 5
    assert np.all(plan["switch_yaw"][idx[2:]] > 0.05)  # left turn, yaw at every switch
    _check_continuity(plan, POS_VEL)
    # torso yaw relative to I: jumps by -dpsi at a switch, continuous elsewhere
    y = plan["torso_yaw"]
    dy = np.diff(y)
    assert np.abs(dy[~plan["switch"][1:]]).max() < 0.2 * DT * 1.5
    np.testing.assert_allclose(dy[idx - 1], -plan["switch_yaw"][idx], atol=1e-3)


@pytest.mark.parametrize("which", ["walk", "curve"])
def test_velocities_match_finite_differences(which, walk, curve):
    _, plan, _ = walk if which == "walk" else curve
    sw = plan["switch"]
    ok = ~(sw[2:] | sw[1:-1])  # central differences not spanning a switch
    pairs = POS_VEL + [("torso_tilt", "torso_tilt_rate"), ("com_velocity", "com_acceleration"),
                       ("torso_tilt_rate", "torso_tilt_acceleration")]  # fmt: skip
    for pos, vel in pairs:
        P, V = plan[pos], plan[vel]
        fd = (P[2:] - P[:-2]) / (2 * DT)
        err = np.abs(fd - V[1:-1])[ok].max()
        scale = max(np.abs(V).max(), 1.0)
        # positions are C2 (O(dt^2) differences); the COM acceleration has kinks at the ZMP
        # knots (jerk jumps), where central differences of the rate err by ~|jump| dt / 4
        tol = 2e-4 if pos.endswith("position") or pos == "torso_tilt" else 2e-2
        assert err < tol * scale, (pos, err)


def test_swing_foot_lifts_and_lands(walk):
    g, plan, ex = walk
    lu = np.asarray(ex["left_u"])
    z = plan["left_foot_position"][:, 2]
    assert abs(z.max() - g.lift_height) < 1e-3
    assert np.all(z >= -1e-12)
    # foot on the ground whenever it is not swinging
    np.testing.assert_allclose(z[(lu == 0) | (lu == 1)], 0.0, atol=1e-12)


def test_stand_and_step_in_place():
    g, _ = G.scenario("stand")
    plan = {k: np.asarray(v) for k, v in _plan_jit(g, T, DT)[0].items()}
    assert not plan["switch"].any()
    np.testing.assert_allclose(
        plan["com_position"], np.broadcast_to(plan["com_position"][:1], (T, 3)), atol=1e-12
    )
    np.testing.assert_allclose(plan["com_velocity"], 0.0, atol=1e-12)
    g, _ = G.scenario("step_in_place")
    plan = {k: np.asarray(v) for k, v in _plan_jit(g, T, DT)[0].items()}
    idx = np.nonzero(plan["switch"])[0]
    assert len(idx) == 5
    # stepping on the spot: T alternates between the feet, shift = (0, +-width)
    np.testing.assert_allclose(np.abs(plan["switch_shift"][idx]), [[0.0, 0.25]] * 5, atol=1e-9)
    _check_continuity(plan, POS_VEL)


def test_vmap_over_gait_parameters_matches_single_calls():
    g, _ = G.scenario("walk")
    speeds = jnp.array([0.3, 0.5])
    batch = jax.tree_util.tree_map(lambda v: jnp.broadcast_to(jnp.asarray(v, float), (2,)), g)
    batch = batch._replace(speed=speeds)
    Tb = 1000
    out = jax.jit(jax.vmap(lambda gg: G.make_plan(gg, Tb, DT)))(batch)
    single_fn = jax.jit(lambda gg: G.make_plan(gg, Tb, DT))
    for i, v in enumerate([0.3, 0.5]):
        single = single_fn(g._replace(speed=v))
        for k in G.PLAN_FIELDS:
            np.testing.assert_allclose(out[k][i], single[k], atol=1e-12, err_msg=k)


def test_scenarios_resolve():
    for name in G.SCENARIOS:
        g, d = G.scenario(name)
        assert isinstance(g, G.GaitParams) and isinstance(d, G.Disturbance)
    assert G.scenario("push_x_75")[1].push_force == (75.0, 0.0, 0.0)
    assert G.scenario("mass_0.9")[1].mass_scale == 0.9
    assert G.scenario("inertia_2")[1].inertia_scale == 2.0
    with pytest.raises(ValueError):
        G.scenario("nope")
