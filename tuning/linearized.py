"""The filter's affine stand-in along one run, for cheap tuning gradients
(``jaxest tune --gradient linearized``, ``TuneOptions(gradient="linearized")``).

A gradient through the EKF runs the model, its Jacobians and (``exact``) their derivatives
at every step of every log, for every optimiser step. Here the EKF runs once, at a
linearisation point theta_0, and :func:`record` keeps what it evaluated at each step k: the
previous posterior mean x0_k, the predicted mean f0_k = f(x0_k) and A_k = df/dx, the model's
process-noise gain, the measurement z0_k built by ``prepare_update`` from x0_k and its
Jacobian G_k = dz/dx_prev (the thesis's z_full integrates the IMU from the last estimate),
and h0_k = h(f0_k) with H_k = dh/dx. :func:`linearized_model` is the model

    f(x) = f0_k + A_k (x - x0_k),   z = z0_k + G_k (x_prev - x0_k),   h(x) = h0_k + H_k (x - f0_k)

with the same noise. Filtered at theta_0 it reproduces the EKF exactly (the same means,
covariances and likelihood), and its gradient there is the EKF's with the linearisation held
fixed (``gradient="frozen"``: every first-order path through the means, gains and
covariances, without the model's second derivatives). Away from theta_0 it is the
likelihood of the frozen linear-Gaussian model, a linear Kalman filter with no model
evaluation, so an optimiser step costs a fraction of an EKF gradient. :func:`tuning.fit.fit`
records it again every ``relinearize_every`` steps at the current theta (``relinearize``).

What it does not follow: the model's parameters (``--model-param``: A and f0 are data
here), a ``prepare_update`` that changes the mask or the inputs (the biped's
``acc_evaluation="previous"``), non-additive noise and resets (a reset step's A is zero).
:func:`linearized_problem` refuses the cases it can see.
"""

from __future__ import annotations

import functools
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from jaxest.core import ekf
from jaxest.core.model import StateSpaceModel, observation_and_jacobians
from jaxest.core.scan import StepRecord, prepare_row, run_steps
from jaxest.core.types import Array, Gaussian, PyTree, Steps
from tuning.objectives import Batch, Problem, _tuned
from tuning.params import Theta


class Linearized(NamedTuple):
    """One step of the affine stand-in (leading axis T in :class:`Steps`, (B, T) in a batch).

    u: the step's own input (the prior reads it). x0: (n,) previous posterior mean at the
    linearisation point; f0: (n,) its prediction; A: (n, n); gain: (n,) the process noise's
    gain (ones for a model without ``noise_gain``); z0: (m,) the measurement the model's
    ``prepare_update`` built from x0; G: (m, n) its derivative with respect to x_prev;
    h0: (m,) h(f0); H: (m, n) dh/dx at f0.
    """

    u: PyTree
    x0: Array
    f0: Array
    A: Array
    gain: Array
    z0: Array
    G: Array
    h0: Array
    H: Array


@functools.lru_cache(maxsize=None)
def linearized_model(model: StateSpaceModel) -> StateSpaceModel:
    """The affine model of the module docstring, reading each step's :class:`Linearized`
    from its input (cached per model, so that ``jit`` reuses its compilation). Raises
    ValueError with :func:`unsupported`'s reason for a model it cannot follow."""
    why = unsupported(model)
    if why:
        raise ValueError(why)

    def transition(params, x, u, t, dt):
        return u.f0 + u.A @ (x - u.x0)

    def observation(params, x, u, t):
        return u.h0 + u.H @ (x - u.f0)

    def prepare(params, x_prev, x_pred, row):
        return row._replace(z=row.u.z0 + row.u.G @ (x_prev - row.u.x0))

    def gain(params, u, t, dt):
        return u.gain

    return StateSpaceModel(transition, observation, prepare_update=prepare,
                           noise_gain=None if model.noise_gain is None else gain)


def record(model: StateSpaceModel, params: PyTree, noise, init: Gaussian, steps: Steps) -> Steps:
    """Filter one log (leading axis T) with the EKF and return ``steps`` with each row's
    input replaced by its :class:`Linearized` record (see the module docstring)."""
    m = steps.z.shape[-1]

    def keep(r: StepRecord) -> Linearized:
        x0, f0, row = r.prior.mean, r.out.predicted.mean, r.row

        def prepared(x_prev):  # the row's z (differentiated) and the whole row (its value)
            new = prepare_row(model, params, x_prev, f0, row)
            return new.z, new

        G, new = jax.jacfwd(prepared, has_aux=True)(x0)
        h0, H, _ = observation_and_jacobians(model, params, f0, new.u, row.t, m)
        gain = (jnp.ones_like(x0) if model.noise_gain is None
                else model.noise_gain(params, row.u, row.t - row.dt, row.dt))
        return Linearized(row.u, x0, f0, r.out.transition_jacobian, gain, new.z, G, h0, H)

    lin = run_steps(lambda b, row: ekf.step(model, params, noise, b, row), init, steps, keep=keep)
    return steps._replace(u=lin)


def unsupported(model: StateSpaceModel) -> str | None:
    """Why the stand-in cannot follow ``model`` (resets, non-additive noise), or None."""
    if not (model.additive_process_noise and model.additive_measurement_noise):
        return "--gradient linearized needs additive process and measurement noise"
    if model.reset is not None:
        return "--gradient linearized does not follow the model's resets"
    return None


def linearized_problem(problem: Problem) -> Problem:
    """``problem`` with :func:`linearized_model`, whose batches hold :func:`record`'s steps:
    its prior and the objectives' data-only terms read each log's own inputs
    (``Linearized.u``, :attr:`tuning.objectives.Problem.log_steps`), and its update takes the
    standard covariance form (``joseph=False``: a third cheaper; at the linearisation point
    it gives the EKF's numbers to rounding). Raises ValueError for a model it cannot follow
    (:func:`unsupported`)."""
    return Problem(linearized_model(problem.model), problem.param, problem.initial_belief,
                   log_steps=_log_steps, joseph=False)


def _log_steps(steps: Steps) -> Steps:
    """A log's own steps from :func:`record`'s (``Linearized.u`` holds its inputs)."""
    return steps._replace(u=steps.u.u)


def relinearizer(problem: Problem) -> Callable[[Theta, Batch], Batch]:
    """``relinearize(theta, batch) -> batch``: the batch with its steps recorded
    (:func:`record`) at ``theta`` under ``problem``, one jitted program for every call.
    Its objectives take :func:`linearized_problem`; no gradient flows into the record."""

    @jax.jit
    def relinearize(theta: Theta, batch: Batch) -> Batch:
        noise, params, init = _tuned(problem, theta, batch)
        steps = jax.vmap(lambda p, i, s: record(problem.model, p, noise, i, s))(
            params, init, batch.steps)
        return batch._replace(steps=jax.lax.stop_gradient(steps))

    return relinearize
