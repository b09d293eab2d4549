"""Parameters of the seed thesis, appendix F (and table 2.1), as NamedTuple PyTrees.

P. Seiwald, "Entwicklung eines Zustandsschätzers für zweibeinige Laufroboter", TU München 2015.
All values are float64 in SI units (the thesis prints mm, mm/s; converted here). Each field
carries the thesis symbol in a comment. Every container is a NamedTuple, hence a JAX PyTree: it
passes through ``jit``/``vmap``/``grad`` and can be perturbed leaf by leaf (e.g. the robustness
study of section 4.3 scales ``m``, ``theta_V``/``theta_S``, ``c_cont``/``d_cont``).

Contents
--------
* :class:`RobotParams`  – table F.1 (mass, inertia, gravity, foot dimensions, sensor offsets);
* :class:`TimeParams`   – table F.1 (t0, te, Δt);
* :class:`ContactParams` – table F.2 (contact law of appendix C);
* :class:`FilterParams` – table F.3 (θ, γ);
* :class:`SimulatorParams` – table 2.1 (their MATLAB simulator; not appendix F, given for
  completeness);
* :class:`BipedParams`  – ``(robot, contact)``, the PyTree the model functions of
  :mod:`jaxest.biped.dynamics` take;
* :func:`preset` – Q (table F.5), R (table F.6) and P0 (table F.7) for every tabulated variant;
* :func:`initial_state` – x0 of eq. F.1 (SIM) and F.2 (REAL);
* :func:`robot_params` – table F.1 overridden by a log's ``jaxest.robot`` record.

Notes on the text conversion of appendix F (read from the PDF-to-text conversion; judged, not
invented):

1. Tables F.5 and F.6 appear in the conversion with their captions displaced (both captions sit
   between the two tables). The first table is Q (F.5): all its rows have six entries; the
   second is R (F.6): its ACC rows have four entries, the dimension of z_acc (eq. 3.29).
2. Eq. F.2 prints the fourth entry of x_V0,real / x_S0,real as ``phi_VIMS,0`` / ``phi_SIMS,0``
   (no dot) although that slot is the angular rate (rad/s). We read it as the measured rate
   ``dphi_VIMS,0`` / ``dphi_SIMS,0`` (a dot lost in the conversion); :func:`initial_state`
   takes both the measured angle and the measured rate.
3. Table F.2 lists g_N1 = -2 mm, g_N2 = -4 mm, g_N3 = -6 mm. Appendix C fixes g_N1 = g_N3/3 and
   g_N2 = 2 g_N3/3 (eq. C.1) and writes the switching function (C.36–C.40) in g_N3 alone; the
   table is consistent with C.1. :class:`ContactParams` therefore stores only ``gN3`` and derives
   ``gN1``/``gN2`` (properties) so that the law stays C1 for any ``gN3``.
4. Table F.2 gives ``n = 10``. Eq. C.55 sums ``k = 0 .. n``, i.e. n + 1 terms of the arctan
   series; we follow the equation (``n`` is the index of the last term, not the term count).
5. Table C.1 calls the friction slope parameter κ; eq. C.42–C.55 write κ_T. Same parameter.
6. The thesis gives no units for Q, R, P0; they are taken as SI (rad, m, rad/s, m/s, m/s² in
   the order of the state x_i = (phi, z, y|x, dphi, dz, dy|dx) and of z_acc/z_full).
7. Table F.1 values are printed as the thesis gives them; in particular l1 = 235 mm (rear part
   of the sole, heel side of E) and l2 = 45 mm (front part), u = -105 mm, v = 0 mm, w = 38 mm.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Literal, NamedTuple

import numpy as np

import jaxest  # noqa: F401  (enables jax_enable_x64 before any array is created)
from jaxest import schema
import jax
import jax.numpy as jnp

Array = Any

Source = Literal["SIM", "REAL"]
Model = Literal["KMS", "KON"]
Meas = Literal["ACC", "FULL", "IMU"]
Plane = Literal["V", "S"]

_f = np.float64


# ----------------------------------------------------------------------------------------------
# Table F.1: system parameters
# ----------------------------------------------------------------------------------------------
class RobotParams(NamedTuple):
    """Robot parameters of table F.1 (SI units, float64 scalars).

    The foot dimensions are measured from the outer corners of the four pressure pads (text
    before table F.1). Foot geometry in the foot frame (eq. B.42–B.45, B.62–B.65): in the YZ
    plane the right foot's contact point A lies ``b2`` to the outside (-y) of node E and B
    ``b1`` to the inside (+y); for the left foot C lies ``b1`` inside (-y) of F and D ``b2``
    outside (+y). In the XZ plane A and C lie ``l1`` behind (-x), B and D ``l2`` in front (+x).
    The force-sensor points are K = E + (u, v, w) and L = F + (u, -v, w) in the foot frame
    (eq. B.10, B.11, B.30, B.31).
    """

    m: Array  # m [kg], robot mass ("Robotermasse")
    theta_V: Array  # θ_xx = θ_V [kg m²], moment of inertia about x_I
    theta_S: Array  # θ_yy = θ_S [kg m²], moment of inertia about y_I
    g: Array  # g [m/s²], gravitational acceleration
    b1: Array  # b_1 [m], foot width, inner part
    b2: Array  # b_2 [m], foot width, outer part
    l1: Array  # l_1 [m], foot length, rear part
    l2: Array  # l_2 [m], foot length, front part
    u: Array  # u [m], offset of the force-sensor points K, L from E, F (x)
    v: Array  # v [m], offset of the force-sensor points K, L from E, F (y)
    w: Array  # w [m], offset of the force-sensor points K, L from E, F (z)

    def theta(self, plane: Plane) -> Array:
        """θ_i of plane ``"V"`` (θ_xx) or ``"S"`` (θ_yy), eq. D.3."""
        return self.theta_V if plane == "V" else self.theta_S


# the jaxest.robot metadata keys of LOG_FORMAT.md -> RobotParams fields (only the mass differs)
_METADATA_KEYS = {key: "m" if key == "mass" else key for key in schema.LOLA_ROBOT}

LOLA = RobotParams(**{field: _f(schema.LOLA_ROBOT[key]) for key, field in _METADATA_KEYS.items()})
"""Table F.1 robot parameters of LOLA."""


class TimeParams(NamedTuple):
    """Time parameters of table F.1."""

    t0: Array  # t_0 [s], start of an experiment
    te: Array  # t_e [s], end of an experiment
    dt: Array  # Δt [s], time step (500 Hz)


TIMES = TimeParams(t0=_f(0.0), te=_f(10.0), dt=_f(2e-3))
"""Table F.1 time parameters."""


# ----------------------------------------------------------------------------------------------
# Table F.2: contact model
# ----------------------------------------------------------------------------------------------
class ContactParams(NamedTuple):
    """Contact-law parameters of table F.2 / C.1 (SI units, float64 scalars).

    ``gN3 < 0`` is the deepest switching threshold; ``gN1 = gN3/3`` and ``gN2 = 2 gN3/3``
    follow from eq. C.1 (available as properties). ``n`` is stored as a float so that the whole
    tuple can be differentiated with ``grad`` (its gradient is zero); it is the index of the
    last term of the arctan series, eq. C.55 (n + 1 terms).
    """

    c_cont: Array  # c_cont [N/m], spring stiffness ("Federsteifigkeit")
    d_cont: Array  # d_cont [N s/m], damping constant ("Dämpfungskonstante")
    mu0: Array  # μ_0 [-], friction coefficient foot/ground
    gN_grenz: Array  # g_Ngrenz [m] (> 0), width of the spring's transition region
    dgN_grenz: Array  # ġ_Ngrenz [m/s] (> 0), width of the damper's transition region
    gN3: Array  # g_N3 [m] (< 0), threshold of the switching function σ_d
    kappa: Array  # κ (κ_T) [s/m], slope parameter of the regularised friction coefficient μ
    n: Array  # n [-], last index of the arctan series (eq. C.55), stored as float

    @property
    def gN1(self) -> Array:  # g_N1 = g_N3 / 3 [m], eq. C.1
        return self.gN3 / 3.0

    @property
    def gN2(self) -> Array:  # g_N2 = 2 g_N3 / 3 [m], eq. C.1
        return 2.0 * self.gN3 / 3.0


CONTACT = ContactParams(
    c_cont=_f(3e5),
    d_cont=_f(2.4e3),
    mu0=_f(1.0),
    gN_grenz=_f(2e-3),
    dgN_grenz=_f(3e-3),
    gN3=_f(-6e-3),
    kappa=_f(1e3),
    n=_f(10.0),
)
"""Table F.2 contact parameters."""

CONTACT_TABLE_GN1 = _f(-2e-3)  # g_N1 as printed in table F.2 [m] (= gN3/3, eq. C.1)
CONTACT_TABLE_GN2 = _f(-4e-3)  # g_N2 as printed in table F.2 [m] (= 2 gN3/3, eq. C.1)


# ----------------------------------------------------------------------------------------------
# Table F.3: filter; table 2.1: MATLAB simulator
# ----------------------------------------------------------------------------------------------
class FilterParams(NamedTuple):
    """Estimator parameters of table F.3."""

    theta: Array  # θ [-], one-step θ method: 0 = explicit Euler (prediction), eq. 2.14
    gamma: Array  # γ [-], weighting of V and S for z_I quantities, eq. 3.42 / E.8


FILTER = FilterParams(theta=_f(0.0), gamma=_f(0.5))
"""Table F.3 filter parameters."""


class SimulatorParams(NamedTuple):
    """Parameters of the thesis's MATLAB simulator, table 2.1 (section 2.5)."""

    theta: Array  # θ [-] = 0.5, trapezoidal rule
    dx_tol: Array  # Δx_tol [-], fixed-point iteration tolerance
    m_max: Array  # m_max [-], maximum number of fixed-point iterations
    te: Array  # t_e [s], end time
    # x_V(t0) = x_S(t0) = 0 (table 2.1)


