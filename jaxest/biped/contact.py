"""The C1-smooth contact law of the seed thesis (section 2.3, appendix C, table F.2).

Normal direction (unilateral constraint regularised by a spring-damper with quadratic
transition regions):

* spring                F_c(g_N)          eq. C.4, C.14–C.16
* damper intermediate   F~_d(dg_N)        eq. C.5, C.17–C.19
* switching function    sigma_d(g_N)      eq. C.6, C.36–C.40 (thresholds g_N1, g_N2, g_N3, C.1)
* normal force          f_contN = F_c + sigma_d F~_d                       eq. 2.4, 2.5, C.2, C.3

Tangential direction (Coulomb friction regularised by arctan):

* friction coefficient  mu(dg_T) = -(2 mu0/pi) arctan(kappa dg_T)           eq. C.42
  evaluated, as in the thesis, by the half-angle series
  mu = -(4 mu0/pi) sum_{k=0}^{n} (-1)^k y^{2k+1}/(2k+1), y = kappa dg_T/(1+sqrt(1+(kappa dg_T)^2))
                                                                           eq. C.52–C.55
  or, optionally (``exact=True``), with ``jnp.arctan``;
* tangential force      f_contT = mu(dg_T) f_contN                          eq. 2.6, C.41

Sign conventions (appendix C / D.33): g_N is the gap (> 0 open, < 0 penetration) = the contact
point's height above the ground z_I = 0, dg_N its rate, dg_T the tangential sliding velocity of
the contact point in I. f_contN >= 0 pushes the robot up; f_contT opposes dg_T.

All functions are pure, broadcast over array arguments, and work under ``jit``, ``vmap`` and
``grad``. The piecewise definitions use the "double where" pattern: every branch is evaluated on
an input that is replaced by a point inside that branch's own region wherever the branch is not
selected, so no inactive branch can produce inf/NaN in the value or in a gradient. (All branches
here are polynomials, so this is a safeguard rather than a necessity.) At a breakpoint the
selected branch is the one the thesis assigns (the "<=" side); the law is C1 there, so value and
first derivative agree with the other side.

Derivatives are never hand-coded here: they come from autodiff. The thesis's printed
derivatives (C.59–C.63, C.67–C.70) are used in the tests as independent references.
"""

from __future__ import annotations

from functools import partial
from typing import Any

import jaxest  # noqa: F401  (enables jax_enable_x64 before any array is created)
import jax
import jax.numpy as jnp

from jaxest.biped.params import ContactParams

Array = Any

N_SERIES_MAX = 64
"""Static length of the arctan series loop: terms k = 0 .. N_SERIES_MAX-1 are evaluated and
those with k > n are masked out, so ``n`` may be a traced float (differentiable PyTree leaf).
Values n >= N_SERIES_MAX are truncated to N_SERIES_MAX terms (pass a larger ``n_max``)."""


def _f64(x: Array) -> Array:
    return jnp.asarray(x, dtype=jnp.float64)


def _branch(cond: Array, x: Array, safe: Array) -> Array:
    """First half of the double-where: ``x`` where ``cond``, else a safe in-region value."""
    return jnp.where(cond, x, safe)


# ----------------------------------------------------------------------------------------------
# Normal direction
# ----------------------------------------------------------------------------------------------
def _one_sided_quadratic(x: Array, k: Array, width: Array) -> Array:
    """The C1 shape shared by spring and damper: 0 for x > 0, k x^2 / (2 width) on
    (-width, 0], and the tangent line -k x - k width / 2 below (double where: no NaN grads)."""
    quad = (x > -width) & (x <= 0.0)
    xq = _branch(quad, x, -0.5 * width)
    f_quad = k / (2.0 * width) * xq**2
    f_lin = -k * x - 0.5 * k * width
    return jnp.where(x > 0.0, jnp.zeros_like(x), jnp.where(quad, f_quad, f_lin))


def spring_force(g_N: Array, cp: ContactParams) -> Array:
    """Spring force F_c(g_N) [N], eq. C.4 with C.14–C.16.

    F_c = 0                                    for g_N > 0
        = c_cont / (2 g_Ngrenz) g_N^2          for -g_Ngrenz < g_N <= 0
        = -c_cont g_N - c_cont g_Ngrenz / 2    for g_N <= -g_Ngrenz

    Args: g_N [m] (any shape); cp contact parameters. Returns an array of g_N's shape.
    """
    return _one_sided_quadratic(_f64(g_N), cp.c_cont, cp.gN_grenz)  # C.14-C.16 / C.4


def static_penetration(force: Array, cp: ContactParams) -> Array:
    """The gap g_N (< 0) [m] at which the spring alone carries ``force`` [N] (> 0): the
    inverse of :func:`spring_force` (the damper carries nothing at rest)."""
    F = _f64(force)
    quad = -jnp.sqrt(2.0 * cp.gN_grenz * jnp.maximum(F, 0.0) / cp.c_cont)
    lin = -(F / cp.c_cont + 0.5 * cp.gN_grenz)
    return jnp.where(F <= 0.5 * cp.c_cont * cp.gN_grenz, quad, lin)


