"""Parallel-in-time Kalman filtering and RTS smoothing by associative scans.

Särkkä and García-Fernández (2021, IEEE TAC 66(1), "Temporal parallelization of Bayesian
smoothers") write the filter and the smoother of an affine-Gaussian model as prefix sums of an
associative operator, so ``jax.lax.associative_scan`` computes them in O(log T) span. JAX's
scan is the work-efficient one (about 2T combinations in 2 log2(T) levels), so the work stays
O(T), but a combination (an n x n inverse and about a dozen n x n products) costs several Kalman
steps, and every level is a separate piece of the compiled program. The results are
the numbers of :func:`jaxest.core.filter` and :func:`jaxest.core.rts_smoother` on the same
model, to rounding, in the same :class:`~jaxest.core.types.FilterResult` and
:class:`~jaxest.core.types.SmootherResult` types.

The affine model, one row per filter step ``k = 1..T`` (the time convention of
:class:`~jaxest.core.types.Steps`: row k predicts from step k-1 into step k, then updates)::

    x_k = A_k x_{k-1} + b_k + q_k,   q_k ~ N(0, Q_k)
    z_k = H_k x_k     + c_k + r_k,   r_k ~ N(0, R_k),      x_0 ~ N(m_0, P_0)

**Filtering elements** (paper, sec. IV): element k describes ``p(x_k | x_{k-1}, z_k) =
N(x_k; F_k x_{k-1} + g_k, C_k)`` together with the likelihood of z_k as a function of x_{k-1}
in information form, ``NI(x_{k-1}; eta_k, J_k)``::

    S = H Q H^T + R,   K = Q H^T S^-1,   e = z - H b - c
    F = (I - K H) A,   g = b + K e,      C = (I - K H) Q (I - K H)^T + K R K^T   (Joseph form)
    eta = (H A)^T S^-1 e,                J = (H A)^T S^-1 (H A)

Element 1 conditions on the prior instead: the same formulas with ``A -> 0``, ``b -> A_1 m_0 +
b_1`` and ``Q -> A_1 P_0 A_1^T + Q_1`` (so F_1 = 0, eta_1 = 0, J_1 = 0). Two elements combine,
i before j, with ``M = (I + C_i J_j)^-1`` (formed once; ``M^T = (I + J_j C_i)^-1``)::

    F_ij = F_j M F_i              g_ij = F_j M (g_i + C_i eta_j) + g_j
    C_ij = F_j M C_i F_j^T + C_j  eta_ij = F_i^T M^T (eta_j - J_j g_i) + eta_i
    J_ij = F_i^T M^T J_j F_i + J_i

and after an inclusive scan ``(g_k, C_k)`` of prefix k are the filtered mean and covariance.

**Smoothing elements** (paper, sec. V), from the filtered ``N(m_k, P_k)`` and the predictions
into the next step: ``p(x_k | x_{k+1}, z_1..z_k) = N(x_k; E_k x_{k+1} + h_k, L_k)`` with
``E_k = P_k A_{k+1}^T P_pred,{k+1}^-1`` (the RTS gain), ``h_k = m_k - E_k m_pred,{k+1}``,
``L_k = P_k - E_k P_pred,{k+1} E_k^T``, and ``(E_T, h_T, L_T) = (0, m_T, P_T)``. They combine
as ``(E_i E_j, E_i h_j + h_i, E_i L_j E_i^T + L_i)`` (i before j), scanned from the end; the
suffix starting at k holds the smoothed mean h and covariance L.

**Missing measurements, exactly.** A component whose mask is False (or whose sample is not
finite) is removed the way :mod:`jaxest.core.ekf` removes it: its row of H, its residual and
the rows/columns of R are replaced by zero, zero and the identity. Then S holds the identity in
that row and column, the gain's column and the information contributions (eta, J) for that
component are exactly zero, and the element is the one of the observed components alone. No
large variance stands in for "missing"; a step with nothing observed is a pure prediction
element (F = A, g = b, C = Q, eta = 0, J = 0).

Nonlinear models: :func:`iterated_parallel_smoother` linearises f and h by autodiff around a
trajectory, runs the parallel filter and smoother on that affine model and repeats around the
smoothed means: the parallel iterated extended Kalman smoother (Yaghoobi, Corenflos, Hassan and
Särkkä 2021, "Parallel iterated extended and sigma-point Kalman smoothers", ICASSP).

Every function is pure and composes with ``jit``, ``vmap`` and ``grad``; covariances are
symmetrised after every operation, and SPD inverses are Cholesky solves (the one general
matrix, ``I + C_i J_j`` of the combination, is inverted by LU with pivoting).

Limits seen on CPU (jax 0.10.2): compiling costs several seconds (3-18 s measured) against
under 1 s for the sequential scan, and more in reverse mode, because the scan is unrolled into
about 2 log2(T) levels that each hold a copy of the combination.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.scipy.linalg import cho_factor, cho_solve

from jaxest.core.ekf import gaussian_log_likelihood, masked_measurement, observed_mask, symmetrize
from jaxest.core.model import (
    StateSpaceModel,
    observation_and_jacobians,
    transition_and_jacobians,
)
from jaxest.core.types import (
    Array,
    FilterResult,
    Gaussian,
    Noise,
    PyTree,
    SmootherResult,
    Steps,
)


class AffineModel(NamedTuple):
    """An affine-Gaussian state-space model, one row per filter step k = 1..T.

    ``x_k = A_k x_{k-1} + b_k + q_k``, ``q_k ~ N(0, Q_k)``;
    ``z_k = H_k x_k + c_k + r_k``, ``r_k ~ N(0, R_k)``.

    A: (T, n, n) transition matrices;  b: (T, n) transition offsets (state units).
    Q: (T, n, n) process-noise covariances (PSD; the predicted covariances must be SPD, as
       for :func:`jaxest.core.rts_smoother`).
    H: (T, m, n) measurement matrices; c: (T, m) measurement offsets (measurement units).
    R: (T, m, m) measurement-noise covariances (SPD on the observed components).
    """

    A: Array
    b: Array
    Q: Array
    H: Array
    c: Array
    R: Array


class FilterElement(NamedTuple):
    """One filtering element of the associative scan (leading axis T when stacked).

    F: (n, n), g: (n,), C: (n, n): ``p(x_k | x_{k-1}, z) = N(F x_{k-1} + g, C)``.
    eta: (n,), J: (n, n): the likelihood of z as an information vector/matrix in x_{k-1}.
    """

    F: Array
    g: Array
    C: Array
    eta: Array
    J: Array


class SmootherElement(NamedTuple):
    """One smoothing element: ``p(x_k | x_{k+1}, z_1..z_k) = N(E x_{k+1} + h, L)``.

    E: (n, n), h: (n,), L: (n, n).
    """

    E: Array
    h: Array
    L: Array


class IteratedSmootherResult(NamedTuple):
    """Output of :func:`iterated_parallel_smoother`.

    smoother: :class:`SmootherResult` of the last iteration, mean (T, n), cov (T, n, n).
    filter:   :class:`FilterResult` of the last iteration's affine model (its log-likelihood
              is that of the last linearisation, not the exact nonlinear marginal likelihood).
    initial:  Gaussian of x_0 given all data, mean (n,), cov (n, n) (the linearisation point
              of the first transition).
    model:    the :class:`AffineModel` the last iteration used.
    update_norm: (iterations,) max over k of ||x_k^(i) - x_k^(i-1)||_inf, the change of the
              smoothed means (and of x_0) made by iteration i: shrinks as the iteration
              converges.
    """

    smoother: SmootherResult
    filter: FilterResult
    initial: Gaussian
    model: AffineModel
    update_norm: Array


# ------------------------------------------------------------------------------- filtering
def _filter_element(
    A: Array, b: Array, Q: Array, H: Array, c: Array, R: Array, z: Array, observed: Array
) -> FilterElement:
    """The filtering element of one step (shapes of one row of :class:`AffineModel`)."""
    e, H, R = masked_measurement(z, H @ b + c, H, R, observed)
    QHt = Q @ H.T
    S_chol = jnp.linalg.cholesky(symmetrize(H @ QHt + R))
    K = cho_solve((S_chol, True), QHt.T).T  # (n, m) = Q H^T S^-1
    IKH = jnp.eye(b.shape[-1], dtype=Q.dtype) - K @ H
    HA = H @ A
    SinvHA = cho_solve((S_chol, True), HA)  # (m, n) = S^-1 H A
    return FilterElement(
        F=IKH @ A,
        g=b + K @ e,
        C=symmetrize(IKH @ Q @ IKH.T + K @ R @ K.T),
        eta=SinvHA.T @ e,
        J=symmetrize(HA.T @ SinvHA),
    )


def _combine_filter(ei: FilterElement, ej: FilterElement) -> FilterElement:
    """``e_i (x) e_j`` for element i before j (paper, Lemma 8); unbatched.

    ``M = (I + C_i J_j)^-1`` is formed once (its eigenvalues lie in (0, 1], as C_i J_j is
    similar to a PSD matrix). A factor-and-solve form (``lu_factor`` with two ``lu_solve``)
    gives the same numbers, but its compiled scan hung in XLA's CPU runtime for T >= 16384
    with jax 0.10.2, where this one runs.
    """
    n = ei.g.shape[-1]
    M = jnp.linalg.inv(jnp.eye(n, dtype=ei.C.dtype) + ei.C @ ej.J)
    FjM = ej.F @ M
    MFi = M @ ei.F  # so that F_i^T M^T = MFi^T
    return FilterElement(
        F=FjM @ ei.F,
        g=FjM @ (ei.g + ei.C @ ej.eta) + ej.g,
        C=symmetrize(FjM @ ei.C @ ej.F.T + ej.C),
        eta=MFi.T @ (ej.eta - ej.J @ ei.g) + ei.eta,
        J=symmetrize(MFi.T @ ej.J @ ei.F + ei.J),
    )


def _innovations(
    affine: AffineModel, predicted: Gaussian, z: Array, observed: Array
) -> tuple[Array, Array, Array, Array]:
    """Per-step innovation (T, m), its covariance (T, m, m), log-likelihood (T,) and
    number of observed components (T,), from the predicted moments (all steps at once)."""

    def one(H, c, R, m_pred, P_pred, z_k, obs):
        e, H, R = masked_measurement(z_k, H @ m_pred + c, H, R, obs)
        S = symmetrize(H @ P_pred @ H.T + R)
        nobs = jnp.sum(obs)
        return e, S, gaussian_log_likelihood(e, jnp.linalg.cholesky(S), nobs), nobs

    return jax.vmap(one)(affine.H, affine.c, affine.R, predicted.mean, predicted.cov, z, observed)


def parallel_filter(
    affine: AffineModel, init: Gaussian, z: Array, mask: Array | None = None
) -> FilterResult:
    """The Kalman filter of an affine-Gaussian model by one associative scan.

    affine: :class:`AffineModel` with leading axis T. init: prior of x_0, mean (n,), cov (n, n).
    z: (T, m) measurements; mask: (T, m) bool (default: all True), non-finite samples count
    as missing (see the module docstring for how missing components are removed exactly).

    Returns a :class:`FilterResult` (leading axis T) with the fields of
    :func:`jaxest.core.filter`: filtered and predicted moments, ``transition_jacobian = A``,
    innovations, their covariances, per-step log-likelihood (computed after the scan from the
    predicted moments, all steps at once), ``aux = None`` and ``reset`` all False. On an
    affine model it equals the sequential filter to rounding, so :func:`parallel_smoother`
    and :func:`jaxest.core.rts_smoother` both accept it.
    """
    z = jnp.asarray(z)
    mask = jnp.ones(z.shape, bool) if mask is None else mask
    observed = jax.vmap(observed_mask)(z, mask)
    A0, b0, Q0 = affine.A[0], affine.b[0], affine.Q[0]
    # element 1 conditions on the prior: A -> 0, b -> predicted mean, Q -> predicted cov
    A_el = affine.A.at[0].set(jnp.zeros_like(A0))
    b_el = affine.b.at[0].set(A0 @ init.mean + b0)
    Q_el = affine.Q.at[0].set(symmetrize(A0 @ init.cov @ A0.T + Q0))
    elems = jax.vmap(_filter_element)(A_el, b_el, Q_el, affine.H, affine.c, affine.R, z, observed)
    scanned = jax.lax.associative_scan(jax.vmap(_combine_filter), elems)
    filtered = Gaussian(scanned.g, scanned.C)

    prev_mean = jnp.concatenate([init.mean[None], filtered.mean[:-1]], axis=0)
    prev_cov = jnp.concatenate([init.cov[None], filtered.cov[:-1]], axis=0)
    predicted = Gaussian(
        jnp.einsum("kij,kj->ki", affine.A, prev_mean) + affine.b,
        symmetrize(affine.A @ prev_cov @ jnp.swapaxes(affine.A, -1, -2) + affine.Q),
    )
    e, S, ll, nobs = _innovations(affine, predicted, z, observed)
    T = z.shape[0]
    return FilterResult(
        filtered=filtered,
        predicted=predicted,
        transition_jacobian=affine.A,
        innovation=e,
        innovation_cov=S,
        log_likelihood=ll,
        num_observed=nobs,
        aux=None,
        reset=jnp.zeros((T,), bool),
    )


# ------------------------------------------------------------------------------- smoothing
def _smoother_element(m: Array, P: Array, m_pred: Array, P_pred: Array,
                      A: Array) -> SmootherElement:
    """Element k from the filtered N(m_k, P_k) and the prediction N(m_pred, P_pred) into
    step k+1 through A_{k+1}; unbatched."""
    E = cho_solve(cho_factor(P_pred, lower=True), A @ P).T  # P A^T P_pred^-1
    return SmootherElement(E=E, h=m - E @ m_pred, L=symmetrize(P - E @ P_pred @ E.T))


def _combine_smoother(later: SmootherElement, earlier: SmootherElement) -> SmootherElement:
    """``e_i (x) e_j`` for i = ``earlier`` before j = ``later``. A reverse
    ``associative_scan`` passes the suffix (later in time) first; unbatched."""
    Ei = earlier.E
    return SmootherElement(
        E=Ei @ later.E,
        h=Ei @ later.h + earlier.h,
        L=symmetrize(Ei @ later.L @ Ei.T + earlier.L),
    )


def parallel_smoother(result: FilterResult) -> SmootherResult:
    """The RTS smoother of a filtered log by one reverse associative scan.

    result: a :class:`FilterResult` with leading axis T, from :func:`parallel_filter` or from
    :func:`jaxest.core.filter` (it reads only the filtered and predicted moments and
    ``transition_jacobian``, like :func:`jaxest.core.rts_smoother`, which it equals to
    rounding; on an EKF's result it is the extended RTS smoother on the EKF's linearisation).
    Returns :class:`SmootherResult`: mean (T, n), cov (T, n, n), gains (T, n, n) (last zero).
    """
    filt = result.filtered
    n = filt.mean.shape[-1]
    elems = jax.vmap(_smoother_element)(
        filt.mean[:-1],
        filt.cov[:-1],
        result.predicted.mean[1:],
        result.predicted.cov[1:],
        result.transition_jacobian[1:],
    )
    last = SmootherElement(jnp.zeros((1, n, n), filt.cov.dtype), filt.mean[-1:], filt.cov[-1:])
    elems = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a, b], axis=0), elems, last)
    scanned = jax.lax.associative_scan(jax.vmap(_combine_smoother), elems, reverse=True)
    return SmootherResult(Gaussian(scanned.h, scanned.L), elems.E)


def smooth_initial(init: Gaussian, result: FilterResult, smoothed: Gaussian) -> Gaussian:
    """x_0 given all data: one RTS step from the smoothed step 1 back to the prior.

    init: the prior of x_0 (mean (n,), cov (n, n)); result, smoothed: filtered and smoothed
    log (leading axis T). Returns Gaussian mean (n,), cov (n, n).
    """
    el = _smoother_element(
        init.mean, init.cov, result.predicted.mean[0], result.predicted.cov[0],
        result.transition_jacobian[0],
    )
    return Gaussian(
        el.E @ smoothed.mean[0] + el.h, symmetrize(el.E @ smoothed.cov[0] @ el.E.T + el.L)
    )


# ------------------------------------------------------------------- nonlinear, iterated
def _check_plain(model: StateSpaceModel) -> None:
    hooks = [h for h in ("prepare_update", "reset") if getattr(model, h) is not None]
    if hooks:
        raise ValueError(
            f"the model has {' and '.join(hooks)}: it is not a plain state-space model, and "
            "the parallel smoother cannot run it. prepare_update builds a step's measurement "
            "(e.g. the biped's z_full) from the filter's own previous estimate, and reset "
            "replaces that estimate, so both depend on the sequential order of the filter "
            "itself; the associative scan needs every step's model before it starts. Use "
            "jaxest.core.filter and rts_smoother for such models."
        )


def affine_model(
    model: StateSpaceModel, params: PyTree, noise: Noise, steps: Steps, trajectory: Array
) -> AffineModel:
    """The affine model of a :class:`StateSpaceModel` linearised around a trajectory.

    trajectory: (T+1, n) linearisation points x̄_0..x̄_T (row 0 at step 0, the prior's).
    Step k's transition is linearised at x̄_{k-1} (``t = t_k - dt_k``) and its measurement at
    x̄_k (``t = t_k``), both with ``u_k``, by autodiff (vmapped over T)::

        f(x) ≈ f(x̄) + A (x - x̄)  ->  b = f(x̄) - A x̄,   Q_k = W Q W^T
        h(x) ≈ h(x̄) + H (x - x̄)  ->  c = h(x̄) - H x̄,   R_k = V R V^T

    (W = df/dw, V = dh/dv at zero noise; identities for additive noise). For a linear model
    the result is exact, whatever the trajectory. Models with ``prepare_update`` or ``reset``
    are refused (ValueError, see :func:`iterated_parallel_smoother`).
    """
    _check_plain(model)
    nw, nv = noise.Q.shape[-1], noise.R.shape[-1]

    def one(x_prev, x_k, u, t, dt):
        f, A, W, _ = transition_and_jacobians(model, params, x_prev, u, t - dt, dt, nw)
        h, H, V = observation_and_jacobians(model, params, x_k, u, t, nv)
        Q = noise.Q if W is None else symmetrize(W @ noise.Q @ W.T)
        R = noise.R if V is None else symmetrize(V @ noise.R @ V.T)
        return AffineModel(A, f - A @ x_prev, Q, H, h - H @ x_k, R)

    return jax.vmap(one)(trajectory[:-1], trajectory[1:], steps.u, steps.t, steps.dt)


def iterated_parallel_smoother(
    model: StateSpaceModel,
    params: PyTree,
    noise: Noise,
    init: Gaussian,
    steps: Steps,
    iterations: int = 5,
    trajectory: Array | None = None,
) -> IteratedSmootherResult:
    """Parallel iterated extended Kalman smoother (Yaghoobi et al. 2021) for a nonlinear model.

    Each iteration linearises f and h (:func:`affine_model`) around the current trajectory,
    runs :func:`parallel_filter` and :func:`parallel_smoother` on that affine model and takes
    the smoothed means (with x_0 from :func:`smooth_initial`) as the next trajectory. Its
    fixed point is the one of the sequential iterated extended RTS smoother (Gauss-Newton on
    the MAP trajectory for additive noise); one iteration is an extended RTS smoother
    linearised around the given trajectory instead of around the filter's own estimates.
    The iterations run inside ``lax.scan`` (one compiled iteration, static count).

    Arguments as :func:`jaxest.core.filter`; ``iterations`` (static int >= 1);
    ``trajectory``: (T+1, n) first linearisation points x̄_0..x̄_T, default the prior mean at
    every step (needs no sequential pass; pass e.g. a sequential filter's means, prefixed by
    ``init.mean``, when the state moves far from the prior).

    Refused (ValueError): models with ``prepare_update`` (such as the biped estimator's
    z_full pseudo-measurements, integrated from the filter's own last estimate) or ``reset``.
    Their step k depends on the sequential filter's estimate at step k-1, so they are not
    state-space models whose steps are all known before the scan, which the associative scan
    needs. ``aux`` of the transition is dropped.
    """
    _check_plain(model)
    if iterations < 1:
        raise ValueError(f"iterations must be >= 1, got {iterations}")
    T, n = steps.z.shape[0], init.mean.shape[-1]
    if trajectory is None:
        trajectory = jnp.broadcast_to(init.mean, (T + 1, n))
    if jnp.shape(trajectory) != (T + 1, n):
        raise ValueError(
            f"trajectory must have shape (T+1, n) = {(T + 1, n)} (row 0 at step 0), "
            f"got {jnp.shape(trajectory)}"
        )

    def iterate(traj):
        affine = affine_model(model, params, noise, steps, traj)
        filt = parallel_filter(affine, init, steps.z, steps.mask)
        smooth = parallel_smoother(filt)
        x0 = smooth_initial(init, filt, smooth.smoothed)
        new = jnp.concatenate([x0.mean[None], smooth.smoothed.mean], axis=0)
        return new, (smooth, filt, x0, affine)

    def body(carry, _):
        traj, _ = carry
        new, out = iterate(traj)
        return (new, out), jnp.max(jnp.abs(new - traj))

    shapes = jax.eval_shape(iterate, trajectory)[1]
    zeros = jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape, s.dtype), shapes)
    (_, (smooth, filt, x0, affine)), norms = jax.lax.scan(
        body, (jnp.asarray(trajectory), zeros), None, length=iterations
    )
    return IteratedSmootherResult(smooth, filt, x0, affine, norms)
