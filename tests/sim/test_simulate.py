"""Tests of the 3-D simulator jaxest.sim.simulate (truth, sensors, switches, batching).

Compile budget: three compilations (T = 5000 with 4 sub-steps; T = 400 with 16 sub-steps,
plain and vmapped); every log is shared through module fixtures. The straight walk starts
after 0.2 s of standing so that its first 0.8 s (lift-off, swing, touch-down) also serve as the
coarse run of the convergence test.
"""

import jaxest  # noqa: F401  (float64 before anything else)

import importlib.util
from pathlib import Path

import jax
import numpy as np
import pytest

from jaxest import io
from jaxest.biped import imu as IMU
from jaxest.sim import simulate as S
from jaxest.biped.params import LOLA

DATA = Path(__file__).resolve().parents[2] / "data"
DT = 0.002
T_LONG = 5000  # 10 s
T_SHORT = 400  # 0.8 s
MG = float(LOLA.m * LOLA.g)


def _np(log):
    return jax.tree_util.tree_map(np.asarray, log)


def _walk_gait():
    g, _ = S.scenario("walk")
    return g._replace(stand_time=0.2)  # lift-off at 0.2 s, touch-down at 0.76 s


@pytest.fixture(scope="module")
def walk_log():
    g, d = _walk_gait(), S.Disturbance()
    return _np(S.simulate(jax.random.PRNGKey(0), g, d, S.noise_free_sensors(), T_LONG))


@pytest.fixture(scope="module")
def curve_log():
    g, d = S.scenario("curve")
    return _np(S.simulate(jax.random.PRNGKey(1), g, d, S.SensorParams(), T_LONG))


@pytest.fixture(scope="module")
def stand_log():
    g, d = S.scenario("stand")
    return _np(S.simulate(jax.random.PRNGKey(2), g, d, S.noise_free_sensors(), T_LONG))


KEYS = jax.random.split(jax.random.PRNGKey(5), 2)


def _fine(key, dist=S.Disturbance(), sensors=S.SensorParams()):
    return S.simulate(key, _walk_gait(), dist, sensors, T_SHORT, substeps=16)


@pytest.fixture(scope="module")
def fine_log():
    return _np(_fine(KEYS[0]))