MATLAB_SIMULATOR = SimulatorParams(theta=_f(0.5), dx_tol=_f(1e-4), m_max=_f(5.0), te=_f(10.0))
"""Table 2.1 simulator parameters."""


class BipedParams(NamedTuple):
    """Everything the continuous-time models need: robot (F.1) and contact (F.2) parameters."""

    robot: RobotParams
    contact: ContactParams


DEFAULT = BipedParams(robot=LOLA, contact=CONTACT)
"""The thesis's parameters (tables F.1, F.2)."""


def default_params() -> BipedParams:
    """The thesis's parameters (tables F.1, F.2) as a :class:`BipedParams` of float64 leaves."""
    return DEFAULT


# ----------------------------------------------------------------------------------------------
# Tables F.5–F.7: covariance presets
# ----------------------------------------------------------------------------------------------
# Diagonals, keyed (source, model, meas, plane). State / measurement order:
#   x_i = (phi_i, z_i, y_V|x_S, dphi_i, dz_i, dy_V|dx_S)          (eq. 2.9 / 2.10)
#   z_acc,i = (phi_iIMS, dphi_iIMS, ddz_iIMS, ddy_VIMS|ddx_SIMS)   (eq. 3.29)
#   z_full,i ~ x_i                                                 (eq. 3.34 / 3.35)
_Q_DIAG: dict[tuple[str, str, str, str], tuple[float, ...]] = {
    # table F.5
    ("SIM", "KON", "FULL", "V"): (1e-2, 3e-4, 1e0, 1e-3, 5e-2, 1e-4),
    ("SIM", "KON", "FULL", "S"): (1e-2, 1e-3, 1e0, 1e-3, 5e-2, 1e-4),
    ("SIM", "KON", "ACC", "V"): (1e-3, 1e-6, 1e0, 1e-1, 1e-2, 1e-4),
    ("SIM", "KON", "ACC", "S"): (1e-3, 1e-6, 1e0, 1e-1, 1e-2, 1e-4),
    ("SIM", "KMS", "FULL", "V"): (1e-4, 1e-9, 1e-3, 1e-4, 1e-3, 1e-3),
    ("SIM", "KMS", "FULL", "S"): (1e-4, 1e-9, 1e-3, 1e-4, 1e-3, 1e-3),
    ("SIM", "KMS", "ACC", "V"): (1e-2, 1e-6, 1e-6, 1e-4, 1e-5, 1e-5),
    ("SIM", "KMS", "ACC", "S"): (1e-2, 1e-6, 1e-6, 1e-4, 1e-5, 1e-5),
    ("REAL", "KON", "FULL", "V"): (1e-4, 5e-4, 1e0, 1e-3, 7e-1, 5e-6),
    ("REAL", "KON", "FULL", "S"): (1e-4, 5e-4, 1e0, 3e-4, 7e-1, 1e-5),
    ("REAL", "KON", "ACC", "V"): (1e-3, 1e-6, 1e0, 5e-3, 1e-2, 3e-3),
    ("REAL", "KON", "ACC", "S"): (1e-3, 1e-6, 1e0, 1e-3, 1e-2, 1e-3),
    ("REAL", "KMS", "FULL", "V"): (1e-3, 1e0, 1e0, 1e-2, 1e-1, 1e1),
    ("REAL", "KMS", "FULL", "S"): (1e-3, 1e0, 1e0, 1e-2, 1e-1, 1e1),
    ("REAL", "KMS", "ACC", "V"): (1e-2, 1e0, 1e0, 1e-2, 1e0, 1e0),
    ("REAL", "KMS", "ACC", "S"): (1e-2, 1e0, 1e0, 1e-2, 1e0, 1e0),
}

