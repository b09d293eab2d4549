"""Tests of jaxest.biped.imu (thesis appendix E, eq. E.1-E.9).

References are built independently of the module: orientations with
scipy.spatial.transform.Rotation, true accelerations by JAX autodiff of a planar kinematic
chain, rates by finite differences of the angle definitions.
"""

import jaxest  # noqa: F401  (float64 before anything else)

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads
from scipy.spatial.transform import Rotation

from jaxest.biped import imu as M

G = 9.81
E_Z = np.array([0.0, 0.0, 1.0])


def rotation(yaw, pitch, roll):
    """R = Rz(yaw) Ry(pitch) Rx(roll), IMU -> world (scipy, intrinsic Z-Y-X)."""
    return Rotation.from_euler("ZYX", [yaw, pitch, roll])


def reference_angles(torso_yaw, pitch, roll):
    """The LOG_FORMAT.md definition: heading := torso_yaw, n = IMU z axis in I."""
    n = rotation(torso_yaw, pitch, roll).as_matrix()[:, 2]
    return np.arctan2(n[1], n[2]), np.arctan2(n[0], n[2])  # (phi_-x, phi_+y)


def sample(quat, omega=(0.0, 0.0, 0.0), f=(0.0, 0.0, G)):
    return M.ImuSample(jnp.asarray(quat), jnp.asarray(omega), jnp.asarray(f))


def plan(torso_yaw=0.0, tilt=(0.0, 0.0), tilt_rate=(0.0, 0.0), r=(0, 0, 0.9), v=(0, 0, 0),
         a=(0, 0, 0)):
    fields = (torso_yaw, tilt, tilt_rate, r, v, a)
    return M.ImuPlan(*(jnp.asarray(x, dtype=float) for x in fields))


# ------------------------------------------------------------------------------------------
# quaternion helpers
# ------------------------------------------------------------------------------------------


def test_quaternion_helpers_match_scipy():
    rng = np.random.default_rng(0)
    rots = Rotation.random(20, random_state=1)
    for k in range(20):
        q = rots[k].as_quat()  # (x, y, z, w)
        scale = rng.uniform(0.5, 3.0) * rng.choice([-1.0, 1.0])  # unnormalised, either sign
        np.testing.assert_allclose(
            M.quat_to_rotation_matrix(scale * q), rots[k].as_matrix(), atol=1e-14
        )
        yaw_scipy = rots[k].as_euler("ZYX")[0]
        assert abs(np.angle(np.exp(1j * (float(M.quat_yaw(scale * q)) - yaw_scipy)))) < 1e-12
        p = rots[(k + 1) % 20]
        prod = np.asarray(M.quat_multiply(p.as_quat(), q))
        np.testing.assert_allclose(
            Rotation.from_quat(prod).as_matrix(), (p * rots[k]).as_matrix(), atol=1e-14
        )
        # yaw replacement keeps pitch/roll of the Z-Y-X decomposition, sets the heading
        new_yaw = rng.uniform(-np.pi, np.pi)
        _, pitch, roll = rots[k].as_euler("ZYX")
        np.testing.assert_allclose(
            M.quat_to_rotation_matrix(M.quat_replace_yaw(scale * q, new_yaw)),
            rotation(new_yaw, pitch, roll).as_matrix(),
            atol=1e-13,
        )
        tilt_only = M.quat_to_rotation_matrix(M.quat_remove_yaw(q))
        np.testing.assert_allclose(tilt_only, rotation(0.0, pitch, roll).as_matrix(), atol=1e-13)
        np.testing.assert_allclose(
            M.rotation_matrix_z(new_yaw), Rotation.from_euler("z", new_yaw).as_matrix(), atol=1e-15
        )


# ------------------------------------------------------------------------------------------
# inclination convention
# ------------------------------------------------------------------------------------------


def test_inclinations_match_definition_for_any_quaternion_yaw():
    rng = np.random.default_rng(2)
    for _ in range(40):
        roll, pitch = rng.uniform(-0.7, 0.7, size=2)
        torso_yaw = rng.uniform(-np.pi, np.pi)
        ref_mx, ref_py = reference_angles(torso_yaw, pitch, roll)
        results = []
        for quat_yaw in rng.uniform(-np.pi, np.pi, size=3):
            q = rotation(quat_yaw, pitch, roll).as_quat() * rng.choice([-1.0, 1.0])
            for mode in ("full", "thesis"):
                out = M.imu_in_inertial_frame(sample(q), torso_yaw, approximation=mode)
                assert abs(float(out.phi_mx) - ref_mx) < 1e-12
                assert abs(float(out.phi_py) - ref_py) < 1e-12
                results.append((float(out.phi_mx), float(out.phi_py)))
        # the quaternion's own yaw has no effect at all
        assert np.ptp(np.array(results), axis=0).max() < 1e-12


