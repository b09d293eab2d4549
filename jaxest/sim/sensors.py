"""The simulator's sensors (:mod:`jaxest.sim.simulate`), from the 3-D truth of its body
(:mod:`jaxest.sim.body`): the IMU (orientation, gyro, accelerometer) and the two feet's
force-torque sensors, with their imperfections (:class:`SensorParams`: noise, biases,
structural vibration, the orientation's yaw offset and drift).

Rates: /imu at ``imu_rate`` (200 Hz), /ft/* at ``ft_rate`` (1 kHz), /truth
at the plan rate; sample j at j/rate s is taken from the sub-step state at that time (exact when
it lies on the sub-step grid; otherwise the last sub-step before it).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

import jaxest  # noqa: F401  (enables jax_enable_x64 before any array is created)
import jax
import jax.numpy as jnp

from jaxest.sim.body import Array, StepInput, TruthParams, _dynamics, _rz, push_force


class SensorParams(NamedTuple):
    """Sensor imperfections (floats; any may be vmapped). Noise values are standard deviations
    per sample; biases are drawn once per log with the given standard deviation.

    gyro_noise [rad/s], acc_noise [m/s^2], gyro_bias [rad/s], acc_bias [m/s^2];
    vib_freqs (3,) [Hz] structural vibration frequencies, vib_gyro [rad/s] and vib_acc [m/s^2]
    amplitude of each sinusoid per axis (random phases);
    orientation_noise [rad] white tilt noise of the orientation quaternion;
    yaw_offset [rad]: the quaternion's yaw offset is uniform in [-yaw_offset, yaw_offset];
    yaw_drift [rad/s]: its constant drift rate;
    ft_force_noise [N], ft_torque_noise [N m].
    """

    gyro_noise: Array = 0.005
    acc_noise: Array = 0.05
    gyro_bias: Array = 0.002
    acc_bias: Array = 0.03
    vib_freqs: Array = (18.0, 31.0, 52.0)
    vib_gyro: Array = 0.01
    vib_acc: Array = 0.2
    orientation_noise: Array = 5e-4
    yaw_offset: Array = 3.14159
    yaw_drift: Array = 0.002
    ft_force_noise: Array = 2.0
    ft_torque_noise: Array = 0.2


def noise_free_sensors() -> SensorParams:
    """SensorParams without noise, bias or vibration (the random yaw offset and drift stay)."""
    return SensorParams(0.0, 0.0, 0.0, 0.0, (18.0, 31.0, 52.0), 0.0, 0.0, 0.0, 3.14159, 0.002,
                        0.0, 0.0)  # fmt: skip


def _rot_to_quat(R: Array) -> Array:
    """Rotation matrix -> unit quaternion (x, y, z, w), w >= 0 (robust branch selection)."""
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    cands = jnp.stack([
        jnp.stack([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1], 1.0 + tr]),
        jnp.stack([1.0 + R[0, 0] - R[1, 1] - R[2, 2], R[0, 1] + R[1, 0], R[0, 2] + R[2, 0],
                   R[2, 1] - R[1, 2]]),
        jnp.stack([R[0, 1] + R[1, 0], 1.0 - R[0, 0] + R[1, 1] - R[2, 2], R[1, 2] + R[2, 1],
                   R[0, 2] - R[2, 0]]),
        jnp.stack([R[0, 2] + R[2, 0], R[1, 2] + R[2, 1], 1.0 - R[0, 0] - R[1, 1] + R[2, 2],
                   R[1, 0] - R[0, 1]]),
    ])  # fmt: skip
    diag = jnp.stack([tr, R[0, 0], R[1, 1], R[2, 2]])
    q = cands[jnp.argmax(diag)]
    q = q / jnp.linalg.norm(q)
    return q * jnp.where(q[3] < 0.0, -1.0, 1.0)


def _axis_angle(v: Array) -> Array:
    """Rotation matrix of the rotation vector v (3,) (Rodrigues; smooth at 0)."""
    th2 = v @ v
    th = jnp.sqrt(th2 + 1e-300)
    a = jnp.where(th2 < 1e-16, 1.0 - th2 / 6.0, jnp.sin(th) / th)
    b = jnp.where(th2 < 1e-16, 0.5 - th2 / 24.0, (1.0 - jnp.cos(th)) / (th * th))
    K = jnp.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    return jnp.eye(3) + a * K + b * (K @ K)


def observe(tp: TruthParams, x: Array, u: StepInput, t: Array) -> dict:
    """What the truth and the sensors read at one sub-step state x (10,) at time t [s]: the
    COM's position, velocity and acceleration in I, the corners' normal forces, the push, the
    body frame A_IB, the specific force and angular velocity in B, and each foot's force and
    moment (at K / L) in T."""
    robot = tp.robot
    ddq, k, f = _dynamics(tp, x, u, t)
    a_C = k.J_T @ ddq + k.gam_T
    R = k.pos.R_IB
    RT = k.pos.R_IT.T
    pts = k.pos.pts
    FK, FL = jnp.sum(f[:4], axis=0), jnp.sum(f[4:], axis=0)
    MK = jnp.sum(jnp.cross(pts[:4] - k.pos.K, f[:4]), axis=0)
    ML = jnp.sum(jnp.cross(pts[4:] - k.pos.L, f[4:]), axis=0)
    return {
        "r_C": k.pos.r_C, "v_C": k.v_C, "a_C": a_C, "fN": f[:, 2],
        "F_ext": push_force(t, u.push),
        "R_IB": R, "f_b": R.T @ (a_C + jnp.stack([0.0, 0.0, robot.g])),
        "w_b": R.T @ k.omega,
        "FK": RT @ FK, "MK": RT @ MK, "FL": RT @ FL, "ML": RT @ ML,
    }  # fmt: skip


def observe_substeps(tp: TruthParams, X: Array, U: StepInput, t: Array) -> dict:
    """:func:`observe` at every sub-step state X (T, S, 10) of the plan steps' inputs U (T, ...)
    at the times t (T, S), one vmapped evaluation: leaves (T, S, ...)."""
    return jax.vmap(jax.vmap(lambda x, u, tj: observe(tp, x, u, tj), in_axes=(0, None, 0)))(
        X, U, t)


class SensorSamples(NamedTuple):
    """The sensors' samples of one run (:func:`sensor_samples`).

    t_imu: (Ni,) [s]; imu: orientation (Ni, 4) (x, y, z, w), angular_velocity (Ni, 3) [rad/s],
    linear_acceleration (Ni, 3) [m/s^2]; t_ft: (Nf,) [s]; ft_right, ft_left: force (Nf, 3) [N],
    torque (Nf, 3) [N m] in T; imu_yaw_offset: () the orientation's yaw offset [rad].
    """

    t_imu: Array
    imu: dict
    t_ft: Array
    ft_right: dict
    ft_left: dict
    imu_yaw_offset: Array


def _sample_index(rate: int, T: int, dt: float, substeps: int
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sample times j/rate [s] over T plan steps of dt and the plan step and sub-step each is
    taken from (static)."""
    h = dt / substeps
    n = int(np.ceil(T * dt * rate - 1e-9))
    tj = np.arange(n) / rate
    grid = np.floor(tj / h + 1e-6).astype(np.int64)
    return tj, grid // substeps, grid % substeps


