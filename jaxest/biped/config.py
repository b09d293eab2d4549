"""The biped estimator's static configuration and its parameters: :class:`EstimatorConfig`
with the named estimators (:data:`ESTIMATORS`) and their JSON form, the differentiable
:class:`EstimatorParams` with their presets (:func:`default_params`, :func:`noise_preset`)
and the prior (:func:`initial_belief`). The model they configure is
:mod:`jaxest.biped.estimator`.

Variants (all static, in :class:`EstimatorConfig`; the default estimator's values in
brackets where they differ from the thesis's):

* ``model``: ``"KON"`` modelled contact (sec. 2.3, the thesis's choice) or ``"KMS"`` measured
  ankle wrenches (sec. 2.2).
* ``meas``: ``"FULL"`` (eq. 3.34-3.37: angles, rates and IMU accelerations integrated with the
  trapezoidal rule from the last estimate; Z = I), ``"ACC"`` (eq. 3.29-3.31: angles, rates and
  the accelerations of T's origin; Z from autodiff of f) or [``"IMU"``]: the inclinations,
  rates and the COM accelerations the accelerometer measures, predicted by the model with
  every term of eq. B.15/B.35; nothing depends on the previous estimate.
* ``theta``: the theta method of the transition (eq. 2.14-2.19, :mod:`jaxest.core.theta`).
  Default implicit Euler with Newton: the contact law's friction mode has
  lambda = -3.5e4 1/s in stance, so explicit Euler (the thesis's table F.3 choice) multiplies
  that mode by |1 + dt lambda| = 69 per 2 ms step in the prediction and in P.
* ``imu_mode``: ``"hold"`` (the thesis: the 200 Hz IMU sample is re-used at every 500 Hz step)
  or ``"mask"`` (each sample is used once; steps without one are pure predictions).
* ``acc_evaluation`` (ACC only): ``"predicted"`` (exact EKF) or ``"previous"`` (the thesis's
  time-saving approximation eq. 3.32/3.33: value and Jacobian of z_acc taken at the previous
  estimate).
* ``imu_approximation``: ``"full"`` rotation or the thesis's yaw-only rotation of appendix E.
* ``switch_tilt``: also rotate the inclinations (phi_V, phi_S) and their rates at a stance
  switch with yaw (the thesis transforms positions and velocities only).
* ``external_force``: the thesis's proposed extension (ch. 5): an unknown horizontal force at
  the COM, ``(F_y, F_x)`` in I, as a random-walk state.
* ``reset``: automatic reset of x and P to the prior when the estimated COM height leaves the
  band ``planned height +- reset_tolerance`` (floating, or sinking into the ground).
* ``imu_notch``: ``None`` (the thesis) or [a :class:`~jaxest.core.notch.NotchConfig`]: the
  structure's resonances are removed from the gyro and accelerometer samples by causal
  notches before the filter sees them (found per log, or at fixed frequencies).
* ``switch_height`` [True]: at a stance switch also move the heights by the shift's vertical
  part and the vertical velocities by the tilt rates times the shift
  (:func:`~jaxest.biped.estimator.stance_switch`).
* ``terrain`` [True]: the ground height under each foot as a state, a random walk while its
  foot swings (``swing_height``: the planned foot height of a full swing) that relaxes to the
  floor in the air (``ground_relax`` [s]), with the stance-gap rows
  (:func:`~jaxest.biped.estimator.stance_gaps`).
* ``floor_relax`` [1.0 s], ``floor_scale`` [2 mm]: a standing foot's ground is pulled back
  to the floor (the plan's ground) over ``floor_relax``, by a pull that gives way with the
  offset, ``-(g / floor_relax) exp(-g^2 / (2 floor_scale^2))``: it holds a flat floor against
  the small error each foothold adds (on long logs the height settled 0.7 mm low without it)
  and leaves a real step alone (at 4 cm the pull is exp(-200)); None: no pull (files written
  before it, which lack the key).
* ``ft_stance`` [0.015]: where the log has force sensors (``/ft/right``, ``/ft/left``), a
  foot's stance-gap rows are measured while its sensor's normal force exceeds the sensor's
  offset by this fraction of the robot's weight or 5 noise sigmas, whichever is larger
  (:func:`~jaxest.biped.steps.sensed_stance`), instead of during the plan's stance: a foot
  that lands late (a pushed robot still falls) or early is measured on the ground when it is
  there. None, or a log without force sensors: the plan's stance.
* ``sole``: where a plane's contact points (edges of the sole seen along the other axis) meet
  the ground. ``"node"`` (the thesis): at the node points' height, blind to the other plane's
  tilt; ``"centre"``: at the sole's centre line, moved by the other plane's tilt; [``"corners"``]:
  each edge as its two corners (heel and toe, or the sole's two sides), each moved by the other
  plane's tilt and foot angle and carrying its own contact law, summed (the estimator's
  ``_sole_heights``).
* ``pads_per_point`` [1]: the contact law's stiffness and damping are table F.2's times this
  (per corner with ``sole="corners"``; ``"centre"`` was used with 2, the two corners one
  centre point stands for).
* ``settled_prior`` [True]: the prior's heights at the contact's static penetration.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, Literal, NamedTuple

import jax
import numpy as np

import jaxest  # noqa: F401  (float64)
from jaxest.biped import contact as _contact
from jaxest.biped import params as bparams
from jaxest.biped.params import BipedParams
from jaxest.core.notch import NotchConfig
from jaxest.core.theta import ThetaConfig
from jaxest.core.types import Array, Gaussian, Noise, Steps

N_PLANE = 6
N_BASE = 12


@dataclasses.dataclass(frozen=True)
class EstimatorConfig:
    """Static choices of the estimator (see the module docstring).

    ``EstimatorConfig()`` is jaxest's default estimator (``ESTIMATORS["robust"]``);
    ``EstimatorConfig.thesis()`` is the thesis's own configuration (KON, z_full, the thesis's
    IMU hold, none of the extensions), which reproduces its findings. Both take overrides.
    """

    model: Literal["KON", "KMS"] = "KON"
    meas: Literal["FULL", "ACC", "IMU"] = "IMU"
    theta: ThetaConfig = ThetaConfig(theta=1.0, solver="newton", tol=1e-9, max_iter=20)
    imu_mode: Literal["hold", "mask"] = "hold"
    acc_evaluation: Literal["predicted", "previous"] = "predicted"
    imu_approximation: Literal["full", "thesis"] = "full"
    switch_tilt: bool = True
    exact_friction: bool = False
    external_force: bool = True
    reset: bool = False
    reset_tolerance: float = 0.1
    imu_notch: NotchConfig | None = NotchConfig()
    switch_height: bool = True
    terrain: bool = True
    swing_height: float = 0.005
    ground_relax: float = 0.1
    floor_relax: float | None = 1.0
    floor_scale: float = 2e-3
    ft_stance: float | None = 0.015
    sole: Literal["node", "centre", "corners"] = "corners"
    pads_per_point: float = 1.0
    settled_prior: bool = True

    @classmethod
    def thesis(cls, **overrides: Any) -> "EstimatorConfig":
        """The thesis's estimator (sec. 3.2/3.3): KON, z_full, the IMU sample held at every
        step, table F.2's contact law per planar point, no notch, none of jaxest's
        extensions; with ``overrides`` (e.g. ``meas="ACC"``)."""
        base: dict[str, Any] = dict(meas="FULL", external_force=False, imu_notch=None,
                                    switch_height=False, terrain=False, sole="node",
                                    pads_per_point=1.0, settled_prior=False, ft_stance=None,
                                    theta=cls.theta._replace(confirm=True))
        base.update(overrides)
        return cls(**base)

    def __post_init__(self) -> None:
        if self.model not in ("KON", "KMS"):
            raise ValueError(f"model must be 'KON' or 'KMS', got {self.model!r}")
        if self.meas not in ("FULL", "ACC", "IMU"):
            raise ValueError(f"meas must be 'FULL', 'ACC' or 'IMU', got {self.meas!r}")
        if self.imu_mode not in ("hold", "mask"):
            raise ValueError(f"imu_mode must be 'hold' or 'mask', got {self.imu_mode!r}")
        if self.sole not in ("node", "centre", "corners"):
            raise ValueError(f"sole must be 'node', 'centre' or 'corners', got {self.sole!r}")
        if self.model == "KMS" and (self.terrain or self.sole != "node"):
            raise ValueError("terrain and sole model the ground contact: they need "
                             "model='KON' (KMS is driven by the measured wrenches)")

    @property
    def n(self) -> int:
        """State dimension: 12, plus 2 with the external-force extension, plus 2 with the
        terrain states."""
        return N_BASE + (2 if self.external_force else 0) + (2 if self.terrain else 0)

    @property
    def m(self) -> int:
        """Measurement dimension: 12 (FULL) or 8 (ACC, IMU), plus 4 with ``terrain`` (the
        stance feet's gaps, :func:`~jaxest.biped.estimator.stance_gaps`)."""
        return (12 if self.meas == "FULL" else 8) + (4 if self.terrain else 0)

    @property
    def force_index(self) -> int | None:
        """Index of F_y (F_x follows) in the state, or None."""
        return N_BASE if self.external_force else None

    @property
    def ground_index(self) -> int | None:
        """Index of the right foot's ground height (the left foot's follows), or None."""
        return N_BASE + (2 if self.external_force else 0) if self.terrain else None


ESTIMATORS: dict[str, EstimatorConfig] = {
    "robust": EstimatorConfig(),
    "thesis": EstimatorConfig.thesis(),
}
"""The named estimators (``jaxest filter --estimator NAME``): ``robust`` is jaxest's default,
``thesis`` the thesis's own configuration."""


def config_to_dict(config: EstimatorConfig) -> dict:
    """Every field of ``config`` as JSON-ready values (``theta`` and ``imu_notch`` as dicts,
    ``imu_notch`` None when off), with ``"estimator"``: the name of the named estimator it
    equals, else the one it was derived from ("robust" or "thesis", by ``meas``)."""
    out = {}
    for f in dataclasses.fields(config):
        v = getattr(config, f.name)
        if hasattr(v, "_asdict"):  # ThetaConfig
            v = dict(v._asdict())
        elif dataclasses.is_dataclass(v):  # NotchConfig
            assert not isinstance(v, type)  # a field's value: an instance
            v = {k: list(x) if isinstance(x, tuple) else x
                 for k, x in dataclasses.asdict(v).items()}
        out[f.name] = v
    name = next((k for k, c in ESTIMATORS.items() if c == config),
                "robust" if config.meas == "IMU" else "thesis")
    return {"estimator": name, **out}


def config_from_dict(d: dict) -> EstimatorConfig:
    """The configuration :func:`config_to_dict` wrote. Fields it does not name keep the value
    of its ``"estimator"``; without that key (files written before jaxest's own estimator),
    the thesis's. Older spellings are read too: ``theta`` as the theta-method parameter (with
    ``solver``), ``imu_notch`` as the command line's ``off``/``auto``/frequencies,
    ``sole_centre`` (true: ``sole="centre"``, false: ``"node"``), a file with ``terrain`` but
    no ``floor_relax`` (or ``ft_stance``) as written before that pull (or that stance):
    None; other keys (``n``, ``m``,
    ``source``) are ignored."""
    from jaxest.core.notch import parse_notch

    base = ESTIMATORS.get(d.get("estimator", "thesis"))
    if base is None:
        raise ValueError(f"unknown estimator {d['estimator']!r}; known: {', '.join(ESTIMATORS)}")
    kw: dict[str, Any] = {}
    if "sole_centre" in d and "sole" not in d:  # files written before ``sole``
        kw["sole"] = "centre" if d["sole_centre"] else "node"
    if "terrain" in d and "floor_relax" not in d:  # written before the floor's pull
        kw["floor_relax"] = None
    if "terrain" in d and "ft_stance" not in d:  # written before the force-sensed stance
        kw["ft_stance"] = None
    for f in dataclasses.fields(EstimatorConfig):
        if f.name not in d:
            continue
        v = d[f.name]
        if f.name == "theta":
            if isinstance(v, dict):  # fields a file lacks (written before them): base's
                v = base.theta._replace(**v)
            else:
                v = base.theta._replace(theta=float(v), solver=d.get("solver", base.theta.solver))
        elif f.name == "imu_notch":
            if isinstance(v, dict):
                notch: dict[str, Any] = {k: tuple(x) if isinstance(x, list) else x
                                         for k, x in v.items()}
                v = NotchConfig(**notch)
            elif isinstance(v, str):
                v = parse_notch(v)
        kw[f.name] = v
    return dataclasses.replace(base, **kw)


class EstimatorParams(NamedTuple):
    """The differentiable numbers of the estimator (a PyTree).

    biped: robot and contact parameters (tables F.1, F.2).
    gamma: () weighting of the two planes' vertical accelerations and COM heights (E.8, 3.42).
    x0:    (n,) state the reset extension restarts from; P0: (n, n) its covariance.
    """

    biped: BipedParams
    gamma: Array
    x0: Array
    P0: Array


# --------------------------------------------------------------------------- presets
def noise_preset(source: str, config: EstimatorConfig, *, force_std: float | None = None
                 ) -> Noise:
    """Q and R of both planes for the configured variant: the thesis's tables F.5/F.6 for
    z_full and z_acc, jaxest's own for the IMU measurement model (:func:`params.preset
    <jaxest.biped.params.preset>`).

    Extension blocks: the external-force states a random walk of ``force_std`` [N] per step
    (default: 20 N with the thesis's tables, :data:`~jaxest.biped.params.IMU_FORCE_Q` with
    jaxest's); the terrain states :data:`~jaxest.biped.params.GROUND_Q` per step of swing,
    their stance-gap rows :data:`~jaxest.biped.params.GAP_R`.
    """
    pv = bparams.preset(source, config.model, config.meas, "V")
    ps = bparams.preset(source, config.model, config.meas, "S")
    Q = [pv.Q, ps.Q]
    R = [pv.R, ps.R]
    if config.external_force:
        fq = (bparams.IMU_FORCE_Q if config.meas == "IMU" else 20.0**2) if force_std is None \
            else force_std**2
        Q.append(np.eye(2) * fq)
    if config.terrain:
        Q.append(np.eye(2) * bparams.GROUND_Q)
        R.append(np.eye(4) * bparams.GAP_R)
    return jax.device_put(Noise(_block_diag(*Q), _block_diag(*R)))


def _block_diag(*blocks: Any) -> np.ndarray:
    """The block-diagonal matrix of square host matrices (numpy: these are constants, and
    eager jax would run a small compiled program for each)."""
    mats = [np.asarray(b, np.float64) for b in blocks]
    n = sum(b.shape[0] for b in mats)
    out = np.zeros((n, n))
    i = 0
    for b in mats:
        out[i:i + b.shape[0], i:i + b.shape[0]] = b
        i += b.shape[0]
    return out


@functools.partial(jax.jit, static_argnums=1)
def _settled_height(biped: BipedParams, contacts: int) -> Array:
    """The contact's static penetration [m] with the weight on both feet's ``contacts``
    contact laws (4 points, or their 8 corners)."""
    return _contact.static_penetration(biped.robot.m * biped.robot.g / contacts, biped.contact)


def default_params(
    source: str = "SIM",
    config: EstimatorConfig = EstimatorConfig(),
    biped: BipedParams = bparams.DEFAULT,
    *,
    force_std0: float = 50.0,
    ground_std0: float = 1e-3,
) -> EstimatorParams:
    """Parameters with the thesis's values: tables F.1-F.3 and P0 of table F.7.

    The contact law's stiffness and damping are table F.2's times ``config.pads_per_point``
    (the pads one planar contact point stands for). ``x0`` is the prior's mean and the reset
    target (inclinations and rates are replaced by the measurement): zero offsets of T in
    I; with ``config.settled_prior`` its heights are the contact's static penetration with
    the weight on both feet (the model at rest), so that the filter does not start with a
    fall onto the springs.
    """
    pv = bparams.preset(source, config.model, config.meas, "V")
    ps = bparams.preset(source, config.model, config.meas, "S")
    blocks = [pv.P0, ps.P0]
    if config.external_force:
        blocks.append(np.eye(2) * force_std0**2)
    if config.terrain:
        blocks.append(np.eye(2) * ground_std0**2)
    if config.pads_per_point != 1.0:
        c = biped.contact
        biped = biped._replace(contact=c._replace(c_cont=c.c_cont * config.pads_per_point,
                                                  d_cont=c.d_cont * config.pads_per_point))
    x0 = np.zeros(config.n)
    if config.settled_prior and config.model == "KON":
        x0[[1, 7]] = _settled_height(biped, 8 if config.sole == "corners" else 4)
    return EstimatorParams(
        biped=biped,
        gamma=jax.device_put(np.float64(bparams.FILTER.gamma)),
        x0=jax.device_put(x0),
        P0=jax.device_put(_block_diag(*blocks)),
    )


def initial_belief(params: EstimatorParams, steps: Steps) -> Gaussian:
    """Prior at step 0: the first IMU inclinations and rates, zero offsets (T at I's origin,
    on the ground), and the preset P0 (the thesis's eq. F.2 pattern with z = 0)."""
    imu = steps.u.imu
    x0 = params.x0.at[0].set(imu.phi[0, 0]).at[6].set(imu.phi[0, 1])
    x0 = x0.at[3].set(imu.dphi[0, 0]).at[9].set(imu.dphi[0, 1])
    return Gaussian(x0, params.P0)
