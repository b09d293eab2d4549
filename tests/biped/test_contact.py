"""Tests of jaxest.biped.contact: the C1 contact law of appendix C of the seed thesis.

References used here are independent of the library: the thesis's printed hand derivatives
(eq. C.59–C.63, C.64–C.66, C.67–C.70), coded below in NumPy, and jnp.arctan.
"""

import jaxest  # noqa: F401  (float64 first)

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxest.biped import contact as C
from jaxest.biped.params import CONTACT

CP = CONTACT
EPS = 1e-9  # distance from a breakpoint for the one-sided evaluations


# ----------------------------------------------------------------------------------------------
# Thesis hand derivatives (NumPy), eq. C.59, C.61, C.63, C.67–C.70
# ----------------------------------------------------------------------------------------------
def dFc_dg_hand(g):  # C.59
    c, gg = CP.c_cont, CP.gN_grenz
    return np.where(g > 0, 0.0, np.where(g > -gg, c / gg * g, -c))


def dFd_ddg_hand(v):  # C.63
    d, vg = CP.d_cont, CP.dgN_grenz
    return np.where(v > 0, 0.0, np.where(v > -vg, d / vg * v, -d))


def dsigma_dg_hand(g):  # C.61
    g3 = CP.gN3
    g1, g2 = g3 / 3, 2 * g3 / 3
    return np.select(
        [g > 0, g > g1, g > g2, g > g3],
        [0.0, 9 / (2 * g3**2) * g, 3 / (2 * g3), -9 / (2 * g3**2) * g + 9 / (2 * g3)],
        default=0.0,
    )


def dmu_ddgT_hand(v):  # C.67–C.70
    k, mu0, n = CP.kappa, CP.mu0, int(CP.n)
    a, da = k * v, k
    b = 1 + np.sqrt(1 + (k * v) ** 2)
    db = k**2 * v / np.sqrt(1 + (k * v) ** 2)
    y = a / b
    dy = (da * b - a * db) / b**2
    s = sum((-1) ** j * y ** (2 * j) for j in range(n + 1))
    return -4 * mu0 / np.pi * dy * s


# ----------------------------------------------------------------------------------------------
# C1 continuity at every breakpoint
# ----------------------------------------------------------------------------------------------
def _spring(g):
    return C.spring_force(g, CP)


def _damper(v):
    return C.damper_intermediate(v, CP)


def _sigma(g):
    return C.switching_function(g, CP)


BREAKPOINTS = [
    # (name, scalar function, breakpoint, bound on |second derivative| near it)
    ("F_c at 0", _spring, 0.0, CP.c_cont / CP.gN_grenz),
    ("F_c at -gNgrenz", _spring, -CP.gN_grenz, CP.c_cont / CP.gN_grenz),
    ("F~_d at 0", _damper, 0.0, CP.d_cont / CP.dgN_grenz),
    ("F~_d at -dgNgrenz", _damper, -CP.dgN_grenz, CP.d_cont / CP.dgN_grenz),
    ("sigma_d at 0", _sigma, 0.0, 9 / (2 * CP.gN3**2)),
    ("sigma_d at gN1", _sigma, CP.gN3 / 3, 9 / (2 * CP.gN3**2)),
    ("sigma_d at gN2", _sigma, 2 * CP.gN3 / 3, 9 / (2 * CP.gN3**2)),
    ("sigma_d at gN3", _sigma, CP.gN3, 9 / (2 * CP.gN3**2)),
]