def damper_intermediate(dg_N: Array, cp: ContactParams) -> Array:
    """Damper intermediate F~_d(dg_N) [N], eq. C.5 with C.17–C.19.

    F~_d = 0                                       for dg_N > 0
         = d_cont / (2 dg_Ngrenz) dg_N^2           for -dg_Ngrenz < dg_N <= 0
         = -d_cont dg_N - d_cont dg_Ngrenz / 2     for dg_N <= -dg_Ngrenz

    Args: dg_N [m/s] (any shape). Returns an array of dg_N's shape.
    """
    return _one_sided_quadratic(_f64(dg_N), cp.d_cont, cp.dgN_grenz)  # C.17-C.19 / C.5


def switching_function(g_N: Array, cp: ContactParams) -> Array:
    """Switching function sigma_d(g_N) [-], eq. C.6 with C.36–C.40 (g_N1, g_N2 from C.1).

    sigma_d = 0                                              for g_N > 0
            = 9/(4 g_N3^2) g_N^2                             for g_N1 < g_N <= 0
            = 3/(2 g_N3) g_N - 1/4                           for g_N2 < g_N <= g_N1
            = -9/(4 g_N3^2) g_N^2 + 9/(2 g_N3) g_N - 5/4     for g_N3 < g_N <= g_N2
            = 1                                              for g_N <= g_N3

    with g_N1 = g_N3/3, g_N2 = 2 g_N3/3 (g_N3 < 0). Args: g_N [m]. Returns g_N's shape.
    """
    g = _f64(g_N)
    g3 = cp.gN3
    g1, g2 = g3 / 3.0, 2.0 * g3 / 3.0
    r2 = (g > g1) & (g <= 0.0)
    r3 = (g > g2) & (g <= g1)
    r4 = (g > g3) & (g <= g2)
    x2 = _branch(r2, g, 0.5 * g1)
    x3 = _branch(r3, g, 0.5 * (g1 + g2))
    x4 = _branch(r4, g, 0.5 * (g2 + g3))
    s2 = 9.0 / (4.0 * g3**2) * x2**2  # C.37
    s3 = 3.0 / (2.0 * g3) * x3 - 0.25  # C.38
    s4 = -9.0 / (4.0 * g3**2) * x4**2 + 9.0 / (2.0 * g3) * x4 - 1.25  # C.39
    zero, one = jnp.zeros_like(g), jnp.ones_like(g)
    return jnp.where(
        g > 0.0,
        zero,  # C.36
        jnp.where(r2, s2, jnp.where(r3, s3, jnp.where(r4, s4, one))),  # C.40
    )


def damper_force(g_N: Array, dg_N: Array, cp: ContactParams) -> Array:
    """Damper force F_d(g_N, dg_N) = sigma_d(g_N) F~_d(dg_N) [N], eq. 2.4 / C.3. Broadcasts."""
    return switching_function(g_N, cp) * damper_intermediate(dg_N, cp)


def normal_force(g_N: Array, dg_N: Array, cp: ContactParams) -> Array:
    """Normal contact force f_contN = F_c(g_N) + sigma_d(g_N) F~_d(dg_N) [N], eq. 2.5 / C.2.

    Args: g_N [m], dg_N [m/s] (broadcast against each other). Returns the broadcast shape;
    f_contN >= 0 everywhere and = 0 for g_N > 0.
    """
    return spring_force(g_N, cp) + damper_force(g_N, dg_N, cp)