def test_torso_yaw_distributes_tilt_naive_euler_split_is_wrong():
    # IMU pitched by p about its own y axis while heading along +y_I (torso_yaw = 90 deg):
    # the IMU z axis leans towards +y_I, i.e. a rotation about -x_I, not about +y_I.
    p = 0.3
    q = rotation(1.234, p, 0.0).as_quat()  # quaternion's own yaw arbitrary
    out = M.imu_in_inertial_frame(sample(q), np.pi / 2)
    assert abs(float(out.phi_mx) - p) < 1e-12
    assert abs(float(out.phi_py)) < 1e-12
    naive_roll, naive_pitch = 0.0, p  # the Euler split would put the tilt into phi_+y
    assert abs(float(out.phi_py) - naive_pitch) > 0.29
    assert abs(float(out.phi_mx) - naive_roll) > 0.29

    # generic case: the answer depends on torso_yaw, and matches the definition
    roll, pitch, torso_yaw = 0.2, 0.15, 0.8
    q = rotation(-2.0, pitch, roll).as_quat()
    out = M.imu_in_inertial_frame(sample(q), torso_yaw)
    at_zero_yaw = M.imu_in_inertial_frame(sample(q), 0.0)
    ref = reference_angles(torso_yaw, pitch, roll)
    np.testing.assert_allclose([out.phi_mx, out.phi_py], ref, atol=1e-12)
    assert abs(float(out.phi_mx - at_zero_yaw.phi_mx)) > 0.05
    assert abs(float(out.phi_py - at_zero_yaw.phi_py)) > 0.05


def test_plane_inclinations_subtract_torso_tilt_E1_to_E4():
    roll, pitch, torso_yaw = -0.12, 0.2, 0.4
    q = rotation(0.9, pitch, roll).as_quat()
    s = sample(q, omega=(0.3, -0.2, 0.5))
    pl = plan(torso_yaw, tilt=(0.05, -0.03), tilt_rate=(0.4, -0.7))
    out = M.imu_measurements(s, pl, jnp.zeros(6), jnp.zeros(6))
    assert abs(float(out.phi_V - (out.imu.phi_mx - 0.05))) < 1e-15
    assert abs(float(out.phi_S - (out.imu.phi_py + 0.03))) < 1e-15
    assert abs(float(out.dphi_V - (out.imu.dphi_mx - 0.4))) < 1e-15
    assert abs(float(out.dphi_S - (out.imu.dphi_py + 0.7))) < 1e-15
    z_v = jnp.stack([out.phi_V, out.dphi_V, out.ddz_V, out.ddy_V])
    z_s = jnp.stack([out.phi_S, out.dphi_S, out.ddz_S, out.ddx_S])
    np.testing.assert_array_equal(out.z_acc_V, z_v)
    np.testing.assert_array_equal(out.z_acc_S, z_s)


# ------------------------------------------------------------------------------------------
# accelerations
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("mode", ["full", "thesis"])
def test_rest_gives_zero_acceleration_and_rates(mode):
    for quat_yaw, torso_yaw in [(0.0, 0.0), (2.1, -0.4), (-1.0, 3.0)]:
        q = rotation(quat_yaw, 0.0, 0.0).as_quat()
        out = M.imu_in_inertial_frame(sample(q), torso_yaw, approximation=mode)
        np.testing.assert_allclose(out.acceleration, np.zeros(3), atol=1e-12)
        angles = [out.phi_mx, out.phi_py, out.dphi_mx, out.dphi_py]
        np.testing.assert_allclose(angles, 0.0, atol=1e-15)
    # at rest but tilted: the specific force is gravity seen in the tilted frame
    R = rotation(0.3, 0.2, -0.15)
    f = R.as_matrix().T @ (G * E_Z)
    s = sample(rotation(-2.5, 0.2, -0.15).as_quat(), f=f)
    out = M.imu_in_inertial_frame(s, 0.3, approximation=mode)
    np.testing.assert_allclose(out.acceleration, np.zeros(3), atol=1e-12)