@pytest.mark.parametrize("name,fun,b,d2max", BREAKPOINTS, ids=[b[0] for b in BREAKPOINTS])
def test_c1_continuity_at_breakpoints(name, fun, b, d2max):
    grad = jax.jit(jax.vmap(jax.grad(fun)))
    val = jax.jit(fun)
    pts = jnp.array([b - EPS, b, b + EPS])
    v = np.asarray(val(pts))
    d = np.asarray(grad(pts))
    dmax = np.max(np.abs(d)) + 1.0
    # values: the one-sided values differ only by the slope over 2*EPS
    assert abs(v[2] - v[0]) <= 2 * EPS * dmax * (1 + 1e-6) + 1e-12, (name, v)
    # first derivatives from both sides (jax.grad) agree: a jump would be O(dmax)
    assert abs(d[2] - d[0]) <= 2 * EPS * d2max * (1 + 1e-6) + 1e-9 * dmax, (name, d)
    assert abs(d[1] - d[0]) <= EPS * d2max * (1 + 1e-6) + 1e-9 * dmax, (name, d)
    assert abs(d[1] - d[2]) <= EPS * d2max * (1 + 1e-6) + 1e-9 * dmax, (name, d)
    # and equal the thesis's one-sided hand derivatives at the breakpoint
    hand = {"F_c": dFc_dg_hand, "F~_d": dFd_ddg_hand, "sigma_d": dsigma_dg_hand}[name.split()[0]]
    np.testing.assert_allclose(d, hand(np.asarray(pts)), rtol=1e-12, atol=1e-9 * dmax)


def test_breakpoint_values_and_limits():
    g3 = CP.gN3
    s = C.switching_function(jnp.array([1e-3, 0.0, g3 / 3, 2 * g3 / 3, g3, 2 * g3]), CP)
    np.testing.assert_allclose(s, [0, 0, 0.25, 0.75, 1, 1], atol=1e-15)
    Fc = C.spring_force(jnp.array([1e-3, 0.0, -CP.gN_grenz, -0.01]), CP)
    np.testing.assert_allclose(
        Fc, [0, 0, 0.5 * CP.c_cont * CP.gN_grenz, CP.c_cont * (0.01 - 0.5 * CP.gN_grenz)],
        rtol=1e-14,
    )
    Fd = C.damper_intermediate(jnp.array([1e-3, 0.0, -CP.dgN_grenz]), CP)
    np.testing.assert_allclose(Fd, [0, 0, 0.5 * CP.d_cont * CP.dgN_grenz], rtol=1e-14)


def test_normal_force_c1_in_both_arguments():
    """f_contN(g_N, dg_N) is C1 across each breakpoint line in both arguments."""
    gfun = jax.jit(jax.vmap(jax.grad(C.normal_force, argnums=(0, 1)), in_axes=(0, 0, None)))
    Fd_max = CP.d_cont * 0.01  # |F~_d| for |dg_N| <= 1 cm/s
    # bounds on the second derivatives (piecewise constant / linear terms of C.59–C.63)
    d2_gg = CP.c_cont / CP.gN_grenz + 9 / (2 * CP.gN3**2) * Fd_max
    d2_gv = 3 / (2 * abs(CP.gN3)) * CP.d_cont  # |sigma_d'| |F~_d'| <= 3/(2|g_N3|) d_cont
    d2_vv = CP.d_cont / CP.dgN_grenz
    jump_g, jump_v = 1e-9 * CP.c_cont, 1e-9 * CP.d_cont  # a real jump would be O(c), O(d)
    for b in [0.0, -CP.gN_grenz, CP.gN3 / 3, 2 * CP.gN3 / 3, CP.gN3]:
        for v in [-0.01, -0.002, 0.0005]:
            g = jnp.array([b - EPS, b + EPS])
            dg, dv = gfun(g, jnp.full(2, v), CP)
            assert abs(dg[1] - dg[0]) <= 2 * EPS * d2_gg + jump_g, (b, v, dg)
            assert abs(dv[1] - dv[0]) <= 2 * EPS * d2_gv + jump_v, (b, v, dv)
    for b in [0.0, -CP.dgN_grenz]:
        for g0 in [-0.01, -0.003, -0.001]:
            v = jnp.array([b - EPS, b + EPS])
            dg, dv = gfun(jnp.full(2, g0), v, CP)
            assert abs(dg[1] - dg[0]) <= 2 * EPS * d2_gv + jump_g, (b, g0, dg)
            assert abs(dv[1] - dv[0]) <= 2 * EPS * d2_vv + jump_v, (b, g0, dv)


