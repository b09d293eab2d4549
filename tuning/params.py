"""Unconstrained parameterisations of what tuning fits: Q, R, P0 and selected model parameters.

Everything is optax style: factories return NamedTuples of pure functions, the parameters
themselves are a plain PyTree (:class:`Theta`) that gradient descent may move anywhere in
R^k. Nothing holds state.

Building blocks
---------------
* :func:`covariance` — one (d, d) covariance, block-diagonal over ``blocks`` (sizes), blocks
  with the same ``groups`` id sharing one set of parameters (e.g. the biped's V and S planes).
  ``kind="diag"``: log of the diagonal (variances). ``kind="cholesky"``: a lower Cholesky factor
  per block with log-diagonal, ``Sigma = L L^T``, symmetric positive definite for every theta.
* bounds on variances ``(lo, hi)`` (scalars or (d,) arrays, in the covariance's units):
  ``bound_mode="clip"`` clips the log-variance in the map and :func:`project`-s theta back into
  the box after each update; ``"sigmoid"`` maps theta smoothly onto ``(log lo, log hi)``.
  For ``kind="cholesky"`` the bounds apply to ``L_ii^2`` (the conditional variances).
* ``frozen`` (d,) bool: those diagonal entries (for Cholesky: those rows of L) keep their
  initial value *by construction* (the map substitutes the initial raw value, so their
  gradient is exactly zero), and :attr:`CovParam.trainable` marks them for the optimiser.
* :func:`parameterization` — Q, R, optional P0 (diagonal) and optional model-parameter
  multipliers ``exp(theta)`` of leaves of the model's ``params`` PyTree (dotted paths, e.g.
  ``"biped.contact.c_cont"``), into one :class:`Parameterization` whose ``apply(theta,
  params) -> (Noise, params)``.
* :func:`biped_parameterization` — the same for :mod:`jaxest.biped.estimator`, block-diagonal
  over the V and S planes (separate or shared blocks), P0 written into ``EstimatorParams.P0``.
"""

from __future__ import annotations

from typing import Any, Callable, Mapping, NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

import jaxest  # noqa: F401  (float64)
from jaxest.core.paths import get_path, set_path  # noqa: F401  (re-exported)
from jaxest.core.types import Array, Noise, PyTree

_EPS_LOGIT = 1e-12


# --------------------------------------------------------------------------- bounds
class Bounds(NamedTuple):
    """Box bounds ``lo <= value <= hi`` (value > 0: a variance or a multiplier).

    lo, hi: scalars or arrays broadcastable to the parameter; mode "clip" or "sigmoid".
    """

    lo: Any
    hi: Any
    mode: str = "clip"


def _check_mode(mode: str) -> str:
    if mode not in ("clip", "sigmoid"):
        raise ValueError(f"unknown bound mode {mode!r}: use 'clip' or 'sigmoid'")
    return mode


def _log_bounds(bounds: Bounds | None, shape: tuple[int, ...]):
    if bounds is None:
        return None
    lo = np.broadcast_to(np.log(np.asarray(bounds.lo, np.float64)), shape)
    hi = np.broadcast_to(np.log(np.asarray(bounds.hi, np.float64)), shape)
    if np.any(lo >= hi):
        raise ValueError(f"bounds need lo < hi, got {bounds.lo} and {bounds.hi}")
    return jnp.asarray(lo), jnp.asarray(hi), _check_mode(bounds.mode)


def _raw_to_log(raw: Array, lb) -> Array:
    """Log-value of a raw (unconstrained) parameter under log-bounds ``lb``."""
    if lb is None:
        return raw
    lo, hi, mode = lb
    if mode == "clip":
        return jnp.clip(raw, lo, hi)
    return lo + (hi - lo) * jax.nn.sigmoid(raw)


def _log_to_raw(logv: Array, lb) -> Array:
    """Inverse of :func:`_raw_to_log` (values outside the bounds are moved into them)."""
    if lb is None:
        return logv
    lo, hi, mode = lb
    if mode == "clip":
        return jnp.clip(logv, lo, hi)
    s = jnp.clip((logv - lo) / (hi - lo), _EPS_LOGIT, 1.0 - _EPS_LOGIT)
    return jnp.log(s) - jnp.log1p(-s)


