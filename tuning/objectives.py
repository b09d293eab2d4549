"""Objectives for tuning. Each is a plain function of the parameters being fitted."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxest.core import ekf
from jaxest.core.model import StateSpaceModel
from jaxest.core.types import Array, Gaussian, PyTree, Steps
from tuning.params import DiagonalNoise


def negative_log_likelihood(
    noise_params: DiagonalNoise,
    model: StateSpaceModel,
    params: PyTree,
    init: Gaussian,
    steps: Steps,
) -> Array:
    """Innovation negative log-likelihood per observed measurement, averaged over a batch.

    ``init`` and ``steps`` carry a leading batch axis B (padded logs are fine: masked rows
    add nothing). Needs no ground truth, so it works on real logs. Returns a scalar:
    ``-sum(loglik) / sum(num_observed)``.
    """
    res = jax.vmap(ekf.filter, in_axes=(None, None, None, 0, 0))(
        model, params, noise_params.noise(), init, steps
    )
    return -jnp.sum(res.log_likelihood) / jnp.maximum(jnp.sum(res.num_observed), 1)
