"""The estimator core: a generic, differentiable EKF over PyTrees.

Building blocks (``predict``, ``update``, ``step``) and whole-log functions (``filter``,
``sqrt_filter``, ``batch_filter``, ``rts_smoother``) are pure functions; see the README's API
quick-start.
"""

from jaxest.core.data import make_steps, sample_and_hold, stack_steps
from jaxest.core.diagnostics import (
    nees,
    nis,
    observability_matrix,
    observability_rank,
    trace_cov,
)
from jaxest.core.ekf import batch_filter, filter, predict, step, symmetrize, update
from jaxest.core.model import StateSpaceModel, linearize
from jaxest.core.smoother import rts_smoother
from jaxest.core.sqrt import sqrt_filter, sqrt_predict, sqrt_update
from jaxest.core.theta import ThetaConfig, ThetaInfo, discretize, theta_step
from jaxest.core.types import (
    FilterResult,
    Gaussian,
    Linearization,
    Noise,
    SmootherResult,
    SqrtGaussian,
    StepOutput,
    Steps,
)

__all__ = [
    "FilterResult", "Gaussian", "Linearization", "Noise", "SmootherResult", "SqrtGaussian",
    "StateSpaceModel", "StepOutput", "Steps", "ThetaConfig", "ThetaInfo", "batch_filter",
    "discretize", "filter", "linearize", "make_steps", "nees", "nis", "observability_matrix",
    "observability_rank", "predict", "rts_smoother", "sample_and_hold", "sqrt_filter",
    "sqrt_predict", "sqrt_update", "stack_steps", "step", "symmetrize", "theta_step",
    "trace_cov", "update",
]