_R_DIAG: dict[tuple[str, str, str, str], tuple[float, ...]] = {
    # table F.6 (ACC: 4 entries, FULL: 6 entries)
    ("SIM", "KON", "FULL", "V"): (3e-3, 1e-2, 1e0, 7e-1, 1e-3, 5e-2),
    ("SIM", "KON", "FULL", "S"): (1e-3, 5e-2, 1e0, 5e-1, 1e-3, 1e-2),
    ("SIM", "KON", "ACC", "V"): (1e-6, 1e-2, 1e2, 1e1),
    ("SIM", "KON", "ACC", "S"): (1e-6, 1e-2, 1e2, 1e1),
    ("SIM", "KMS", "FULL", "V"): (1e-3, 1e-2, 5e-3, 5e-1, 1e-3, 3e-4),
    ("SIM", "KMS", "FULL", "S"): (1e-3, 1e-2, 2e-3, 5e-1, 1e-3, 3e-4),
    ("SIM", "KMS", "ACC", "V"): (1e-5, 1e-4, 5e-2, 5e-2),
    ("SIM", "KMS", "ACC", "S"): (1e-5, 1e-4, 5e-2, 5e-2),
    ("REAL", "KON", "FULL", "V"): (1e-3, 1e-3, 1e0, 5e-1, 5e-4, 1e-2),
    ("REAL", "KON", "FULL", "S"): (2e-3, 1e-3, 1e0, 5e-1, 5e-4, 1e-2),
    ("REAL", "KON", "ACC", "V"): (1e-6, 1e-1, 5e2, 1e1),
    ("REAL", "KON", "ACC", "S"): (1e-6, 1e-1, 5e2, 1e1),
    ("REAL", "KMS", "FULL", "V"): (1e-5, 1e0, 1e0, 1e-3, 1e-4, 1e-4),
    ("REAL", "KMS", "FULL", "S"): (1e-5, 1e0, 1e0, 1e-3, 1e-4, 1e-4),
    ("REAL", "KMS", "ACC", "V"): (1e-4, 1e-3, 1e2, 1e3),
    ("REAL", "KMS", "ACC", "S"): (1e-4, 1e-3, 1e2, 1e3),
}

