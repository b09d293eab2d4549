"""Unconstrained parameterisations of noise covariances for gradient descent."""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from jaxest.core.types import Array, Noise


class DiagonalNoise(NamedTuple):
    """Diagonal Q and R through their natural logarithms: any real vector is valid.

    log_q: (nw,) log of the diagonal of Q; log_r: (nv,) log of the diagonal of R.
    """

    log_q: Array
    log_r: Array

    def noise(self) -> Noise:
        """The covariances ``Noise(diag(exp(log_q)), diag(exp(log_r)))``."""
        return Noise(jnp.diag(jnp.exp(self.log_q)), jnp.diag(jnp.exp(self.log_r)))


def diagonal_from_noise(noise: Noise) -> DiagonalNoise:
    """The log-diagonal parameters of given (diagonal) covariances."""
    return DiagonalNoise(jnp.log(jnp.diagonal(noise.Q)), jnp.log(jnp.diagonal(noise.R)))