def test_constant_acceleration_with_fixed_tilt_recovered_exactly():
    rng = np.random.default_rng(3)
    for _ in range(20):
        yaw = rng.uniform(-np.pi, np.pi)  # true heading = plan's torso_yaw
        roll, pitch = rng.uniform(-0.5, 0.5, size=2)
        a_true = rng.uniform(-3.0, 3.0, size=3)
        f = rotation(yaw, pitch, roll).as_matrix().T @ (a_true + G * E_Z)
        q = rotation(rng.uniform(-np.pi, np.pi), pitch, roll).as_quat()  # drifted quat yaw
        out = M.imu_in_inertial_frame(sample(q, f=f), yaw)
        np.testing.assert_allclose(out.acceleration, a_true, rtol=0, atol=1e-12)
    # a different g is honoured
    f = rotation(0.2, 0.1, 0.1).as_matrix().T @ (np.array([0.1, 0.2, 0.3]) + 9.80665 * E_Z)
    out = M.imu_in_inertial_frame(sample(rotation(0.0, 0.1, 0.1).as_quat(), f=f), 0.2, g=9.80665)
    np.testing.assert_allclose(out.acceleration, [0.1, 0.2, 0.3], atol=1e-12)


def _frame_axes_V(phi):
    """T axes in I for the front view, from LOG_FORMAT.md: z_T = (0, sin, cos)."""
    c, s = jnp.cos(phi), jnp.sin(phi)
    return jnp.array([1.0, 0.0, 0.0]), jnp.array([0.0, c, -s]), jnp.array([0.0, s, c])


def _frame_axes_S(phi):
    """T axes in I for the side view: z_T = (sin, 0, cos)."""
    c, s = jnp.cos(phi), jnp.sin(phi)
    return jnp.array([c, 0.0, -s]), jnp.array([0.0, 1.0, 0.0]), jnp.array([s, 0.0, c])


def test_frame_axes_helpers_agree_with_thesis_matrices():
    phi = 0.37
    mv = np.column_stack(_frame_axes_V(phi))
    ms = np.column_stack(_frame_axes_S(phi))
    np.testing.assert_allclose(mv, Rotation.from_euler("x", -phi).as_matrix(), atol=1e-15)
    np.testing.assert_allclose(ms, Rotation.from_euler("y", phi).as_matrix(), atol=1e-15)


def _com_rel(t):
    return jnp.stack(
        [0.02 * jnp.sin(t), 0.1 + 0.05 * jnp.sin(1.7 * t), 0.9 + 0.02 * jnp.cos(2.3 * t)]
    )


@pytest.mark.parametrize("plane", ["V", "S"])
def test_plane_accelerations_E6_E7_recover_frame_acceleration(plane):
    """Planar motion of T in I plus a COM trajectory in T; E.6/E.7 give back r''_T."""
    phi_f = lambda t: 0.05 * jnp.sin(2.0 * t) + 0.02  # noqa: E731
    hor_f = lambda t: 0.1 * t**2 - 0.03 * jnp.sin(3.0 * t)  # noqa: E731  (y_V or x_S)
    z_f = lambda t: -0.235 + 0.01 * jnp.cos(4.0 * t)  # noqa: E731
    axes = _frame_axes_V if plane == "V" else _frame_axes_S

    def com_in_I(t):
        ex, ey, ez = axes(phi_f(t))
        r = _com_rel(t)
        if plane == "V":
            origin = jnp.stack([0.0 * t, hor_f(t), z_f(t)])
        else:
            origin = jnp.stack([hor_f(t), 0.0 * t, z_f(t)])
        return origin + r[0] * ex + r[1] * ey + r[2] * ez

    d = jax.jacfwd
    t = 0.7
    a_com = np.asarray(d(d(com_in_I))(t))
    phi, dphi, ddphi = phi_f(t), d(phi_f)(t), d(d(phi_f))(t)
    state = jnp.array([phi, z_f(t), hor_f(t), dphi, d(z_f)(t), d(hor_f)(t)])
    other = jnp.array([0.01, -0.2, 0.0, 0.3, 0.0, 0.0])
    x_V, x_S = (state, other) if plane == "V" else (other, state)

    yaw, pitch, roll = 0.3, 0.1, -0.2
    f = rotation(yaw, pitch, roll).as_matrix().T @ (a_com + G * E_Z)
    s = sample(rotation(1.9, pitch, roll).as_quat(), omega=(0.1, 0.2, 0.3), f=f)
    pl = plan(yaw, r=_com_rel(t), v=d(_com_rel)(t), a=d(d(_com_rel))(t))
    kw = {"ddphi_V": ddphi} if plane == "V" else {"ddphi_S": ddphi}
    out = M.imu_measurements(s, pl, x_V, x_S, **kw)
    acc = out.acceleration_V if plane == "V" else out.acceleration_S
    expected = (
        np.array([0.0, d(d(hor_f))(t), d(d(z_f))(t)])
        if plane == "V"
        else np.array([d(d(hor_f))(t), 0.0, d(d(z_f))(t)])
    )
    np.testing.assert_allclose(acc, expected, rtol=0, atol=1e-12)
    if plane == "V":
        assert abs(float(out.ddy_V) - expected[1]) < 1e-12
    else:
        assert abs(float(out.ddx_S) - expected[0]) < 1e-12

    # the thesis's choice omega_dot = 0 (after eq. E.9) leaves exactly A_IT (omega_dot x r)
    out0 = M.imu_measurements(s, pl, x_V, x_S)
    acc0 = out0.acceleration_V if plane == "V" else out0.acceleration_S
    ex, ey, ez = axes(phi)
    A = np.column_stack([ex, ey, ez])
    omega_dot = np.array([-ddphi, 0.0, 0.0]) if plane == "V" else np.array([0.0, ddphi, 0.0])
    bias = A @ np.cross(omega_dot, np.asarray(_com_rel(t)))
    assert np.linalg.norm(bias) > 1e-3
    np.testing.assert_allclose(acc0 - expected, bias, atol=1e-12)