_Q_DIAG_IMU: tuple[float, ...] = (1e-8, 1e-12, 1e-12, 3e-5, 3e-6, 3e-6)
_R_DIAG_IMU: tuple[float, ...] = (1e-6, 1e-4, 0.3, 0.3)
"""jaxest's own presets of the IMU measurement model (``meas="IMU"``: the inclination, its
rate and the two COM accelerations of the plane, not in the thesis), the same for both
planes, for simulation and real data alike. R is the sensors' level: an inclination good to
1 mrad, a (notched) gyro to 0.01 rad/s, an accelerometer to 0.55 m/s^2 (noise, the
vibration that the notches leave, the planar model's error). Q says the model is good to
about 0.015 rad/s^2 and 0.9 m/s^2 per 2 ms step in the rates and velocities, and is exact in
the positions and angles given the rates. Chosen on development logs of the 3-D simulator
(README, "Estimates that stay right when the model is wrong"), not on the held-out ones."""

IMU_FORCE_Q = 0.45**2
"""[N^2 per step] The external-force states' random walk under the IMU presets (a likelihood
fit's value on the 3-D simulator's logs; the thesis's ch. 5 proposal has no number)."""

GROUND_Q = 2e-3**2
"""[m^2 per step of swing] The terrain states' random walk while their foot swings."""