def _project_raw(raw: Array, lb) -> Array:
    if lb is None or lb[2] != "clip":
        return raw
    return jnp.clip(raw, lb[0], lb[1])


# --------------------------------------------------------------------------- covariances
class CovParam(NamedTuple):
    """One parameterised (d, d) covariance (see :func:`covariance`). Pure functions:

    init() -> raw: the unconstrained parameters at the initial covariance (a tuple with one
        entry per group: ``log_var (s,)`` for "diag", ``(log_diag (s,), off (s(s-1)/2,))``
        for "cholesky").
    matrix(raw) -> (d, d) SPD covariance.
    encode(Sigma (d, d)) -> raw: the parameters of a given covariance (first block of each
        group; frozen entries are ignored by ``matrix``).
    trainable() -> bool tree like ``init()``: False where frozen.
    project(raw) -> raw: back into the bounds (clip mode; identity otherwise).
    describe(raw) -> dict: JSON-ready ``{"diag": [...]}`` (+ ``"full"`` for Cholesky).
    layout: dict with kind, blocks and groups (for the output file).
    """

    init: Callable[[], PyTree]
    matrix: Callable[[PyTree], Array]
    encode: Callable[[Array], PyTree]
    trainable: Callable[[], PyTree]
    project: Callable[[PyTree], PyTree]
    describe: Callable[[PyTree], dict]
    layout: dict


def _tril_indices(s: int) -> tuple[np.ndarray, np.ndarray]:
    return np.tril_indices(s, -1)


def _chol_raw(L: Array, lb) -> tuple[Array, Array]:
    """Raw parameters of a Cholesky factor L (s, s): (bounded log L_ii^2 (s,), L_ij below)."""
    i, j = _tril_indices(L.shape[0])
    return _log_to_raw(jnp.log(jnp.diagonal(L) ** 2), lb), L[i, j]


def _chol_cov(raw: tuple[Array, Array], lb) -> Array:
    logd, off = raw
    i, j = _tril_indices(logd.shape[0])
    L = jnp.diag(jnp.exp(0.5 * _raw_to_log(logd, lb))).at[i, j].set(off)
    return L @ L.T


def _below(mask: Any) -> Any:
    """The entries of a (s,) mask for the strictly lower triangle's rows (row i of L_ij)."""
    return mask[_tril_indices(mask.shape[0])[0]]


class _Kind(NamedTuple):
    """How one group of a :func:`covariance` maps its raw parameters to its block (s, s).

    encode(M, lb): raw parameters of a covariance block M. initial(blocks, lb): those of a
    shared group from its blocks' initial values. matrix(raw, lb): the block. select(mask,
    a, b): ``where(mask, a, b)`` leaf by leaf for a (s,) mask. mask(t): a (s,) bool as a tree
    like raw. project(raw, lb): raw clipped into the bounds.
    """

    encode: Callable[[Array, Any], Any]
    initial: Callable[[list, Any], Any]
    matrix: Callable[[Any, Any], Array]
    select: Callable[[Any, Any, Any], Any]
    mask: Callable[[np.ndarray], Any]
    project: Callable[[Any, Any], Any]


_KINDS = {
    "diag": _Kind(  # log-variances; a shared group starts at the geometric mean
        encode=lambda M, lb: _log_to_raw(jnp.log(jnp.diagonal(M)), lb),
        initial=lambda bl, lb: _log_to_raw(
            jnp.mean(jnp.stack([jnp.log(jnp.diagonal(x)) for x in bl]), axis=0), lb),
        matrix=lambda r, lb: jnp.diag(jnp.exp(_raw_to_log(r, lb))),
        select=lambda m, a, b: jnp.where(m, a, b),
        mask=jnp.asarray,
        project=_project_raw,
    ),
    "cholesky": _Kind(  # the Cholesky factor; a shared group starts at the mean block's
        encode=lambda M, lb: _chol_raw(jnp.linalg.cholesky(M), lb),
        initial=lambda bl, lb: _chol_raw(jnp.linalg.cholesky(jnp.mean(jnp.stack(bl), axis=0)),
                                         lb),
        matrix=_chol_cov,
        select=lambda m, a, b: (jnp.where(m, a[0], b[0]), jnp.where(_below(m), a[1], b[1])),
        mask=lambda t: (jnp.asarray(t), jnp.asarray(_below(t))),
        project=lambda r, lb: (_project_raw(r[0], lb), r[1]),
    ),
}