def test_gamma_weighting_E8():
    q = rotation(0.0, 0.1, 0.05).as_quat()
    f = np.array([0.3, -0.4, G + 0.5])
    s = sample(q, f=f)
    pl = plan(0.2, r=(0.01, 0.1, 0.85), v=(0.1, -0.2, 0.05), a=(0.3, 0.1, -0.2))
    x_V = jnp.array([0.04, 0, 0, 0.6, 0, 0])
    x_S = jnp.array([-0.03, 0, 0, -0.5, 0, 0])
    outs = {gm: M.imu_measurements(s, pl, x_V, x_S, gamma=gm) for gm in (0.0, 0.3, 1.0)}
    zv = float(outs[1.0].acceleration_V[2])
    zs = float(outs[1.0].acceleration_S[2])
    assert abs(zv - zs) > 1e-3  # the two projections differ, so the weighting matters
    assert float(outs[1.0].ddz_V) == pytest.approx(zv, abs=1e-14)
    assert float(outs[0.0].ddz_S) == pytest.approx(zs, abs=1e-14)
    assert float(outs[0.3].ddz_V) == pytest.approx(0.3 * zv + 0.7 * zs, abs=1e-14)
    for out in outs.values():
        assert float(out.ddz_V) == float(out.ddz_S)


# ------------------------------------------------------------------------------------------
# rates
# ------------------------------------------------------------------------------------------


def _trajectory(t):
    roll = 0.3 * np.sin(1.3 * t) + 0.1
    pitch = 0.25 * np.cos(0.9 * t) - 0.05
    yaw = 0.5 * t + 0.2 * np.sin(2.0 * t)
    droll = 0.39 * np.cos(1.3 * t)
    dpitch = -0.225 * np.sin(0.9 * t)
    dyaw = 0.5 + 0.4 * np.cos(2.0 * t)
    return (yaw, pitch, roll), (dyaw, dpitch, droll)


def _body_rates(t):
    """Analytic body angular velocity of R = Rz(yaw) Ry(pitch) Rx(roll)."""
    (_, pitch, roll), (dyaw, dpitch, droll) = _trajectory(t)
    rx = Rotation.from_euler("x", roll).as_matrix()
    ry = Rotation.from_euler("y", pitch).as_matrix()
    return (
        np.array([droll, 0, 0])
        + rx.T @ np.array([0, dpitch, 0])
        + rx.T @ ry.T @ np.array([0, 0, dyaw])
    )


YAW_ERROR = 0.25  # constant offset of the plan's yaw from the true heading


def _angles_at(t):
    (yaw, pitch, roll), _ = _trajectory(t)
    return np.array(reference_angles(yaw + YAW_ERROR, pitch, roll))


