"""The biped's side of tuning: what of :mod:`jaxest.biped.estimator` can be fitted and how.

The rest of the package is generic (any :class:`~jaxest.core.model.StateSpaceModel`); this
module maps it onto the thesis's estimator: the per-plane block layout of Q and R
(:func:`biped_parameterization`), the short names of the model parameters that can be
fitted as multipliers (:data:`BIPED_MODEL_PATHS`), and the rotation-rate objective on the
biped's gyro rates (:func:`biped_rate_objective`).
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import jax.numpy as jnp

from jaxest.core.paths import get_path
from jaxest.core.types import Array, Noise, Steps
from tuning.objectives import Objective, Problem, rate_objective
from tuning.params import Bounds, Parameterization, covariance, parameterization

BIPED_MODEL_PATHS: dict[str, str] = {
    "c_cont": "biped.contact.c_cont",  # contact stiffness [N/m]
    "d_cont": "biped.contact.d_cont",  # contact damping [N s/m]
    "mu0": "biped.contact.mu0",  # friction coefficient [-]
    "m": "biped.robot.m",  # robot mass [kg]
    "theta_V": "biped.robot.theta_V",  # inertia about x [kg m^2]
    "theta_S": "biped.robot.theta_S",  # inertia about y [kg m^2]
    "gamma": "gamma",  # weighting of the planes' vertical quantities [-]
}
"""Short names of :class:`~jaxest.biped.estimator.EstimatorParams` leaves that can be fitted."""


def plane_layout(config: Any, share_planes: bool, dim: int, half: int
                 ) -> tuple[list[int], list[int]]:
    """Blocks and groups of a biped covariance of dimension ``dim`` whose planes have
    ``half`` entries each: (V, S[, the rest: force, terrain, constraint rows])."""
    if dim == 2 * half:
        blocks = [half, half]
    else:
        blocks = [half, half, dim - 2 * half]
    groups = [0, 0 if share_planes else 1] + ([2] if len(blocks) == 3 else [])
    return blocks, groups


def biped_parameterization(
    config: Any,
    noise0: Noise,
    params0: Any | None = None,
    *,
    kind: str = "diag",
    share_planes: bool = False,
    fit_P0: bool = False,
    model_params: Sequence[str] | Mapping[str, str] = (),
    q_bounds: Bounds | None = None,
    r_bounds: Bounds | None = None,
    p0_bounds: Bounds | None = None,
    model_bounds: Mapping[str, Bounds] | None = None,
    frozen_q: Array | None = None,
    frozen_r: Array | None = None,
) -> Parameterization:
    """The parameterisation for :mod:`jaxest.biped.estimator` with ``config``.

    Q (n, n) and R (m, m) are block-diagonal over the V and S planes (and the external-force
    block if configured); ``share_planes=True`` fits one block for both planes (the initial
    value is the geometric mean of the two presets). ``kind``: "diag" or "cholesky" (per
    block). ``fit_P0`` fits diag(P0) (``params0.P0`` is the initial value, written into
    ``EstimatorParams.P0``). ``model_params``: short names of :data:`BIPED_MODEL_PATHS` (or
    ``{name: path}``) fitted as multipliers.
    """
    n, m = noise0.Q.shape[0], noise0.R.shape[0]
    qb, qg = plane_layout(config, share_planes, n, 6)
    rb, rg = plane_layout(config, share_planes, m, 6 if config.meas == "FULL" else 4)
    q = covariance(noise0.Q, kind=kind, blocks=qb, groups=qg, bounds=q_bounds, frozen=frozen_q)
    r = covariance(noise0.R, kind=kind, blocks=rb, groups=rg, bounds=r_bounds, frozen=frozen_r)
    p0 = None
    if fit_P0:
        if params0 is None:
            raise ValueError("fit_P0 needs params0 (its P0 is the initial value)")
        P0 = jnp.asarray(params0.P0)
        P0 = P0.reshape((-1,) + P0.shape[-2:])[0]
        p0 = covariance(P0, kind="diag", blocks=qb, groups=qg, bounds=p0_bounds)
    if isinstance(model_params, Mapping):
        paths = dict(model_params)
    else:
        paths = {k: BIPED_MODEL_PATHS.get(k, k) for k in model_params}
    if params0 is not None:
        for name, path in paths.items():
            try:
                get_path(params0, path)
            except ValueError:
                raise ValueError(f"unknown model parameter {name!r}; fit one of "
                                 f"{', '.join(BIPED_MODEL_PATHS)} or a dotted path into "
                                 "EstimatorParams") from None
    return parameterization(noise0, q=q, r=r, p0=p0, p0_path="P0" if fit_P0 else None,
                            model_params=paths, model_bounds=model_bounds)


def biped_measured_rate(steps: Steps) -> Array:
    """(T, 2) the measured inclination rates (dphi_VIMS, dphi_SIMS) of biped Steps [rad/s]."""
    return steps.u.imu.dphi


BIPED_RATE_STATES = (3, 9)
"""Indices of dphi_V and dphi_S in the biped state."""


def biped_rate_objective(problem: Problem, **options: Any) -> Objective:
    """:func:`tuning.objectives.rate_objective` on the biped's inclination rates: the filtered
    dphi_V, dphi_S against the gyro's (``options``: tau_steps, roughness_weight, lag_weight,
    remat_chunk)."""
    return rate_objective(problem, rate_states=BIPED_RATE_STATES,
                          measured_rate=biped_measured_rate, **options)