def _rz(psi):
    c, s = np.cos(psi), np.sin(psi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


# ----------------------------------------------------------------------------------------------
def test_standing_robot_stays_at_rest(stand_log):
    log = stand_log
    xV, xS = log.truth["x_V"], log.truth["x_S"]
    assert not log.plan["switch"].any()
    assert np.abs(xV[:, [0, 3, 4, 5]]).max() < 1e-9 and np.abs(xS[:, [0, 3, 4, 5]]).max() < 1e-9
    np.testing.assert_allclose(xV[:, 1], xV[0, 1], atol=1e-12)
    assert -2e-3 < xV[0, 1] < -5e-4  # static sink of the 8 sole corners, ~1 mm
    np.testing.assert_allclose(log.info["contact_normal"].sum(axis=1), MG, rtol=1e-9)
    fz = log.ft_right["force"][:, 2] + log.ft_left["force"][:, 2]
    np.testing.assert_allclose(fz, MG, rtol=1e-9)
    np.testing.assert_allclose(log.ft_right["force"][:, 2], MG / 2, rtol=1e-6)
    np.testing.assert_allclose(log.truth["com_velocity"], 0.0, atol=1e-9)


def test_walking_stays_upright_for_10s(walk_log):
    log = walk_log
    xV, xS = log.truth["x_V"], log.truth["x_S"]
    phi_max = max(np.abs(xV[:, 0]).max(), np.abs(xS[:, 0]).max())
    print(f"walk 10 s: max |phi| = {phi_max:.4f} rad")
    assert phi_max < 0.1
    assert np.abs(xV[:, 1]).max() < 0.01  # T's origin stays at the ground (sink ~1-2 mm)
    assert log.info["converged"].all()
    g = _walk_gait()
    n_sw = np.sum(g.stand_time + (np.arange(50) + 1 - g.double_support / 2) * g.step_duration
                  <= (T_LONG - 1) * DT)  # fmt: skip
    assert log.plan["switch"].sum() == n_sw == 12
    com = log.truth["com_position"]
    assert 3.5 < com[-1, 0] < 5.0  # ~0.5 m/s after the ramp
    assert abs(com[:, 2].mean() - 0.9) < 0.01
    # the foot-tilt controller is active and logged with its rate (held over the step)
    a, da = log.plan["foot_tilt_correction"], log.plan["foot_tilt_correction_rate"]
    assert np.abs(a).max() > 1e-4
    np.testing.assert_allclose(a[1:], a[:-1] + DT * da[:-1], atol=1e-12)
    np.testing.assert_array_equal(a[:, 0], a[:, 1])  # same correction for both feet


def _check_switch_consistency(log):
    sw = log.plan["switch"]
    idx = np.nonzero(sw)[0]
    assert len(idx) >= 5
    com, vcom, acom = (log.truth["com_position"], log.truth["com_velocity"],
                       log.info["com_acceleration"])
    xV, xS = log.truth["x_V"], log.truth["x_S"]
    rT = np.stack([xS[:, 2], xV[:, 2], xV[:, 1]], -1)
    vT = np.stack([xS[:, 5], xV[:, 5], xV[:, 4]], -1)
    for i in idx:
        R = _rz(-log.plan["switch_yaw"][i])
        # the COM is one physical point: continuous in I after undoing the frame change
        prev = com[i - 1] + vcom[i - 1] * DT + 0.5 * acom[i - 1] * DT**2
        np.testing.assert_allclose(com[i], R @ prev, atol=2e-5)
        np.testing.assert_allclose(vcom[i], R @ (vcom[i - 1] + acom[i - 1] * DT), atol=5e-3)
        # T's origin moves by the logged shift (in I before the switch) + the tiny dz
        shift = np.array([*log.plan["switch_shift"][i], log.info["switch_dz"][i]])
        np.testing.assert_allclose(rT[i], R @ (rT[i - 1] + vT[i - 1] * DT + shift), atol=2e-5)
        assert abs(log.info["switch_dz"][i]) < 5e-3
    # away from switches the truth is continuous
    step = np.abs(np.diff(com, axis=0)).max(axis=1)
    assert step[~sw[1:]].max() < 2.0 * DT


def test_truth_consistent_across_switches_straight(walk_log):
    _check_switch_consistency(walk_log)


def test_truth_consistent_across_switches_curve(curve_log):
    log = curve_log
    assert np.abs(log.plan["switch_yaw"]).max() > 0.05
    _check_switch_consistency(log)
    # the heading of I accumulates the switch yaws
    np.testing.assert_allclose(log.info["yaw_I"], np.cumsum(log.plan["switch_yaw"]), atol=1e-12)


def test_imu_synthesis_inverts_through_reader(walk_log):
    log = walk_log
    # IMU samples on plan steps (every second one at 200 Hz vs 500 Hz)
    j = np.arange(0, len(log.t_imu), 2)
    i = np.round(log.t_imu[j] / DT).astype(int)
    sample = IMU.ImuSample(*(log.imu[k][j] for k in ("orientation", "angular_velocity",
                                                      "linear_acceleration")))  # fmt: skip
    plan = {k: v[i] for k, v in log.plan.items()}
    # the quaternion's own yaw is arbitrary (random offset + drift): discard it
    off = IMU.quat_yaw(sample.orientation) - plan["torso_yaw"]
    assert np.abs(np.angle(np.exp(1j * (off - off[0])))).max() > 1e-3 or abs(off[0]) > 0.1
    inert = IMU.imu_in_inertial_frame(sample, plan["torso_yaw"])
    xV, xS = log.truth["x_V"][i], log.truth["x_S"][i]
    beta, dbeta = plan["torso_tilt"], plan["torso_tilt_rate"]
    np.testing.assert_allclose(inert.phi_mx, xV[:, 0] + beta[:, 0], atol=1e-9)
    np.testing.assert_allclose(inert.phi_py, xS[:, 0] + beta[:, 1], atol=1e-9)
    np.testing.assert_allclose(inert.dphi_mx, xV[:, 3] + dbeta[:, 0], atol=1e-8)
    np.testing.assert_allclose(inert.dphi_py, xS[:, 3] + dbeta[:, 1], atol=1e-8)
    np.testing.assert_allclose(inert.acceleration, log.info["com_acceleration"][i], atol=1e-8)
    # and independently: finite differences of the true COM velocity (away from switches)
    vc = log.truth["com_velocity"]
    sw = log.plan["switch"]
    ok = (i > 0) & (i < len(vc) - 1)
    ok &= ~(sw[np.minimum(i + 1, len(sw) - 1)] | sw[i])
    fd = (vc[i[ok] + 1] - vc[i[ok] - 1]) / (2 * DT)
    err = np.abs(fd - inert.acceleration[ok])
    # (loose: the stiff contacts ring at ~10-100 Hz, which 2 ms differences do not resolve)
    assert np.median(err) < 0.02 and np.percentile(err, 99) < 0.5
    # the full appendix-E pipeline gives the plane inclinations of the truth
    meas = IMU.imu_measurements(sample, IMU.ImuPlan.from_plan(plan), xV, xS)
    np.testing.assert_allclose(meas.phi_V, xV[:, 0], atol=1e-9)
    np.testing.assert_allclose(meas.phi_S, xS[:, 0], atol=1e-9)


def test_noisy_imu_and_ft(curve_log):
    log = curve_log
    j = np.arange(0, len(log.t_imu), 2)
    i = np.round(log.t_imu[j] / DT).astype(int)
    sample = IMU.ImuSample(*(log.imu[k][j] for k in ("orientation", "angular_velocity",
                                                      "linear_acceleration")))  # fmt: skip
    inert = IMU.imu_in_inertial_frame(sample, log.plan["torso_yaw"][i])
    err = inert.phi_mx - (log.truth["x_V"][i, 0] + log.plan["torso_tilt"][i, 0])
    assert 1e-4 < np.std(err) < 2e-3  # orientation noise 5e-4 rad
    assert len(log.t_imu) == 2000 and len(log.t_ft) == 10000
    # specific force averages to ~g vertically; FT forces carry the weight on average
    assert abs(np.mean(log.imu["linear_acceleration"][:, 2]) - 9.81) < 0.2
    fz = log.ft_right["force"][:, 2] + log.ft_left["force"][:, 2]
    assert abs(fz.mean() - MG) < 0.02 * MG


def test_push_in_external_force_and_phi(fine_log):
    push = S.Disturbance(push_time=0.3, push_duration=0.15, push_force=(0.0, 75.0, 0.0))
    log, base = _np(_fine(KEYS[0], push)), fine_log
    t = log.t_plan
    F = log.truth["external_force"]
    on = (t >= 0.3) & (t <= 0.45)
    np.testing.assert_array_equal(F[~on], 0.0)
    np.testing.assert_allclose(F[on, 1], 75.0 * np.sin(np.pi * (t[on] - 0.3) / 0.15), atol=1e-9)
    assert np.abs(F[:, [0, 2]]).max() == 0.0
    np.testing.assert_array_equal(base.truth["external_force"], 0.0)
    # identical before the push, perturbed (mainly in the front view) after it
    dV = np.abs(log.truth["x_V"][:, 0] - base.truth["x_V"][:, 0])
    dS = np.abs(log.truth["x_S"][:, 0] - base.truth["x_S"][:, 0])
    assert dV[t < 0.3].max() == 0.0
    print(f"push 75 N in y: max phi_V deviation {dV.max():.2e} rad, phi_S {dS.max():.2e} rad")
    assert dV.max() > 5e-4 and dV.max() > 2.0 * dS.max()
    # momentum balance: the feet take the push (FT forces in T ~ I for small tilts)
    i = np.argmin(np.abs(t - 0.375))
    m_a = float(LOLA.m) * log.info["com_acceleration"][i]
    j = np.argmin(np.abs(log.t_ft - t[i]))
    f_feet = log.ft_right["force"][j] + log.ft_left["force"][j]
    np.testing.assert_allclose(f_feet[1] + F[i, 1], m_a[1], atol=0.03 * 75 + 3 * 2.0 * 1.5)


def test_integration_converges(walk_log, fine_log):
    coarse = jax.tree_util.tree_map(lambda v: v, walk_log)
    fine = fine_log
    n = T_SHORT

    def err(k, c):
        return np.abs(coarse.truth[k][:n, c] - fine.truth[k][:, c]).max()

    e_phi = max(err("x_V", 0), err("x_S", 0))
    e_dphi = max(err("x_V", 3), err("x_S", 3))
    e_z = err("x_V", 1)
    e_com = np.abs(coarse.truth["com_position"][:n] - fine.truth["com_position"]).max()
    it4 = coarse.info["newton_iterations"][:n].mean()
    it16 = fine.info["newton_iterations"].mean()
    print(f"4 vs 16 sub-steps over {n * DT} s: |dphi| {e_phi:.2e} rad, |d dphi| {e_dphi:.2e} "
          f"rad/s, |dz| {e_z:.2e} m, |d com| {e_com:.2e} m; Newton iterations per sub-step "
          f"{it4:.2f} (4), {it16:.2f} (16)")
    phi_scale = np.abs(fine.truth["x_V"][:, 0]).max()
    assert phi_scale > 1e-4  # something happens (lift-off, swing, touch-down)
    assert e_phi < 0.2 * phi_scale and e_phi < 5e-4
    assert e_z < 5e-5 and e_com < 1e-4
    assert fine.info["converged"].all()


def test_vmap_over_seeds_equals_loop_and_metadata_nominal(fine_log):
    d = S.Disturbance(mass_scale=1.1)
    batched = _np(jax.vmap(lambda k: _fine(k, d))(KEYS))
    for b in range(len(KEYS)):
        single = _np(_fine(KEYS[b], d))
        jax.tree_util.tree_map(
            lambda x, y: np.testing.assert_allclose(x[b], y, rtol=1e-12, atol=1e-12),
            batched, single,
        )
    # noise differs between seeds, the truth does not
    gyro = batched.imu["angular_velocity"]
    assert np.abs(gyro[0] - gyro[1]).max() > 1e-3
    np.testing.assert_array_equal(batched.truth["x_V"][0], batched.truth["x_V"][1])
    # the true robot is 10 % heavier; the metadata keeps the nominal table F.1 values
    assert float(single.robot["mass"]) == float(LOLA.m)
    np.testing.assert_allclose(single.info["contact_normal"][0].sum(), 1.1 * MG, rtol=1e-6)
    assert np.abs(single.truth["x_V"][:, 1] - fine_log.truth["x_V"][:, 1]).max() > 1e-5
    assert single.plan["com_position"].shape == (T_SHORT, 3)
    assert single.imu["orientation"].shape == (160, 4)
    assert single.ft_left["torque"].shape == (800, 3)


# ----------------------------------------------------------------------------------------------
# The sample logs of data/ (read from the committed files; no simulation here)
# ----------------------------------------------------------------------------------------------
def _samples():
    spec = importlib.util.spec_from_file_location("make_samples", DATA / "make_samples.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.SAMPLES


@pytest.mark.parametrize("name, scenario, seed, duration", _samples(), ids=lambda v: str(v))
def test_sample_log_is_what_make_samples_lists(name, scenario, seed, duration):
    log = io.read_log(DATA / name, require_truth=True)
    assert (log.source, log.scenario) == ("sim", scenario)
    assert log.metadata["jaxest.simulation"]["seed"] == str(seed)
    assert log.t.shape[0] == round(duration / DT) and not log.warnings


def test_board_sample_log_steps_onto_the_board_and_off_it():
    """data/board.mcap crosses the whole board: both feet stand on it (fully raised by the
    height controller) for one stretch each, and the log starts and ends on the floor. T stays
    at the planned flat-ground foothold, so the true height of T's origin ignores the board."""
    log = io.read_log(DATA / "board.mcap", require_truth=True)
    _, d = S.scenario(log.scenario)
    x = log.truth.com_position[:, 0]
    raised = log.foot_height_correction
    first = np.flatnonzero((raised > 0).any(axis=1))[0]
    assert x[first] < d.board_x0 and x[-1] > d.board_x0 + d.board_length
    assert not raised[0].any() and not raised[-1].any()
    for foot in np.isclose(raised, d.board_height).T:
        on = np.flatnonzero(foot)
        assert on.size > 250 and foot[on[0]:on[-1] + 1].all()  # > 0.5 s, in one stretch
    assert raised.min() > -1e-12 and raised.max() < d.board_height + 1e-12  # nothing else
    assert np.abs(log.truth.x_S[:, 1]).max() < 3e-3  # the static contact sink, a millimetre or two


def test_traced_is_called_between_building_the_simulator_and_running_it(monkeypatch):
    """``simulate_scenario(..., traced=f)`` calls f once the stored program is built (traced
    and lowered) and before it runs (XLA compiles it on its first call), so that ``jaxest
    demo`` starts the filter's tracing in its thread only then. With no compilation cache
    (no stored program), f comes before the run."""
    events = []

    class Ran(Exception):
        pass

    def stored_program(fn, args, key):
        assert key.startswith("simulate T=")
        events.append("built")

        def call(*a):
            events.append("ran")
            raise Ran  # stop before XLA compiles the simulator

        return call

    monkeypatch.setattr(S.cache, "stored_program", stored_program)
    with pytest.raises(Ran):
        S.simulate_scenario("walk", duration=0.1, traced=lambda: events.append("traced"))
    assert events == ["built", "traced", "ran"]

    events.clear()
    monkeypatch.setattr(S.cache, "stored_program", lambda fn, args, key: None)
    monkeypatch.setattr(S, "simulate", lambda *a, **kw: events.append("ran") or "log")
    assert S.simulate_scenario("walk", duration=0.1, traced=lambda: events.append("traced")) \
        == "log"
    assert events == ["traced", "ran"]


def test_the_state_jacobian_traces_the_body_model_once(monkeypatch):
    """Newton's iteration matrix (the forward-difference Jacobian of ``state_derivative``)
    evaluates x and its 10 shifted copies as one vmapped call: one copy of the body's model in
    the simulator's program. It equals the Jacobian of separate evaluations to rounding."""
    from jaxest.sim import body as B

    tp = S._truth_params(None, S.Disturbance())
    calls = []
    rhs = B._rhs
    monkeypatch.setattr(B, "_rhs", lambda *a: calls.append(1) or rhs(*a))
    sizes = dict(c=3, dc=3, ddc=3, beta=2, dbeta=2, ddbeta=2, eR=3, deR=3, eL=3, deL=3,
                 alpha=4, dalpha=4, push=5, board=4)
    u = B.StepInput(**{f: np.zeros(sizes.get(f, ())) for f in B.StepInput._fields})
    d = S.Disturbance()
    u = u._replace(eR=np.array([0.0, -0.1, 0.0]), eL=np.array([0.0, 0.1, 0.0]),
                   c=np.array([0.0, 0.0, 0.9]),
                   push=np.array([d.push_time, d.push_duration, *d.push_force]),
                   board=np.array([d.board_height, d.board_x0, d.board_length, d.board_edge]))
    x = np.zeros(10)
    x[4] = float(B.static_sink(tp.robot, tp.contact))
    J = jax.jit(jax.jacfwd(B.state_derivative, argnums=1))(tp, x, u, 0.0)
    assert len(calls) == 1
    one = jax.jit(rhs)  # separate evaluations
    y = one(tp, x, u, 0.0)
    eps = B.FD_STEP * (1.0 + np.abs(x))
    cols = [(np.asarray(one(tp, x + e * np.eye(10)[i], u, 0.0)) - np.asarray(y)) / e
            for i, e in enumerate(eps)]
    np.testing.assert_allclose(J, np.stack(cols, 1), rtol=1e-6, atol=1e-6 * np.abs(J).max())
    assert np.abs(J[5:, :5]).max() > 1e3  # the stiff contact is in it


def test_noise_draws_are_the_per_key_draws():
    """The sensors draw every shape's noise by one vmapped call (one compiled copy of the
    generator): the same numbers as a ``jax.random.normal`` per key."""
    from jaxest.sim import sensors as SS

    keys = jax.random.split(jax.random.PRNGKey(7), 4)
    drawn = np.asarray(SS._normals(keys, (50, 3)))
    for k, d in zip(keys, drawn):
        np.testing.assert_array_equal(d, jax.random.normal(k, (50, 3)))