class _Blocks(NamedTuple):
    """The block layout of a :func:`covariance`: sizes, group ids, first rows, and per group
    (in order of first appearance) its member blocks and the rows of its first block."""

    blocks: list[int]
    groups: list[int]
    starts: np.ndarray
    gids: list[int]
    members: dict[int, list[int]]
    rows: dict[int, np.ndarray]


def _blocks(d: int, blocks: Sequence[int] | None, groups: Sequence[int] | None) -> _Blocks:
    sizes = [d] if blocks is None else [int(b) for b in blocks]
    if sum(sizes) != d:
        raise ValueError(f"block sizes {sizes} do not sum to the dimension {d}")
    ids = list(range(len(sizes))) if groups is None else [int(g) for g in groups]
    if len(ids) != len(sizes):
        raise ValueError("need one group id per block")
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(int)
    gids = sorted(set(ids), key=ids.index)  # in order of first appearance
    members = {g: [b for b in range(len(sizes)) if ids[b] == g] for g in gids}
    for g, bs in members.items():
        if len({sizes[b] for b in bs}) != 1:
            raise ValueError(f"blocks of shared group {g} have different sizes")
    rows = {g: np.arange(starts[bs[0]], starts[bs[0]] + sizes[bs[0]])
            for g, bs in members.items()}
    return _Blocks(sizes, ids, starts, gids, members, rows)


def _group_log_bounds(bounds: Bounds | None, d: int, lay: _Blocks) -> dict:
    """Each group's log-bounds (from the entries of its first block), None without bounds."""
    if bounds is None:
        return {g: None for g in lay.gids}
    lo = np.broadcast_to(np.asarray(bounds.lo, np.float64), (d,))
    hi = np.broadcast_to(np.asarray(bounds.hi, np.float64), (d,))
    return {g: _log_bounds(Bounds(lo[r], hi[r], bounds.mode), (len(r),))
            for g, r in lay.rows.items()}