def sensor_samples(key: Array, sensors: SensorParams, obs: dict, yaw_I: Array, *, T: int,
                   dt: float, substeps: int, imu_rate: int, ft_rate: int) -> SensorSamples:
    """The IMU's and the force sensors' samples from the sub-step observations ``obs``
    (:func:`observe_substeps`) of T plan steps of dt [s] with ``substeps`` sub-steps each;
    yaw_I (T,): the heading of I in the initial I [rad]. key: the noise, biases, vibration
    phases and the IMU's yaw offset."""
    k_bias, k_noise, k_vib, k_yaw, k_ft, k_ori = jax.random.split(key, 6)
    sp = jax.tree_util.tree_map(lambda v: jnp.asarray(v, jnp.float64), sensors)
    ti, ii, si = _sample_index(imu_rate, T, dt, substeps)
    imu, yaw_off = _imu(k_bias, k_noise, k_vib, k_yaw, k_ori, sp, obs, yaw_I, ti, ii, si)
    tf, fi, fs = _sample_index(ft_rate, T, dt, substeps)
    ft_right, ft_left = _force_sensors(k_ft, sp, obs, fi, fs)
    return SensorSamples(jnp.asarray(ti), imu, jnp.asarray(tf), ft_right, ft_left, yaw_off)


def _imu(k_bias: Array, k_noise: Array, k_vib: Array, k_yaw: Array, k_ori: Array,
         sp: SensorParams, obs: dict, yaw_I: Array, ti: np.ndarray, ii: np.ndarray,
         si: np.ndarray) -> tuple[dict, Array]:
    """The IMU's samples at the times ti (plan steps ii, sub-steps si) and the orientation's
    yaw offset: gyro and accelerometer with bias, vibration and noise, the orientation in the
    initial I turned by the offset and the drift, with tilt noise."""
    Ri, fb, wb = obs["R_IB"][ii, si], obs["f_b"][ii, si], obs["w_b"][ii, si]
    yawI_i = yaw_I[ii]
    ni = ti.shape[0]
    tti_j = jnp.asarray(ti)
    nb_g, nb_a = _normals(jax.random.split(k_bias), (3,))
    b_g, b_a = sp.gyro_bias * nb_g, sp.acc_bias * nb_a
    kn1, kn2 = jax.random.split(k_noise)
    n_g, n_a, n_o = _normals(jnp.stack([kn1, kn2, k_ori]), (ni, 3))
    freqs = jnp.asarray(sp.vib_freqs)
    phases = jax.random.uniform(k_vib, (2, freqs.shape[0], 3), minval=0.0, maxval=2.0 * jnp.pi)
    arg = 2.0 * jnp.pi * freqs[None, :, None] * tti_j[:, None, None]  # (n, nf, 1)
    vib_g = sp.vib_gyro * jnp.sum(jnp.sin(arg + phases[0][None]), axis=1)
    vib_a = sp.vib_acc * jnp.sum(jnp.sin(arg + phases[1][None]), axis=1)
    gyro = wb + b_g + vib_g + sp.gyro_noise * n_g
    acc = fb + b_a + vib_a + sp.acc_noise * n_a
    yaw_off = sp.yaw_offset * jax.random.uniform(k_yaw, (), minval=-1.0, maxval=1.0)
    ori_noise = sp.orientation_noise * n_o

    def quat(R, yI, t, nz):
        Rw = _rz(yI + yaw_off + sp.yaw_drift * t) @ _axis_angle(nz) @ R
        return _rot_to_quat(Rw)

    quats = jax.vmap(quat)(Ri, yawI_i, tti_j, ori_noise)
    imu = {"orientation": quats, "angular_velocity": gyro, "linear_acceleration": acc}
    return imu, yaw_off


def _normals(keys: Array, shape: tuple[int, ...]) -> Array:
    """Standard normal samples of ``shape`` for each of the keys (K, 2), (K, *shape): the same
    numbers as one ``jax.random.normal`` per key, drawn by one vmapped call, which XLA compiles
    once instead of once per key (about 0.3 s each on the 2-core machine)."""
    return jax.vmap(lambda k: jax.random.normal(k, shape))(keys)


def _force_sensors(k_ft: Array, sp: SensorParams, obs: dict, fi: np.ndarray, fs: np.ndarray
                   ) -> tuple[dict, dict]:
    """The feet's force-torque samples (plan steps fi, sub-steps fs) with noise: right, left."""
    nf = fi.shape[0]
    nFK, nMK, nFL, nML = _normals(jax.random.split(k_ft, 4), (nf, 3))
    FK = obs["FK"][fi, fs] + sp.ft_force_noise * nFK
    MK = obs["MK"][fi, fs] + sp.ft_torque_noise * nMK
    FL = obs["FL"][fi, fs] + sp.ft_force_noise * nFL
    ML = obs["ML"][fi, fs] + sp.ft_torque_noise * nML
    return {"force": FK, "torque": MK}, {"force": FL, "torque": ML}
