"""Fitting noise covariances (and more) through the differentiable filter.

This package grows with the tuning issue; what is here is the log-scale diagonal
parameterisation and the innovation negative log-likelihood, the pieces every tuner needs.
"""

import jaxest  # noqa: F401  (float64)
from tuning.objectives import negative_log_likelihood
from tuning.params import DiagonalNoise, diagonal_from_noise

__all__ = ["DiagonalNoise", "diagonal_from_noise", "negative_log_likelihood"]
