"""State-space models (thesis eq. 3.16) and their autodiff linearisation (eq. 3.19).

A model is a :class:`StateSpaceModel`: two pure functions plus two flags, nothing else. Its
numbers (robot parameters, contact stiffness, ...) live in a separate ``params`` PyTree that is
passed to every call, so they can be batched with ``vmap`` and differentiated with ``grad``.

Signatures (``params`` any PyTree, ``x`` (n,), ``u`` the step's input PyTree, ``t`` [s] the
time at the start of the interval, ``dt`` [s] its length):

=================================  =================================================
additive process noise (default)   ``transition(params, x, u, t, dt) -> x_next``; the filter
                                   uses ``x_next + w``, so W = I and costs nothing.
general process noise              ``transition(params, x, u, t, dt, w) -> x_next`` with
                                   ``w`` of shape (nw,) = ``Q.shape[:1]``.
additive measurement noise         ``observation(params, x, u, t) -> z`` and ``z + v``.
general measurement noise          ``observation(params, x, u, t, v) -> z``.
=================================  =================================================

With ``transition_has_aux=True`` the transition returns ``(x_next, aux)``; ``aux`` (any
PyTree, e.g. the iteration count of an implicit integrator) is collected per step by the
filter and not differentiated.

``prepare_update(params, x_prev, x_pred, row) -> row``, if given, runs between prediction and
update with the previous posterior mean ``x_prev`` (n,) and the predicted mean ``x_pred`` (n,)
and may replace the row's ``z``, ``mask`` or ``u``. It serves measurements that are built
from the last estimate, such as the thesis's integrated IMU accelerations z_full (eq. 3.34 to
3.36, "integrate from the last estimate"), or a measurement function linearised at the
previous estimate (eq. 3.32/3.33).

``noise_gain(params, u, t, dt) -> g``, if given, scales the process noise of each step:
``g`` (nw,) multiplies the columns of W (``Q_k = W diag(g) Q diag(g) W^T``; for additive noise
``W = diag(g)``), e.g. a state whose random walk is only active in some phases of the motion.

``reset(params, belief, row) -> (belief, flag)``, if given, runs first in every step on the
previous posterior (a :class:`Gaussian`) and may replace it, e.g. by the prior when the estimate
has become implausible (the thesis's proposal in ch. 4.3/5). ``flag`` () bool is reported per
step in ``FilterResult.reset``; on such a step the stored transition Jacobian is zero, so the
smoother does not carry information across the reset.

``differentiate_jacobians=False`` holds the linearisation fixed under differentiation: the
filter's A, W, Z and V go through ``jax.lax.stop_gradient``, so a gradient of the filter (e.g.
of its log-likelihood with respect to Q and R) keeps every first-order path through the means,
gains and covariances and drops only the Jacobians' own dependence on the estimate and the
parameters: the second derivatives of the model, which are most of a biped gradient's cost
(docs/tuning.md, "The gradient with the linearisation held fixed"). The filter's numbers do
not change.

The model is registered as a PyTree with no leaves, so it can be passed straight through
``jax.jit`` and ``jax.vmap`` (with ``in_axes=None``) like any other argument.
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import jax
import jax.numpy as jnp

from jaxest.core.types import Array, Linearization, PyTree


@dataclasses.dataclass(frozen=True)
class StateSpaceModel:
    """The functions of eq. 3.16: ``x_k = f(x_{k-1}, u, w, t)`` and ``z_k = h(x_k, v, u, t)``.

    See the module docstring for the signatures the flags select.
    """

    transition: Callable[..., PyTree]
    observation: Callable[..., Array]
    additive_process_noise: bool = True
    additive_measurement_noise: bool = True
    transition_has_aux: bool = False
    prepare_update: Callable[..., PyTree] | None = None
    reset: Callable[..., PyTree] | None = None
    noise_gain: Callable[..., Array] | None = None
    differentiate_jacobians: bool = True


jax.tree_util.register_dataclass(
    StateSpaceModel,
    data_fields=[],
    meta_fields=[
        "transition",
        "observation",
        "additive_process_noise",
        "additive_measurement_noise",
        "transition_has_aux",
        "prepare_update",
        "reset",
        "noise_gain",
        "differentiate_jacobians",
    ],
)


def _held(model: StateSpaceModel, *jacobians: Array | None) -> tuple[Array | None, ...]:
    """The Jacobians as they enter the filter: unchanged, or constants under differentiation
    (``model.differentiate_jacobians=False``)."""
    if model.differentiate_jacobians:
        return jacobians
    return tuple(None if J is None else jax.lax.stop_gradient(J) for J in jacobians)


def _split_aux(model: StateSpaceModel, out: PyTree) -> tuple[Array, PyTree]:
    return out if model.transition_has_aux else (out, None)


def transition_and_jacobians(
    model: StateSpaceModel, params: PyTree, x: Array, u: PyTree, t: Array, dt: Array, nw: int
) -> tuple[Array, Array, Array | None, PyTree]:
    """Evaluate the noise-free transition and its Jacobians in one forward-mode pass.

    Returns ``(x_next, A, W, aux)`` with x_next (n,), A = df/dx (n, n), W = df/dw (n, nw)
    or ``None`` for additive noise (W = I, never formed), and the transition's aux output.
    With the model's ``noise_gain`` hook, W's columns are scaled by the gain (additive noise:
    W = diag(gain)).
    """
    gain = None if model.noise_gain is None else model.noise_gain(params, u, t, dt)
    if model.additive_process_noise:

        def fx(x_):
            x_next, aux = _split_aux(model, model.transition(params, x_, u, t, dt))
            return x_next, (x_next, aux)

        A, (x_next, aux) = jax.jacfwd(fx, has_aux=True)(x)
        A, W = _held(model, A, None if gain is None else jnp.diag(gain))
        return x_next, A, W, aux

    def fxw(x_, w_):
        x_next, aux = _split_aux(model, model.transition(params, x_, u, t, dt, w_))
        return x_next, (x_next, aux)

    w0 = jnp.zeros((nw,), dtype=x.dtype)
    (A, W), (x_next, aux) = jax.jacfwd(fxw, argnums=(0, 1), has_aux=True)(x, w0)
    A, W = _held(model, A, W if gain is None else W * gain[None, :])
    return x_next, A, W, aux


def observation_and_jacobians(
    model: StateSpaceModel, params: PyTree, x: Array, u: PyTree, t: Array, nv: int
) -> tuple[Array, Array, Array | None]:
    """Evaluate the noise-free measurement ``h(x)`` with Z = dh/dx (m, n) and V = dh/dv
    (m, nv), or ``None`` for additive noise."""
    if model.additive_measurement_noise:

        def hx(x_):
            z = model.observation(params, x_, u, t)
            return z, z

        Z, z = jax.jacfwd(hx, has_aux=True)(x)
        return z, _held(model, Z)[0], None

    def hxv(x_, v_):
        z = model.observation(params, x_, u, t, v_)
        return z, z

    v0 = jnp.zeros((nv,), dtype=x.dtype)
    (Z, V), z = jax.jacfwd(hxv, argnums=(0, 1), has_aux=True)(x, v0)
    Z, V = _held(model, Z, V)
    return z, Z, V


def linearize(
    model: StateSpaceModel,
    params: PyTree,
    x: Array,
    u: PyTree,
    t: Array,
    dt: Array,
    *,
    nw: int | None = None,
    nv: int | None = None,
) -> Linearization:
    """All four matrices of eq. 3.19 at one operating point, by autodiff.

    ``A, W`` are taken at ``(x, u, t, dt)`` and ``Z, V`` at the same ``x`` (pass the predicted
    state for the thesis's choice). For additive noise ``W``/``V`` are identities; for general
    noise pass ``nw``/``nv`` (the lengths of ``w``/``v``).
    """
    n = x.shape[-1]
    _, A, W, _ = transition_and_jacobians(model, params, x, u, t, dt, nw or n)
    z, Z, V = observation_and_jacobians(model, params, x, u, t, nv or 0)
    m = z.shape[-1]
    W = jnp.eye(n, dtype=x.dtype) if W is None else W
    V = jnp.eye(m, dtype=x.dtype) if V is None else V
    return Linearization(A=A, W=W, Z=Z, V=V)