# ----------------------------------------------------------------------------------------------
# Autodiff vs the thesis's hand derivatives on random points
# ----------------------------------------------------------------------------------------------
def test_autodiff_vs_thesis_derivatives_random():
    rng = np.random.default_rng(0)
    N = 2000
    g = rng.uniform(-0.010, 0.002, N)
    v = rng.uniform(-0.010, 0.003, N)
    w = np.concatenate([rng.uniform(-0.005, 0.005, N // 2), rng.uniform(-0.5, 0.5, N - N // 2)])

    # components (C.59, C.61, C.63)
    np.testing.assert_allclose(
        jax.vmap(jax.grad(_spring))(g), dFc_dg_hand(g), rtol=1e-12, atol=1e-6
    )
    np.testing.assert_allclose(
        jax.vmap(jax.grad(_damper))(v), dFd_ddg_hand(v), rtol=1e-12, atol=1e-8
    )
    np.testing.assert_allclose(
        jax.vmap(jax.grad(_sigma))(g), dsigma_dg_hand(g), rtol=1e-12, atol=1e-8
    )

    # normal force (C.56, C.57, C.60, C.62) and tangential force (C.64–C.66)
    Fd = np.asarray(C.damper_intermediate(v, CP))
    sig = np.asarray(C.switching_function(g, CP))
    fN = np.asarray(C.normal_force(g, v, CP))
    mu = np.asarray(C.friction_coefficient(w, CP))
    dfN_dg = dFc_dg_hand(g) + dsigma_dg_hand(g) * Fd
    dfN_dv = sig * dFd_ddg_hand(v)
    jac_N = jax.vmap(jax.grad(C.normal_force, argnums=(0, 1)), in_axes=(0, 0, None))(g, v, CP)
    np.testing.assert_allclose(jac_N[0], dfN_dg, rtol=1e-11, atol=1e-5)
    np.testing.assert_allclose(jac_N[1], dfN_dv, rtol=1e-11, atol=1e-7)

    jac_T = jax.vmap(
        jax.grad(C.tangential_force, argnums=(0, 1, 2)), in_axes=(0, 0, 0, None)
    )(g, v, w, CP)
    np.testing.assert_allclose(jac_T[0], mu * dfN_dg, rtol=1e-11, atol=1e-5)  # C.64
    np.testing.assert_allclose(jac_T[1], mu * dfN_dv, rtol=1e-11, atol=1e-7)  # C.65
    np.testing.assert_allclose(jac_T[2], dmu_ddgT_hand(w) * fN, rtol=1e-10, atol=1e-5)  # C.66/C.67

    # dmu/d dg_T itself (C.67–C.70) and its value at 0: -2 mu0 kappa / pi
    dmu = jax.vmap(jax.grad(lambda s: C.friction_coefficient(s, CP)))(w)
    np.testing.assert_allclose(dmu, dmu_ddgT_hand(w), rtol=1e-11, atol=1e-9)
    np.testing.assert_allclose(
        jax.grad(lambda s: C.friction_coefficient(s, CP))(0.0), -2 * CP.mu0 * CP.kappa / np.pi,
        rtol=1e-14,
    )


# ----------------------------------------------------------------------------------------------
# arctan series (C.52–C.55) vs jnp.arctan
# ----------------------------------------------------------------------------------------------
def test_arctan_series_vs_exact():
    n = int(CP.n)
    # (a) the Taylor series' own domain |x| <= 1 (eq. C.43): |y| <= tan(pi/8), error < 2e-10
    x = jnp.linspace(-1.0, 1.0, 2001)
    err = np.abs(np.asarray(C.arctan_series(x, CP.n) - jnp.arctan(x)))
    assert err.max() <= 2 * np.tan(np.pi / 8) ** (2 * n + 3) / (2 * n + 3) + 1e-16
    assert err.max() < 2e-10
    # (b) everywhere the error is bounded by the first omitted term (alternating series)
    x = jnp.concatenate([-jnp.logspace(-6, 6, 3000), jnp.logspace(-6, 6, 3000)])
    y = np.asarray(x / (1 + jnp.sqrt(1 + x * x)))
    bound = 2 * np.abs(y) ** (2 * n + 3) / (2 * n + 3)
    err = np.abs(np.asarray(C.arctan_series(x, CP.n) - jnp.arctan(x)))
    assert np.all(err <= bound * (1 + 1e-9) + 1e-15)
    # (c) more terms converge to arctan; n = 0 is the first term only
    np.testing.assert_allclose(C.arctan_series(x, 63.0), jnp.arctan(x), atol=2.5e-2)
    np.testing.assert_allclose(C.arctan_series(0.5, 0.0), 2 * 0.5 / (1 + np.sqrt(1.25)), rtol=1e-15)
    # (d) friction coefficient: series vs exact over the practical slip range |dg_T| <= 1 mm/s
    w = jnp.linspace(-1e-3, 1e-3, 1001)
    np.testing.assert_allclose(
        C.friction_coefficient(w, CP), C.friction_coefficient(w, CP, exact=True), atol=3e-10
    )
    # (e) with n = 10 the series saturates at (4 mu0/pi) sum_k (-1)^k/(2k+1) = 1.0276 mu0, not mu0
    lim = 4 / np.pi * sum((-1) ** k / (2 * k + 1) for k in range(n + 1))
    np.testing.assert_allclose(-C.friction_coefficient(1e9, CP), lim * CP.mu0, rtol=1e-6)
    np.testing.assert_allclose(-C.friction_coefficient(1e9, CP, exact=True), CP.mu0, rtol=1e-6)


def test_arctan_series_derivatives_are_the_series_own():
    """The series' closed-form derivative (a geometric sum) equals the derivative of the
    truncated sum written out term by term, for no term, a few, the thesis's n, all 64 and
    beyond (truncated at 64 terms); its second derivative matches finite differences of the
    first (what a tuning gradient through the model's Jacobian needs)."""
    x = jnp.concatenate([-jnp.logspace(-6, 4, 400), jnp.zeros(1), jnp.logspace(-6, 4, 400)])
    y = x / (1 + jnp.sqrt(1 + x * x))
    dy = jax.vmap(jax.grad(lambda v: v / (1 + jnp.sqrt(1 + v * v))))(x)
    for n in (-1.0, 0.0, 3.0, float(CP.n), 63.0, 80.0):
        m = int(min(max(np.floor(n) + 1, 0), C.N_SERIES_MAX))
        plain = sum((-1) ** k * y ** (2 * k) for k in range(m)) if m else jnp.zeros_like(y)
        d = jax.vmap(jax.grad(lambda v: C.arctan_series(v, n)))(x)
        np.testing.assert_allclose(d, 2 * plain * dy, rtol=1e-10, atol=1e-300)
        h = 1e-6
        for x0 in (-3.0, -0.2, 0.0, 0.4, 5.0):
            fd = (jax.grad(lambda v: C.arctan_series(v, n))(x0 + h)
                  - jax.grad(lambda v: C.arctan_series(v, n))(x0 - h)) / (2 * h)
            d2 = jax.grad(jax.grad(lambda v: C.arctan_series(v, n)))(x0)
            np.testing.assert_allclose(d2, fd, rtol=1e-6, atol=1e-8)
    assert not np.any(np.isnan(np.asarray(jax.jacfwd(jax.grad(
        lambda v: C.arctan_series(v, CP.n)))(jnp.zeros(())))))


def test_friction_monotone_odd_bounded():
    w = jnp.linspace(-1.0, 1.0, 20001)
    mu = np.asarray(C.friction_coefficient(w, CP))
    assert np.all(np.diff(mu) < 0)
    np.testing.assert_allclose(mu, -mu[::-1], atol=1e-12)
    assert np.abs(mu).max() < 1.03 * CP.mu0


# ----------------------------------------------------------------------------------------------
# Physics, broadcasting, jit / vmap / grad, no NaN
# ----------------------------------------------------------------------------------------------
def test_signs_and_open_contact():
    g = jnp.linspace(-0.02, 0.01, 301)[:, None]
    v = jnp.linspace(-0.05, 0.05, 101)[None, :]
    fN = np.asarray(C.normal_force(g, v, CP))
    assert fN.shape == (301, 101)
    assert np.all(fN >= 0)
    assert np.all(fN[np.asarray(g[:, 0]) > 0] == 0)
    fT = np.asarray(C.tangential_force(-0.003, 0.0, jnp.array([-0.1, 0.0, 0.1]), CP))
    assert fT[0] > 0 and fT[1] == 0 and fT[2] < 0  # opposes the sliding velocity


def test_broadcasting_shapes():
    fN, fT = C.contact_forces(jnp.zeros((5, 1)) - 1e-3, jnp.zeros((1, 4)), jnp.ones(4) * 1e-3, CP)
    assert fN.shape == (5, 4) and fT.shape == (5, 4)
    assert C.friction_coefficient(jnp.zeros((2, 3, 4)), CP).shape == (2, 3, 4)
    assert C.normal_force(-1e-3, 0.0, CP).shape == ()


def test_no_nan_gradients_anywhere():
    """Gradients w.r.t. inputs and parameters are finite at breakpoints, 0 and far out."""
    special = [0.0, -CP.gN_grenz, CP.gN3 / 3, 2 * CP.gN3 / 3, CP.gN3, -CP.dgN_grenz,
               1e3, -1e3, 1e-300]
    pts = jnp.array(special)
    G = jnp.broadcast_to(pts[:, None, None], (9, 9, 9)).ravel()
    V = jnp.broadcast_to(pts[None, :, None], (9, 9, 9)).ravel()
    W = jnp.broadcast_to(pts[None, None, :], (9, 9, 9)).ravel()

    def scalar(g, v, w, cp):
        fN, fT = C.contact_forces(g, v, w, cp)
        return fN + fT

    for exact in (False, True):
        f = lambda g, v, w, cp: scalar(g, v, w, cp) if not exact else (  # noqa: E731
            C.normal_force(g, v, cp) + C.tangential_force(g, v, w, cp, exact=True)
        )
        grads = jax.jit(
            jax.vmap(jax.grad(f, argnums=(0, 1, 2, 3)), in_axes=(0, 0, 0, None))
        )(G, V, W, CP)
        for leaf in jax.tree_util.tree_leaves(grads):
            assert np.all(np.isfinite(np.asarray(leaf)))
    # forward mode too (the EKF uses jacfwd)
    J = jax.jacfwd(lambda g: C.contact_forces(g, V, W, CP)[1])(G)
    assert np.all(np.isfinite(np.asarray(J)))


def test_jit_vmap_grad_params():
    def loss(cp):
        g = jnp.linspace(-0.008, 0.001, 50)
        return jnp.sum(C.tangential_force(g, -1e-3, 2e-4, cp) ** 2 + C.normal_force(g, -2e-3, cp))

    val, grad = jax.jit(jax.value_and_grad(loss))(CP)
    assert np.isfinite(val)
    for leaf in jax.tree_util.tree_leaves(grad):
        assert np.isfinite(np.asarray(leaf))
    assert grad.n == 0.0  # n is a discrete parameter stored as float: zero gradient
    batch = jax.tree_util.tree_map(lambda a: jnp.stack([a, 1.2 * a]), CP)
    out = jax.vmap(lambda cp: C.normal_force(-3e-3, -1e-2, cp))(batch)
    assert out.shape == (2,) and out[1] > out[0]
