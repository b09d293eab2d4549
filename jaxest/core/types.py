"""PyTree containers shared by the filter, the smoother and the diagnostics.

All containers are ``NamedTuple``s, so they are JAX PyTrees: they pass through ``jit``,
``vmap``, ``lax.scan`` and ``grad`` unchanged. Shapes below are for one log; a batch of logs
adds a leading axis ``B`` to every leaf (``vmap``), a whole log a time axis ``T``.

Symbols: ``n`` state dimension, ``m`` measurement dimension, ``nw`` process-noise dimension
(``nw = n`` for additive noise), ``nv`` measurement-noise dimension (``nv = m`` additive).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax.numpy as jnp

Array = Any  # a jax.Array (or anything jnp.asarray accepts)
PyTree = Any


class Gaussian(NamedTuple):
    """A Gaussian belief ``N(mean, cov)``.

    mean: (n,) state estimate, in the model's state units.
    cov:  (n, n) covariance, symmetric positive definite.
    """

    mean: Array
    cov: Array


class SqrtGaussian(NamedTuple):
    """A Gaussian stored by a square root of its covariance: ``cov = chol @ chol.T``.

    mean: (n,)
    chol: (n, n) lower-triangular factor (diagonal entries may carry either sign).
    """

    mean: Array
    chol: Array


class Noise(NamedTuple):
    """Noise covariances of eq. 3.5: ``w ~ N(0, Q)``, ``v ~ N(0, R)``.

    Q: (nw, nw) process-noise covariance, per filter step (discrete time).
    R: (nv, nv) measurement-noise covariance.
    """

    Q: Array
    R: Array


class Steps(NamedTuple):
    """Everything the filter scans over, one row per filter step ``k = 1..T``.

    Row ``k`` first drives the prediction from step ``k-1`` into step ``k`` (its ``u`` is the
    thesis's ``u_{k-1}``, held over the interval, eq. 2.16) and then supplies the measurement
    ``z_k`` of step ``k``. The prior passed to the filter describes the state at step 0, at
    time ``t[0] - dt[0]``.

    z:    (T, m) measurements; entries where ``mask`` is False (or that are not finite) are
          ignored, whatever they hold.
    mask: (T, m) bool, True where a fresh sample of that component arrived at that step.
          A row of all False makes the step a pure prediction, exactly.
    u:    PyTree whose leaves have a leading axis T: inputs known at the step (plan data,
          measured wrenches, ...), passed to both the transition and the measurement function.
    t:    (T,) time of step k [s].
    dt:   (T,) t_k - t_{k-1} [s], the length of the prediction interval into step k.
    """

    z: Array
    mask: Array
    u: PyTree
    t: Array
    dt: Array


class StepOutput(NamedTuple):
    """Per-step by-products of one filter step (stacked over T by :func:`filter`).

    predicted:        Gaussian of x_k given z_1..z_{k-1}.
    transition_jacobian: (n, n) A_k of eq. 3.19 (used by the smoother).
    innovation:       (m,) z_k - h(x_pred), zero where masked.
    innovation_cov:   (m, m) S_k = Z P Z^T + V R V^T; rows/columns of masked components hold
                      the identity (they carry no information).
    log_likelihood:   () log N(innovation; 0, S_k) over the observed components only.
    num_observed:     () number of observed components at this step.
    aux:              whatever the model's transition returned as auxiliary output (or None).
    reset:            () bool, the model's reset hook replaced the previous posterior.
    """

    predicted: Gaussian
    transition_jacobian: Array
    innovation: Array
    innovation_cov: Array
    log_likelihood: Array
    num_observed: Array
    aux: PyTree
    reset: Array


class FilterResult(NamedTuple):
    """Output of :func:`jaxest.core.filter` over a whole log (leading axis T on every leaf).

    filtered:   Gaussian with mean (T, n) and cov (T, n, n): x_k given z_1..z_k.
    predicted:  Gaussian with mean (T, n) and cov (T, n, n): x_k given z_1..z_{k-1}.
    transition_jacobian: (T, n, n) A_k.
    innovation: (T, m); innovation_cov: (T, m, m); log_likelihood: (T,); num_observed: (T,).
    aux:        (T, ...) auxiliary transition output, e.g. integrator iteration counts.
    reset:      (T,) bool, steps on which the model's reset hook replaced the estimate.
    """

    filtered: Gaussian
    predicted: Gaussian
    transition_jacobian: Array
    innovation: Array
    innovation_cov: Array
    log_likelihood: Array
    num_observed: Array
    aux: PyTree
    reset: Array

    @property
    def total_log_likelihood(self) -> Array:
        """() (or (B,) for a batch) sum of the per-step log-likelihood terms."""
        return jnp.sum(self.log_likelihood, axis=-1)


class SmootherResult(NamedTuple):
    """Output of :func:`jaxest.core.rts_smoother`.

    smoothed: Gaussian with mean (T, n) and cov (T, n, n): x_k given all z_1..z_T.
    gain:     (T, n, n) smoother gains G_k (the last row is zero).
    """

    smoothed: Gaussian
    gain: Array


class Linearization(NamedTuple):
    """The linearisation matrices of eq. 3.19 at one step.

    A: (n, n) df/dx;  W: (n, nw) df/dw;  Z: (m, n) dh/dx;  V: (m, nv) dh/dv.
    For additive noise W and V are identities.
    """

    A: Array
    W: Array
    Z: Array
    V: Array
