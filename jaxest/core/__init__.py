"""The estimator core: a generic, differentiable EKF over PyTrees.

Building blocks (``predict``, ``update``, ``step``) and whole-log functions (``filter``,
``sqrt_filter``, ``batch_filter``, ``rts_smoother``, and the parallel-in-time
``parallel_filter``, ``parallel_smoother``, ``iterated_parallel_smoother``) are pure functions;
see the README's API quick-start.
"""

from jaxest.core.data import make_steps, sample_and_hold, stack_steps
from jaxest.core.diagnostics import (
    nees,
    nis,
    observability_matrix,
    observability_rank,
    trace_cov,
)
from jaxest.core.ekf import filter, predict, step, symmetrize, update
from jaxest.core.lanes import batch_filter
from jaxest.core.model import StateSpaceModel, linearize
from jaxest.core.parallel import (
    AffineModel,
    affine_model,
    iterated_parallel_smoother,
    parallel_filter,
    parallel_smoother,
)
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
    "AffineModel", "FilterResult", "Gaussian", "Linearization", "Noise", "SmootherResult",
    "SqrtGaussian", "StateSpaceModel", "StepOutput", "Steps", "ThetaConfig", "ThetaInfo",
    "affine_model", "batch_filter", "discretize", "filter", "iterated_parallel_smoother",
    "linearize", "make_steps", "nees", "nis", "observability_matrix", "observability_rank",
    "parallel_filter", "parallel_smoother", "predict", "rts_smoother", "sample_and_hold",
    "sqrt_filter", "sqrt_predict", "sqrt_update", "stack_steps", "step", "symmetrize",
    "theta_step", "trace_cov", "update",
]