def covariance(
    init: Array,
    *,
    kind: str = "diag",
    blocks: Sequence[int] | None = None,
    groups: Sequence[int] | None = None,
    bounds: Bounds | None = None,
    frozen: Array | None = None,
) -> CovParam:
    """Factory of a parameterised covariance, block-diagonal over ``blocks``.

    init: (d, d) initial covariance (only its diagonal blocks are used; "diag" uses only the
        diagonal). blocks: block sizes summing to d (default one block). groups: one id per
        block; blocks with equal ids share parameters and must have equal sizes (default: all
        separate). The initial value of a shared group is the geometric mean of its blocks'
        variances (diag) or the Cholesky factor of the mean block (cholesky).
    bounds: on the variances (diag) or on ``L_ii^2`` (cholesky), :class:`Bounds`, with lo/hi
        scalars or (d,) arrays (a group uses the entries of its first block).
    frozen: (d,) bool; a group's entry is frozen where its first block's is.
    """
    init = jnp.asarray(init, jnp.float64)
    d = init.shape[0]
    if kind not in _KINDS:
        raise ValueError(f"unknown covariance kind {kind!r}: use 'diag' or 'cholesky'")
    k_ = _KINDS[kind]
    lay = _blocks(d, blocks, groups)
    frozen_full = np.zeros(d, bool) if frozen is None else np.asarray(frozen, bool)
    if frozen_full.shape != (d,):
        raise ValueError(f"frozen must have shape ({d},), got {frozen_full.shape}")
    lbs = _group_log_bounds(bounds, d, lay)
    frz = {g: jnp.asarray(frozen_full[r]) for g, r in lay.rows.items()}

    def block(M: Array, b: int) -> Array:
        s0, s = lay.starts[b], lay.blocks[b]
        return M[s0:s0 + s, s0:s0 + s]

    def encode(M: Array) -> tuple:
        M = jnp.asarray(M, jnp.float64)
        return tuple(k_.encode(block(M, lay.members[g][0]), lbs[g]) for g in lay.gids)

    def initial_raw() -> tuple:
        return tuple(k_.initial([block(init, b) for b in lay.members[g]], lbs[g])
                     for g in lay.gids)

    raw0 = initial_raw()

    def matrix(raw: tuple) -> Array:
        # frozen entries keep their initial (constant) values
        mats = {g: k_.matrix(k_.select(frz[g], raw0[k], raw[k]), lbs[g])
                for k, g in enumerate(lay.gids)}
        return jax.scipy.linalg.block_diag(*[mats[g] for g in lay.groups])

    def trainable() -> tuple:
        return tuple(k_.mask(~np.asarray(frz[g])) for g in lay.gids)

    def project(raw: tuple) -> tuple:
        return tuple(k_.project(raw[k], lbs[g]) for k, g in enumerate(lay.gids))

    def describe(raw: tuple) -> dict:
        M = np.asarray(matrix(raw))
        out: dict[str, list[float] | list[list[float]]] = {
            "diag": [float(v) for v in np.diagonal(M)]}
        if kind == "cholesky":
            out["full"] = [[float(v) for v in row] for row in M]
        return out

    layout = {"kind": kind, "blocks": lay.blocks, "groups": lay.groups,
              "frozen": [int(i) for i in np.flatnonzero(frozen_full)],
              "bounds": None if bounds is None else {
                  "lo": np.asarray(bounds.lo, float).tolist(),
                  "hi": np.asarray(bounds.hi, float).tolist(), "mode": bounds.mode}}
    return CovParam(initial_raw, matrix, encode, trainable, project, describe, layout)


# --------------------------------------------------------------------------- the whole theta
class Theta(NamedTuple):
    """The unconstrained parameters gradient descent moves (a PyTree).

    Q, R: raw parameters of the covariances (see :class:`CovParam`).
    P0: raw parameters of the prior covariance, ``()`` when not fitted.
    model: ``{name: () log-multiplier}`` of model parameters, ``{}`` when none.
    """

    Q: PyTree
    R: PyTree
    P0: PyTree
    model: dict


class Parameterization(NamedTuple):
    """What is fitted and how it maps to the filter's inputs (see :func:`parameterization`).

    init() -> Theta at the initial values.
    noise(theta) -> Noise(Q (nw, nw), R (nv, nv)).
    P0(theta) -> (n, n) prior covariance, or None when P0 is not fitted.
    params(theta, params) -> params with the multipliers applied (and P0 written to
        ``p0_path`` if set); works on per-log params with a leading batch axis too.
    apply(theta, params) -> (Noise, params).
    multipliers(theta) -> {name: () multiplier} (bounded), the factors applied.
    trainable() -> bool tree like ``init()`` (False = frozen, gradient zeroed).
    project(theta) -> theta clipped into its bounds (apply after each optimiser update).
    describe(theta) -> JSON-ready dict of the fitted values (Q_diag, R_diag, ...).
    layout: JSON-ready description of the parameterisation itself.
    """

    init: Callable[[], Theta]
    noise: Callable[[Theta], Noise]
    P0: Callable[[Theta], Array | None]
    params: Callable[[Theta, PyTree], PyTree]
    apply: Callable[[Theta, PyTree], tuple[Noise, PyTree]]
    multipliers: Callable[[Theta], dict]
    trainable: Callable[[], Theta]
    project: Callable[[Theta], Theta]
    describe: Callable[[Theta], dict]
    layout: dict


def _describe(dq: dict, dr: dict, dp0: dict | None, multipliers: dict, paths: dict) -> dict:
    """The fitted values of :meth:`Parameterization.describe` from its parts' descriptions."""
    out = {"Q_diag": dq["diag"], "R_diag": dr["diag"]}
    out.update({f"{name}_full": d["full"] for name, d in (("Q", dq), ("R", dr)) if "full" in d})
    if dp0 is not None:
        out["P0_diag"] = dp0["diag"]
    if paths:
        out["model_multipliers"] = multipliers
        out["model_paths"] = dict(paths)
    return out