def test_body_rate_helper_is_correct():
    h = 1e-6
    for t in (0.0, 0.4, 1.7):
        R = lambda s: rotation(*_trajectory(s)[0]).as_matrix()  # noqa: E731
        skew = R(t).T @ (R(t + h) - R(t - h)) / (2 * h)
        w = _body_rates(t)
        expected = [[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]]
        np.testing.assert_allclose(skew, expected, atol=1e-8)


def test_inclination_rates_match_finite_differences():
    h = 1e-5
    for t in np.linspace(0.0, 3.0, 7):
        (yaw, pitch, roll), _ = _trajectory(t)
        drift = 1.0 + 0.7 * t  # the quaternion's own yaw drifts; must not matter
        q = rotation(yaw + drift, pitch, roll).as_quat()
        out = M.imu_in_inertial_frame(sample(q, omega=_body_rates(t)), yaw + YAW_ERROR)
        fd = (_angles_at(t + h) - _angles_at(t - h)) / (2 * h)
        np.testing.assert_allclose([out.dphi_mx, out.dphi_py], fd, rtol=0, atol=1e-8)
        np.testing.assert_allclose([out.phi_mx, out.phi_py], _angles_at(t), atol=1e-12)
        # the thesis's small-tilt rates are off at this tilt (up to 0.4 rad)
        thesis = M.imu_in_inertial_frame(
            sample(q, omega=_body_rates(t)), yaw + YAW_ERROR, approximation="thesis"
        )
        if t > 0:
            assert np.max(np.abs(np.array([thesis.dphi_mx, thesis.dphi_py]) - fd)) > 1e-3


# ------------------------------------------------------------------------------------------
# thesis approximation vs full rotation
# ------------------------------------------------------------------------------------------


def _differences(eps, a_true):
    roll, pitch, torso_yaw = 0.8 * eps, -0.6 * eps, 0.7
    omega = np.array([0.4, -0.3, 0.9])
    f = rotation(torso_yaw, pitch, roll).as_matrix().T @ (a_true + G * E_Z)
    s = sample(rotation(-1.1, pitch, roll).as_quat(), omega=omega, f=f)
    full = M.imu_in_inertial_frame(s, torso_yaw, approximation="full")
    thesis = M.imu_in_inertial_frame(s, torso_yaw, approximation="thesis")
    d_angle = max(abs(float(full.phi_mx - thesis.phi_mx)), abs(float(full.phi_py - thesis.phi_py)))
    d_rate = max(
        abs(float(full.dphi_mx - thesis.dphi_mx)), abs(float(full.dphi_py - thesis.dphi_py))
    )
    d_acc = np.abs(np.asarray(full.acceleration - thesis.acceleration))
    return d_angle, d_rate, np.linalg.norm(d_acc[:2]), d_acc[2]


def test_thesis_approximation_error_orders():
    a_gen = np.array([0.8, -0.5, 1.2])
    a_vert = np.array([0.0, 0.0, 1.5])
    for a in (a_gen, a_vert):
        d_angle, d_rate, d_hor, d_ver = _differences(0.0, a)
        assert max(d_angle, d_rate, d_hor, d_ver) < 1e-14  # identical at zero tilt

    ratios = {}
    for name, a in (("gen", a_gen), ("vert", a_vert)):
        big = _differences(0.02, a)
        small = _differences(0.01, a)
        assert big[0] < 1e-15  # angles are not approximated
        assert big[1] > 1e-6 and big[2] > 1e-4
        ratios[name] = [big[i] / small[i] for i in (1, 2, 3)]
    # rates: second order in the tilt
    assert 3.6 < ratios["gen"][0] < 4.4
    # accelerations: first order in the tilt (times |a|) horizontally ...
    assert 1.8 < ratios["gen"][1] < 2.2
    assert 1.8 < ratios["vert"][1] < 2.2
    # ... and second order for the vertical part of a vertical acceleration
    assert 3.6 < ratios["vert"][2] < 4.4
    # at rest both modes agree for any tilt (gravity is removed with the measured tilt)
    _, _, d_hor, d_ver = _differences(0.3, np.zeros(3))
    assert max(d_hor, d_ver) < 1e-12


# ------------------------------------------------------------------------------------------
# JAX transformations
# ------------------------------------------------------------------------------------------