GAP_R = 1e-3**2
"""[m^2] The stance-gap rows' noise: the plan's stance timing and the foot's geometry are
good to about a millimetre."""

_P0_DIAG: dict[tuple[str, str], tuple[float, ...]] = {
    # table F.7: depends on the source and the plane only
    ("SIM", "V"): (1e-6, 1e-6, 1e-6, 1e-6, 1e-6, 1e-6),
    ("SIM", "S"): (1e-6, 1e-6, 1e-6, 1e-6, 1e-6, 1e-6),
    ("REAL", "V"): (1e-1, 1e-1, 1e-6, 1e-1, 1e-1, 1e-1),
    ("REAL", "S"): (1e-1, 1e-1, 1e-6, 1e-1, 1e-1, 1e-1),
}


class NoisePreset(NamedTuple):
    """Covariance matrices of one tabulated variant (tables F.5–F.7), all diagonal, float64.

    Q:  (6, 6) process-noise covariance of the discrete-time model (added per filter step,
        eq. 3.20), state order x_i = (phi, z, y|x, dphi, dz, dy|dx).
    R:  (4, 4) for ``meas="ACC"`` (z_acc = (phi, dphi, ddz, ddy|ddx), eq. 3.29) or
        (6, 6) for ``meas="FULL"`` (z_full ~ x, eq. 3.34/3.35).
    P0: (6, 6) initial estimate covariance.
    """

    Q: Array
    R: Array
    P0: Array


def _check(name: str, value: str, allowed: tuple[str, ...]) -> str:
    v = str(value).upper()
    if v not in allowed:
        raise ValueError(f"{name} must be one of {allowed}, got {value!r}")
    return v


def preset(source: Source | str, model: Model, meas: Meas, plane: Plane) -> NoisePreset:
    """Q, R and P0 of tables F.5, F.6, F.7 for one variant (abbreviations of table F.4).

    Args:
        source: ``"SIM"`` (simulation environment) or ``"REAL"`` (real robot).
        model:  ``"KMS"`` (force-sensor model, sec. 2.2) or ``"KON"`` (modelled contact, 2.3).
        meas:   ``"ACC"`` (z_acc, eq. 3.29–3.31) or ``"FULL"`` (z_full, eq. 3.34–3.37); or
                ``"IMU"``, jaxest's measurement model, whose Q and R are jaxest's own
                (:data:`_R_DIAG_IMU`; P0 from table F.7).
        plane:  ``"V"`` (front view, YZ) or ``"S"`` (side view, XZ).

    Returns:
        :class:`NoisePreset` with Q (6, 6), R (4, 4) or (6, 6), P0 (6, 6) as full diagonal
        float64 matrices (case-insensitive arguments).
    """
    s = _check("source", source, ("SIM", "REAL"))
    mo = _check("model", model, ("KMS", "KON"))
    me = _check("meas", meas, ("ACC", "FULL", "IMU"))
    p = _check("plane", plane, ("V", "S"))
    if me == "IMU":
        q, r = _Q_DIAG_IMU, _R_DIAG_IMU
    else:
        q, r = _Q_DIAG[(s, mo, me, p)], _R_DIAG[(s, mo, me, p)]
    return jax.device_put(NoisePreset(  # built on the host: eager jax compiles per op
        Q=np.diag(np.asarray(q, dtype=np.float64)),
        R=np.diag(np.asarray(r, dtype=np.float64)),
        P0=np.diag(np.asarray(_P0_DIAG[(s, p)], dtype=np.float64)),
    ))