def _bounds_json(b: Bounds | None) -> dict | None:
    return None if b is None else {"lo": float(b.lo), "hi": float(b.hi), "mode": b.mode}


def parameterization(
    noise0: Noise,
    *,
    q: CovParam | None = None,
    r: CovParam | None = None,
    p0: CovParam | None = None,
    p0_path: str | None = None,
    model_params: Mapping[str, str] | Sequence[str] = (),
    model_bounds: Mapping[str, Bounds] | None = None,
) -> Parameterization:
    """Assemble the full parameterisation.

    noise0: initial Noise (used for the default log-diagonal ``q``/``r``).
    q, r, p0: :class:`CovParam` (from :func:`covariance`); ``p0=None`` leaves P0 alone.
    p0_path: dotted path of the prior covariance inside the model params (the biped's
        ``"P0"``); None: the objective takes :meth:`Parameterization.P0` itself.
    model_params: names or ``{name: dotted path}`` of params leaves fitted as log-scale
        multipliers ``leaf * exp(theta[name])`` (theta = 0 is the initial value).
    model_bounds: ``{name: Bounds}`` on the multipliers (e.g. ``Bounds(0.5, 2.0)``).
    """
    q = covariance(noise0.Q) if q is None else q
    r = covariance(noise0.R) if r is None else r
    paths = dict(model_params) if isinstance(model_params, Mapping) else {
        p: p for p in model_params}
    model_bounds = dict(model_bounds or {})
    unknown = set(model_bounds) - set(paths)
    if unknown:
        raise ValueError(f"bounds for parameters that are not fitted: {sorted(unknown)}")
    mlb = {k: _log_bounds(model_bounds.get(k), ()) for k in paths}

    def init() -> Theta:
        return Theta(q.init(), r.init(), () if p0 is None else p0.init(),
                     {k: _log_to_raw(jnp.zeros(()), mlb[k]) for k in paths})

    def noise(theta: Theta) -> Noise:
        return Noise(q.matrix(theta.Q), r.matrix(theta.R))

    def P0(theta: Theta) -> Array | None:
        return None if p0 is None else p0.matrix(theta.P0)

    def multipliers(theta: Theta) -> dict:
        return {k: jnp.exp(_raw_to_log(theta.model[k], mlb[k])) for k in paths}

    def params(theta: Theta, base: PyTree) -> PyTree:
        out = base
        for k, f in multipliers(theta).items():
            out = set_path(out, paths[k], get_path(out, paths[k]) * f)
        if p0 is not None and p0_path is not None:
            old = get_path(out, p0_path)
            P0_theta = P0(theta)
            assert P0_theta is not None  # p0 is not None
            out = set_path(out, p0_path, jnp.broadcast_to(P0_theta, jnp.shape(old)))
        return out

    def apply(theta: Theta, base: PyTree) -> tuple[Noise, PyTree]:
        return noise(theta), params(theta, base)

    def trainable() -> Theta:
        return Theta(q.trainable(), r.trainable(), () if p0 is None else p0.trainable(),
                     {k: jnp.asarray(True) for k in paths})

    def project(theta: Theta) -> Theta:
        return Theta(q.project(theta.Q), r.project(theta.R),
                     () if p0 is None else p0.project(theta.P0),
                     {k: _project_raw(theta.model[k], mlb[k]) for k in paths})

    def describe(theta: Theta) -> dict:
        mult = {k: float(v) for k, v in multipliers(theta).items()}
        return _describe(q.describe(theta.Q), r.describe(theta.R),
                         None if p0 is None else p0.describe(theta.P0), mult, paths)

    layout = {"Q": q.layout, "R": r.layout, "P0": None if p0 is None else p0.layout,
              "model": {k: {"path": paths[k], "bounds": _bounds_json(model_bounds.get(k))}
                        for k in paths}}
    return Parameterization(init, noise, P0, params, apply, multipliers, trainable, project,
                            describe, layout)