def _random_batch(n, seed):
    rng = np.random.default_rng(seed)
    yaw = rng.uniform(-np.pi, np.pi, n)
    pitch, roll = rng.uniform(-0.4, 0.4, (2, n))
    q = np.stack([rotation(rng.uniform(-3, 3), pitch[i], roll[i]).as_quat() for i in range(n)])
    s = M.ImuSample(
        jnp.asarray(q),
        jnp.asarray(rng.normal(size=(n, 3))),
        jnp.asarray(rng.normal(size=(n, 3)) + G * E_Z),
    )
    pl = M.ImuPlan(
        jnp.asarray(yaw),
        jnp.asarray(rng.normal(scale=0.05, size=(n, 2))),
        jnp.asarray(rng.normal(scale=0.2, size=(n, 2))),
        jnp.asarray(rng.normal(scale=0.1, size=(n, 3)) + np.array([0, 0, 0.9])),
        jnp.asarray(rng.normal(scale=0.2, size=(n, 3))),
        jnp.asarray(rng.normal(scale=0.5, size=(n, 3))),
    )
    x_V = jnp.asarray(rng.normal(scale=0.1, size=(n, 6)))
    x_S = jnp.asarray(rng.normal(scale=0.1, size=(n, 6)))
    dd = jnp.asarray(rng.normal(size=n))
    return s, pl, x_V, x_S, dd


@pytest.mark.parametrize("mode", ["full", "thesis"])
def test_jit_vmap_and_broadcasting_equal_python_loop(mode):
    n = 8
    s, pl, x_V, x_S, dd = _random_batch(n, seed=4)
    fn = jax.jit(partial(M.imu_measurements, gamma=0.4, approximation=mode))
    take = lambda tree, i: jax.tree.map(lambda x: x[i], tree)  # noqa: E731
    loop = [
        M.imu_measurements(
            take(s, i), take(pl, i), x_V[i], x_S[i],
            gamma=0.4, approximation=mode, ddphi_V=dd[i], ddphi_S=-dd[i],
        )
        for i in range(n)
    ]
    loop = jax.tree.map(lambda *xs: jnp.stack(xs), *loop)
    one = lambda a, b, c, e, k: fn(a, b, c, e, ddphi_V=k, ddphi_S=-k)  # noqa: E731
    vmapped = jax.vmap(one)(s, pl, x_V, x_S, dd)
    broadcast = fn(s, pl, x_V, x_S, ddphi_V=dd, ddphi_S=-dd)
    for other in (vmapped, broadcast):
        jax.tree.map(
            lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-13, atol=1e-13), loop, other
        )
    assert loop.acceleration_V.shape == (n, 3) and loop.phi_V.shape == (n,)
    assert loop.phi_V.dtype == jnp.float64


def test_gradients_match_finite_differences():
    s, pl, x_V, x_S, _ = _random_batch(1, seed=5)
    s = jax.tree.map(lambda x: x[0], s)
    pl = jax.tree.map(lambda x: x[0], pl)

    def scalar(q, omega, f, yaw, xv):
        out = M.imu_measurements(M.ImuSample(q, omega, f), pl._replace(torso_yaw=yaw), xv, x_S[0])
        w = jnp.arange(1.0, 5.0)
        return (
            jnp.sum(w * out.z_acc_V)
            + jnp.sum(w[::-1] * out.z_acc_S)
            + jnp.sum(out.imu.acceleration)
        )

    args = (s.orientation, s.angular_velocity, s.linear_acceleration, pl.torso_yaw, x_V[0])
    check_grads(scalar, args, order=1, modes=("rev",))
    grads = jax.jit(jax.grad(scalar, argnums=(0, 1, 2, 3, 4)))(*args)
    assert all(bool(jnp.all(jnp.isfinite(gr))) for gr in grads)


def test_plan_from_mapping_and_bad_approximation():
    d = {
        "torso_yaw": 0.1,
        "torso_tilt": [0.0, 0.0],
        "torso_tilt_rate": [0.0, 0.0],
        "com_position": [0, 0, 0.9],
        "com_velocity": [0, 0, 0],
        "com_acceleration": [0, 0, 0],
        "right_foot_position": [0, -0.1, 0],
    }
    pl = M.ImuPlan.from_plan(d)
    assert float(pl.torso_yaw) == 0.1 and pl.com_position.shape == (3,)
    with pytest.raises(ValueError):
        M.imu_in_inertial_frame(sample([0, 0, 0, 1.0]), 0.0, approximation="small")