# ----------------------------------------------------------------------------------------------
# Tangential direction
# ----------------------------------------------------------------------------------------------
@partial(jax.custom_jvp, nondiff_argnums=(2,))
def _odd_series(y: Array, n: Array, n_max: int) -> Array:
    """y sum_{k=0}^{n} (-y^2)^k / (2k + 1) over k < n_max (eq. C.54 without its factor 2):
    the polynomial in t = -y^2 by Estrin's scheme over all n_max coefficients at once (those
    with k > n are exactly 0), log2(n_max) fused vector operations."""
    t = -(y * y)
    size = 1 << max(0, (int(n_max) - 1).bit_length())  # next power of two >= n_max
    k = jnp.arange(size, dtype=jnp.float64)
    coef = jnp.where((k <= n) & (k < n_max), 1.0 / (2.0 * k + 1.0), 0.0)  # (size,)
    terms = jnp.broadcast_to(coef, t.shape + (size,))
    power = t[..., None]  # t^(2^level)
    while terms.shape[-1] > 1:  # Estrin: pairs c_even + c_odd * t^(2^level)
        pairs = terms.reshape(terms.shape[:-1] + (terms.shape[-1] // 2, 2))
        terms = pairs[..., 0] + pairs[..., 1] * power
        power = power * power
    return y * terms[..., 0]


@_odd_series.defjvp
def _odd_series_jvp(n_max: int, primals: tuple, tangents: tuple) -> tuple[Array, Array]:
    """The derivative in closed form, a geometric sum: d/dy sum_{k<m} (-1)^k y^(2k+1)/(2k+1)
    = sum_{k<m} (-y^2)^k = (1 - (-y^2)^m) / (1 + y^2) with m the number of terms kept. The
    series is piecewise constant in n, so n has no derivative. Autodiff of Estrin's scheme
    carried all n_max coefficients through every tangent (six under ``jax.jacfwd`` of a plane's
    model), two thirds of the model's Jacobian; this is one power per point."""
    y, n = primals
    dy = tangents[0]
    m = jax.lax.stop_gradient(jnp.clip(jnp.floor(n), -1.0, n_max - 1.0) + 1.0)  # terms kept
    y2 = y * y
    sign = 1.0 - 2.0 * jnp.mod(m, 2.0)  # (-1)^m
    slope = (1.0 - sign * jnp.power(y2, jnp.maximum(m, 1.0))) / (1.0 + y2)
    return _odd_series(y, n, n_max), jnp.where(m >= 1.0, slope, 0.0) * dy


def arctan_series(x: Array, n: Array, *, n_max: int = N_SERIES_MAX) -> Array:
    """arctan(x) by the half-angle series of eq. C.52–C.54, truncated after the term k = n.

    arctan(x) = 2 arctan(y) ~ 2 sum_{k=0}^{n} (-1)^k y^{2k+1} / (2k+1),
    y = x / (1 + sqrt(1 + x^2)),  |y| < 1 for all real x.

    The truncation error is bounded by the first omitted term (alternating series):
    |series - arctan(x)| <= 2 |y|^{2n+3} / (2n+3).

    Args:
        x: any shape. n: last index (scalar, may be a traced float; terms k > n are masked).
        n_max: static number of terms evaluated (k = 0 .. n_max-1); n >= n_max truncates.
    Returns: array of x's shape. The value is Estrin's scheme over all n_max coefficients
    (:func:`_odd_series`; a loop of n_max dependent steps was the most expensive part of the
    contact law), its derivative the series' own closed form, a geometric sum. No powers of
    negative numbers, finite derivatives of every order everywhere.
    """
    x = _f64(x)
    y = x / (1.0 + jnp.sqrt(1.0 + x * x))  # C.53
    return 2.0 * _odd_series(y, _f64(n), int(n_max))  # C.54


def friction_coefficient(
    dg_T: Array, cp: ContactParams, *, exact: bool = False, n_max: int = N_SERIES_MAX
) -> Array:
    """Regularised friction coefficient mu(dg_T) [-].

    ``exact=False`` (thesis, eq. C.55): -(4 mu0/pi) sum_{k=0}^{n} (-1)^k y^{2k+1}/(2k+1) with
    y = kappa dg_T / (1 + sqrt(1 + (kappa dg_T)^2)).
    ``exact=True`` (eq. C.42): -(2 mu0/pi) arctan(kappa dg_T).

    Args: dg_T [m/s] (any shape). Returns dg_T's shape. Odd, decreasing in dg_T, slope
    -2 mu0 kappa / pi at 0; |mu| -> mu0 (exact) or slightly above mu0 (series, n finite) as
    |dg_T| -> inf.
    """
    a = cp.kappa * _f64(dg_T)
    if exact:
        return -(2.0 * cp.mu0 / jnp.pi) * jnp.arctan(a)
    return -(2.0 * cp.mu0 / jnp.pi) * arctan_series(a, cp.n, n_max=n_max)


def tangential_force(
    g_N: Array,
    dg_N: Array,
    dg_T: Array,
    cp: ContactParams,
    *,
    exact: bool = False,
    n_max: int = N_SERIES_MAX,
) -> Array:
    """Tangential contact force f_contT = mu(dg_T) f_contN(g_N, dg_N) [N], eq. 2.6 / C.41.

    Args: g_N [m], dg_N [m/s], dg_T [m/s], broadcast together. Returns the broadcast shape.
    """
    return friction_coefficient(dg_T, cp, exact=exact, n_max=n_max) * normal_force(g_N, dg_N, cp)


def contact_forces(
    g_N: Array,
    dg_N: Array,
    dg_T: Array,
    cp: ContactParams,
    *,
    exact: bool = False,
    n_max: int = N_SERIES_MAX,
) -> tuple[Array, Array]:
    """Both contact forces ``(f_contN, f_contT)`` [N] of one or many contact points.

    Shares the normal force between the two (eq. 2.5, 2.6). Args broadcast together.
    """
    fN = normal_force(g_N, dg_N, cp)
    mu = friction_coefficient(dg_T, cp, exact=exact, n_max=n_max)
    return fN, mu * fN
