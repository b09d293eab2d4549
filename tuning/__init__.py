"""Fitting noise covariances (and P0, selected model parameters) through the differentiable
filter, by gradient descent with optax over many logs in parallel.

* :mod:`tuning.params` — unconstrained parameterisations (log-diagonal, Cholesky, per plane,
  bounds, frozen entries) mapping ``theta`` to ``(Noise, params)``;
* :mod:`tuning.objectives` — ``objective(theta, batch) -> scalar``: innovation NLL, truth RMSE
  and NEES calibration, the rotation-rate smoothness/lag composite; optional
  rematerialisation;
* :mod:`tuning.biped` — the thesis's estimator's side: per-plane Q/R layout, the model
  parameters that can be fitted, the gyro-rate objective (everything else is generic);
* :mod:`tuning.fit` — any optax optimizer (default: Adam with warmup + decay and clipping),
  minibatches, validation, early stopping, checkpoint/resume;
* :mod:`tuning.linearized` — the filter's affine stand-in along one run, for cheap
  gradients (``jaxest tune --gradient linearized``);
* :mod:`tuning.output` — what a fit writes into the tuned-parameter file (:mod:`jaxest.tuned`);
* :mod:`tuning.cli` — :func:`tune_command` with :class:`TuneOptions`, the ``jaxest tune``
  job (the same options object for the command line, Python and the study).
"""

import jaxest  # noqa: F401  (float64)
from tuning.fit import FitConfig, FitResult, fit, make_optimizer, minibatch_indices, schedule
from tuning.objectives import (
    Batch,
    Problem,
    make_batch,
    nees_objective,
    nll_objective,
    rate_objective,
    relative_rmse_objective,
    rmse_objective,
    scan_filter,
    truth_objective,
    valid_mask,
)
from jaxest.tuned import read as read_params
from tuning.output import save_params
from tuning.params import Bounds, CovParam, Parameterization, Theta, covariance, parameterization
from tuning.biped import (
    BIPED_MODEL_PATHS,
    biped_parameterization,
    biped_rate_objective,
)
from tuning.cli import TuneOptions, tune_command

__all__ = [
    "BIPED_MODEL_PATHS", "Batch", "Bounds", "CovParam", "FitConfig", "FitResult",
    "Parameterization", "Problem", "Theta", "biped_parameterization", "biped_rate_objective",
    "covariance", "fit", "make_batch", "make_optimizer", "minibatch_indices",
    "nees_objective", "nll_objective", "parameterization",
    "rate_objective", "read_params", "relative_rmse_objective", "rmse_objective",
    "TuneOptions", "save_params", "scan_filter", "schedule", "truth_objective",
    "tune_command", "valid_mask",
]