# ----------------------------------------------------------------------------------------------
# Eq. F.1 / F.2: initial states
# ----------------------------------------------------------------------------------------------
_X0_SIM = {
    # eq. F.1: (phi [rad], z [m], y|x [m], dphi [rad/s], dz [m/s], dy|dx [m/s])
    "V": (0.0, 0.020, 0.137, 0.0, 0.0, 0.0),
    "S": (0.0, 0.020, -0.045, 0.0, 0.0, 0.0),
}
_Z0_REAL = -0.235  # eq. F.2: z_V0 = z_S0 = -0.235 m; y_V0 = x_S0 = 0 m; dz = dy|dx = 0 m/s


def initial_state(
    source: Source,
    plane: Plane,
    phi_ims0: Array | None = None,
    dphi_ims0: Array | None = None,
) -> Array:
    """Initial state x_i0 of eq. F.1 (SIM) or F.2 (REAL), shape (6,), float64.

    x_i = (phi_i [rad], z_i [m], y_V|x_S [m], dphi_i [rad/s], dz_i [m/s], dy_V|dx_S [m/s]).

    * SIM (eq. F.1): constants, V = (0, 0.020, 0.137, 0, 0, 0), S = (0, 0.020, -0.045, 0, 0, 0).
    * REAL (eq. F.2): (phi_iIMS,0, -0.235, 0, dphi_iIMS,0, 0, 0) with the first measured plane
      inclination ``phi_ims0`` (eq. E.1/E.2) and rate ``dphi_ims0`` (eq. E.3/E.4). The thesis
      prints the fourth entry without the time derivative dot (see module note 2); we use the
      measured rate. Both are required for REAL.
    """
    s = _check("source", source, ("SIM", "REAL"))
    p = _check("plane", plane, ("V", "S"))
    if s == "SIM":
        return jnp.asarray(_X0_SIM[p], dtype=jnp.float64)
    if phi_ims0 is None or dphi_ims0 is None:
        raise ValueError("initial_state('REAL', ...) needs phi_ims0 and dphi_ims0 (eq. F.2)")
    phi0 = jnp.asarray(phi_ims0, dtype=jnp.float64)
    dphi0 = jnp.asarray(dphi_ims0, dtype=jnp.float64)
    zero = jnp.zeros_like(phi0)
    return jnp.stack([phi0, zero + _Z0_REAL, zero, dphi0, zero, zero], axis=-1)


# ----------------------------------------------------------------------------------------------
# Log metadata (LOG_FORMAT.md, "jaxest.robot")
# ----------------------------------------------------------------------------------------------
def robot_params(robot: Mapping[str, float] | None = None) -> RobotParams:
    """Robot parameters from a ``jaxest.robot`` record as :attr:`jaxest.io.Log.robot` holds
    it (floats keyed as in LOG_FORMAT.md: mass, theta_V, theta_S, g, b1, b2, l1, l2, u, v, w;
    the reader has checked them). A key it lacks takes LOLA's value of table F.1
    (:data:`jaxest.schema.LOLA_ROBOT`); keys beyond F.1's (the contact law's) are ignored."""
    robot = robot or {}
    return RobotParams(**{field: _f(robot.get(key, schema.LOLA_ROBOT[key]))
                          for key, field in _METADATA_KEYS.items()})
