"""Tests of jaxest.biped.kinematics and jaxest.biped.dynamics (appendix B, D; section 2.4, 3.2).

Independent references: the thesis's printed hand derivations (B.16–B.81, D.10, D.18, D.50,
D.51, D.61, D.62, eq. 3.24–3.26) coded here in NumPy, the Newton–Euler laws evaluated through
the COM kinematics (B.15 / B.35), central finite differences, and static equilibria.
"""

import jaxest  # noqa: F401  (float64 first)

import functools
import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxest.biped import dynamics as D
from jaxest.biped import kinematics as K
from jaxest.biped import params as P

PRM = P.DEFAULT
R = PRM.robot
H_COM = 0.9  # test assumption: planned COM height above the sole plane in T [m] (not in the thesis)
Y_FOOT = 0.1  # test assumption: lateral distance of E, F from T's origin [m]
BREAK_G = (0.0, -PRM.contact.gN_grenz, PRM.contact.gN1, PRM.contact.gN2, PRM.contact.gN3)
BREAK_V = (0.0, -PRM.contact.dgN_grenz)
MODELS_PLANES = [(m, p) for m in ("KMS", "KON") for p in ("V", "S")]


# ----------------------------------------------------------------------------------------------
# jitted helpers (compiled once per (model, plane))
# ----------------------------------------------------------------------------------------------
def _f(x, u, model, plane):
    return D.state_function(model, plane)(x, u, 0.0, PRM)


f_jit = jax.jit(_f, static_argnames=("model", "plane"))


@functools.partial(jax.jit, static_argnames=("model", "plane"))
def jac_ad(x, u, model, plane):
    return jax.jacfwd(_f, argnums=0)(x, u, model, plane)


@functools.partial(jax.jit, static_argnames=("model", "plane"))
def jac_fd(x, u, model, plane, h=1e-6):
    E = jnp.eye(6) * h
    X = jnp.concatenate([x + E, x - E])
    F = jax.vmap(lambda xx: _f(xx, u, model, plane))(X)
    return ((F[:6] - F[6:]) / (2 * h)).T


gaps_jit = jax.jit(K.contact_gaps, static_argnames=("plane",))


def standing_input(plane, support, h_com=H_COM, **kw):
    """Motionless plan: both feet flat on the sole plane z_T = 0 (double) or the left foot
    raised 5 cm (single); COM above the middle of the support (so phi = 0 at equilibrium)."""
    rE = [0.0, -Y_FOOT, 0.0]
    rF = [0.0, Y_FOOT, 0.0 if support == "double" else 0.05]
    x_mid = (-R.l1 + R.l2) / 2  # centre of the sole between A (heel) and B (toe) in x
    y_c = 0.0 if (support == "double" or plane == "S") else -Y_FOOT + (R.b1 - R.b2) / 2
    return D.static_input([x_mid, y_c, h_com], rE, rF, **kw)


def random_input(rng, support):
    """A plan with all rates nonzero (stance feet still on z_T = 0 / left foot raised)."""
    u = standing_input("V", support)
    U = lambda s, n=3: jnp.asarray(rng.uniform(-s, s, n))  # noqa: E731
    return u._replace(
        r_com=u.r_com + U(0.02),
        dr_com=U(0.2),
        ddr_com=U(2.0),
        dr_E=U(0.01),
        dr_F=U(0.05),
        beta=U(0.05, None),
        dbeta=U(0.3, None),
        ddbeta=U(2.0, None),
        alpha_r=U(0.01, None),
        alpha_l=U(0.01, None),
        dalpha_r=U(0.1, None),
        dalpha_l=U(0.1, None),
        F_K=jnp.asarray([rng.uniform(-50, 50), rng.uniform(-50, 50), rng.uniform(100, 500)]),
        M_K=U(20.0),
        F_L=jnp.asarray([rng.uniform(-50, 50), rng.uniform(-50, 50), rng.uniform(100, 500)]),
        M_L=U(20.0),
    )


def random_state(rng):
    return jnp.asarray(
        [
            rng.uniform(-0.005, 0.005),
            rng.uniform(-0.004, -0.0005),
            rng.uniform(-0.5, 0.5),
            rng.uniform(-0.05, 0.05),
            rng.uniform(-0.01, 0.01),
            rng.uniform(-0.01, 0.01),
        ]
    )


def near_breakpoint(x, u, plane, margin=2e-5):
    gN, dgN, _ = (np.asarray(a) for a in gaps_jit(x, u, R, plane))
    dg = np.min(np.abs(gN[:, None] - np.asarray(BREAK_G)[None, :]))
    closed = gN <= margin
    dv = np.min(np.abs(dgN[closed, None] - np.asarray(BREAK_V)[None, :])) if closed.any() else 1.0
    return dg < margin or dv < margin


def sample_cases(seed, support, plane, n):
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        x, u = random_state(rng), random_input(rng, support)
        if not near_breakpoint(x, u, plane):
            out.append((x, u))
    return out


@functools.partial(jax.jit, static_argnames=("plane",))
def _newton_equilibrium(u, h, plane):
    def res(q):
        return _f(jnp.array([q[0], q[1], h, 0.0, 0.0, 0.0]), u, "KON", plane)[3:5]

    def step(_, q):
        return q - jnp.linalg.solve(jax.jacfwd(res)(q), res(q))

    return jax.lax.fori_loop(0, 25, step, jnp.array([0.0, -1.5e-3]))


def equilibrium(u, plane, h=0.0):
    """KON standing equilibrium: solve ddphi = ddz = 0 for (phi, z) by Newton (velocities 0)."""
    q = _newton_equilibrium(u, h, plane)
    return jnp.array([q[0], q[1], h, 0.0, 0.0, 0.0])


# ----------------------------------------------------------------------------------------------
# Mass matrix: closed-form inverse D.50 and its phi-derivative D.51
# ----------------------------------------------------------------------------------------------
def dk_dphi_thesis(phi, r, plane):  # D.10 / D.18
    rh = r[1] if plane == "V" else r[0]
    return -r[2] * np.sin(phi) - rh * np.cos(phi), -r[2] * np.cos(phi) + rh * np.sin(phi)


@functools.partial(jax.jit, static_argnames=("plane",))
def _mass_checks(x, r_com, plane):
    u = D.static_input(r_com, jnp.array([0, -0.1, 0.0]), jnp.array([0, 0.1, 0.0]))
    M = D.mass_matrix(x, u, R, plane)
    Mi = D.mass_matrix_inverse(x, u, R, plane)
    dMi = jax.jacfwd(lambda xx: D.mass_matrix_inverse(xx, u, R, plane))(x)
    dk = jax.jacfwd(lambda p: jnp.stack(K.k_terms(p, r_com, plane)[:2]))(x[0])
    k12 = jnp.stack(K.k_terms(x[0], r_com, plane)[:2])
    return M, Mi, jnp.linalg.inv(M), jnp.linalg.eigvalsh(M), dMi, dk, k12


@pytest.mark.parametrize("plane", ["V", "S"])
def test_mass_matrix_inverse_closed_form(plane):
    rng = np.random.default_rng(1)
    th = R.theta(plane)
    for _ in range(20):
        x = jnp.asarray(rng.uniform(-1, 1, 6))
        r_com = jnp.asarray(rng.uniform(-0.3, 0.3, 3) + [0, 0, H_COM])
        M, Mi, Minv_ref, eig, dMi, dk, k12 = _mass_checks(x, r_com, plane)
        np.testing.assert_allclose(M, M.T, rtol=0, atol=0)
        assert bool(jnp.all(eig > 0))
        np.testing.assert_allclose(Mi, Minv_ref, rtol=1e-12, atol=1e-14)  # D.50
        # D.51: derivative of M^-1 w.r.t. phi via dk/dphi (D.10/D.18); zero for x_2..x_6
        k1, k2 = (float(a) for a in k12)
        d1, d2 = dk_dphi_thesis(float(x[0]), np.asarray(r_com), plane)
        D51 = np.array(
            [
                [0.0, -d2 / th, -d1 / th],
                [-d2 / th, 2 * k2 * d2 / th, (d1 * k2 + k1 * d2) / th],
                [-d1 / th, (d1 * k2 + k1 * d2) / th, 2 * k1 * d1 / th],
            ]
        )
        np.testing.assert_allclose(dMi[:, :, 0], D51, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(dMi[:, :, 1:], 0.0, atol=0)
        # dk/dphi of D.10 / D.18 vs autodiff of k_i1, k_i2 (B.17 / B.37)
        np.testing.assert_allclose(dk, [d1, d2], rtol=1e-12, atol=1e-15)


# ----------------------------------------------------------------------------------------------
# Kinematics vs the thesis's printed derivatives (appendix B) and D.61 / D.62
# ----------------------------------------------------------------------------------------------
def _com_jac_thesis(x, r, plane):  # B.16 / B.36
    k1, k2, _ = (float(a) for a in K.k_terms(x[0], r, plane))
    J = np.zeros((3, 6))
    hi = 1 if plane == "V" else 0
    J[hi, 0], J[hi, 2], J[2, 0], J[2, 1] = k1, 1.0, k2, 1.0
    return J


def _contact_extra_thesis(x, u, plane):
    """Additive parts of B.52–B.55 / B.72–B.75 (positions) and B.58–B.61 / B.78–B.81 (velocities):
    d r_j/dx - d r_E|F/dx, for j = A, B, C, D (columns phi and dphi only)."""
    phi, dphi = float(x[0]), float(x[3])
    tr, tl = phi + float(u.alpha_r), phi + float(u.alpha_l)
    wr, wl = dphi + float(u.dalpha_r), dphi + float(u.dalpha_l)
    hi = 1 if plane == "V" else 0
    if plane == "V":  # (lever, angle, rate) with sign: A: +b2, B: -b1, C: +b1, D: -b2
        spec = [(R.b2, tr, wr), (-R.b1, tr, wr), (R.b1, tl, wl), (-R.b2, tl, wl)]
    else:  # A: +l1, B: -l2 (B.73 by analogy), C: +l1, D: -l2 (B.75 by analogy)
        spec = [(R.l1, tr, wr), (-R.l2, tr, wr), (R.l1, tl, wl), (-R.l2, tl, wl)]
    pos, vel = [], []
    for s, t, w in spec:
        P_ = np.zeros((3, 6))
        P_[hi, 0], P_[2, 0] = s * np.sin(t), s * np.cos(t)
        V_ = np.zeros((3, 6))
        V_[hi, 0], V_[2, 0] = s * np.cos(t) * w, -s * np.sin(t) * w
        V_[hi, 3], V_[2, 3] = s * np.sin(t), s * np.cos(t)
        pos.append(P_)
        vel.append(V_)
    return np.stack(pos), np.stack(vel)


@functools.partial(jax.jit, static_argnames=("plane",))
def _kin_jacobians(x, u, plane):
    Jc = jax.jacfwd(lambda xx: K.com_position(xx, u, plane))(x)
    Jr = jax.jacfwd(lambda xx: K.contact_points(xx, u, R, plane)[0])(x)
    Jv = jax.jacfwd(lambda xx: K.contact_points(xx, u, R, plane)[1])(x)
    JEs = jax.jacfwd(lambda xx: jnp.stack(K.foot_nodes(xx, u, plane)))(x)  # rE, drE, rF, drF
    DD = K.jacobian_translation(x[0], u.r_com, plane).T @ K.rotation_IT(x[0], plane)
    h0 = D.h_vector(x, u._replace(ddbeta=jnp.zeros(())), R, jnp.zeros(3), jnp.zeros(3), plane)
    return Jc, Jr, Jv, JEs, DD, h0


@pytest.mark.parametrize("plane", ["V", "S"])
def test_kinematics_vs_thesis_derivatives(plane):
    rng = np.random.default_rng(2)
    for _ in range(5):
        x = jnp.asarray(rng.uniform(-0.5, 0.5, 6))
        u = random_input(rng, "double")
        Jc, Jr, Jv, JEs, DD, h0 = _kin_jacobians(x, u, plane)
        # B.16 / B.36
        np.testing.assert_allclose(Jc, _com_jac_thesis(x, u.r_com, plane), rtol=1e-12, atol=1e-15)
        # B.18 / B.19 / B.39 (node point E) and B.56 / B.76 columns 2..6 (its velocity)
        np.testing.assert_allclose(JEs[0], _com_jac_thesis(x, u.r_E, plane), rtol=1e-12, atol=1e-15)
        JdE = np.asarray(JEs[1])
        JpE = _com_jac_thesis(x, u.r_E, plane)  # B.56: d(dr_E)/d(dq) = d(r_E)/d(q), 0 w.r.t. z, y|x
        np.testing.assert_allclose(JdE[:, 3:], JpE[:, :3], rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(JdE[:, 1:3], 0.0, atol=0)
        # B.52–B.55 / B.72–B.75 and B.58–B.61 / B.78–B.81
        ext_p, ext_v = _contact_extra_thesis(x, u, plane)
        for j, foot in enumerate([0, 0, 2, 2]):
            np.testing.assert_allclose(Jr[j] - JEs[foot], ext_p[j], rtol=1e-12, atol=1e-14)
            np.testing.assert_allclose(Jv[j] - JEs[foot + 1], ext_v[j], rtol=1e-12, atol=1e-14)
        # D.61 / D.63: D_i = J_Ti^T A_ITi
        phi = float(x[0])
        r = np.asarray(u.r_com)
        c, s = np.cos(phi), np.sin(phi)
        if plane == "V":
            Dth = np.array([[0, r[2], -r[1]], [0, -s, c], [0, c, s]])
        else:
            Dth = np.array([[r[2], 0, -r[0]], [-s, 0, c], [c, 0, s]])
        np.testing.assert_allclose(DD, Dth, rtol=1e-12, atol=1e-15)
        # D.57–D.59 with D.62 (V; S by the same construction): h = -m D d for F_e = M_e = 0
        dphi = float(x[3])
        dr, ddr = np.asarray(u.dr_com), np.asarray(u.ddr_com)
        hi = 1 if plane == "V" else 0
        d = ddr.copy()
        d[hi] += 2 * dphi * dr[2] - dphi**2 * r[hi]
        d[2] += -2 * dphi * dr[hi] - dphi**2 * r[2]
        np.testing.assert_allclose(h0, -R.m * Dth @ d, rtol=1e-11, atol=1e-9)


def test_frames_match_log_format():
    """T's z axis in I is (0, sin phi_V, cos phi_V) / (sin phi_S, 0, cos phi_S) (LOG_FORMAT.md)."""
    phi, ez = 0.3, jnp.array([0, 0, 1.0])
    np.testing.assert_allclose(K.rotation_IT(phi, "V") @ ez, [0, np.sin(phi), np.cos(phi)])
    np.testing.assert_allclose(K.rotation_IT(phi, "S") @ ez, [np.sin(phi), 0, np.cos(phi)])
    np.testing.assert_allclose(K.omega_T(2.0, "V"), [-2.0, 0, 0])
    np.testing.assert_allclose(K.omega_T(2.0, "S"), [0, 2.0, 0])


# ----------------------------------------------------------------------------------------------
# Equations of motion: Newton–Euler through the COM kinematics, free fall
# ----------------------------------------------------------------------------------------------
@functools.partial(jax.jit, static_argnames=("model", "plane"))
def _newton_euler_terms(x, u, model, plane):
    ddq = _f(x, u, model, plane)[3:]
    if model == "KMS":
        Fe, Me = D.applied_wrench_kms(x, u, R, plane)
        f2 = D.f_kms(x, u, 0.0, PRM, plane=plane, mass_solve="linalg")
    else:
        Fe, Me = D.applied_wrench_kon(x, u, PRM, plane)
        f2 = D.f_kon(x, u, 0.0, PRM, plane=plane, mass_solve="linalg")
    a = K.com_acceleration(x, ddq, u, plane)
    dw = K.domega_body(ddq[0], u, plane)
    return ddq, Fe, Me, a, dw, f2


@pytest.mark.parametrize("model,plane", MODELS_PLANES)
def test_newton_euler_laws_hold(model, plane):
    """M ddq = h  <=>  m I ddr_COM = F_e (in-plane) and theta domega_m = M_e (plane axis)."""
    rng = np.random.default_rng(3)
    hi, ax = (1, 0) if plane == "V" else (0, 1)
    for support in ("double", "single"):
        for _ in range(4):
            x, u = random_state(rng), random_input(rng, support)
            ddq, Fe, Me, a, dw, f2 = _newton_euler_terms(x, u, model, plane)
            scale = float(jnp.max(jnp.abs(Fe))) + R.m * R.g
            np.testing.assert_allclose(R.m * a[hi], Fe[hi], rtol=0, atol=1e-10 * scale)
            np.testing.assert_allclose(R.m * a[2], Fe[2], rtol=0, atol=1e-10 * scale)
            np.testing.assert_allclose(R.theta(plane) * dw[ax], Me[ax], rtol=0, atol=1e-10 * scale)
            # the closed-form inverse D.50 and jnp.linalg.solve give the same accelerations
            np.testing.assert_allclose(f2[3:], ddq, rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("plane", ["V", "S"])
def test_free_fall(plane):
    u = standing_input(plane, "double")
    x = jnp.array([0.05, 0.3, 0.1, 0.7, -0.2, 0.4])  # feet 30 cm above ground, rotating
    ddq = f_jit(x, u, "KON", plane)[3:]
    a = K.com_acceleration(x, ddq, u, plane)
    hi = 1 if plane == "V" else 0
    np.testing.assert_allclose([a[hi], a[2], ddq[0]], [0.0, -R.g, 0.0], atol=1e-12)


# ----------------------------------------------------------------------------------------------
# State Jacobian: rows 1–3 (eq. 3.24–3.26) and autodiff vs finite differences
# ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("model,plane", MODELS_PLANES)
def test_first_three_rows_of_state_jacobian(model, plane):
    """Eq. 3.24–3.26 (printed with five entries in the text conversion; read as e_4, e_5, e_6)."""
    rng = np.random.default_rng(4)
    ref = np.hstack([np.zeros((3, 3)), np.eye(3)])
    for support in ("double", "single"):
        for _ in range(3):
            x, u = random_state(rng), random_input(rng, support)
            np.testing.assert_array_equal(jac_ad(x, u, model, plane)[:3], ref)


@pytest.mark.parametrize("model,plane", MODELS_PLANES)
def test_autodiff_jacobian_vs_finite_differences(model, plane):
    rtol = 1e-6
    for support in ("double", "single"):
        for x, u in sample_cases(10 + len(support), support, plane, 4):
            Ja = np.asarray(jac_ad(x, u, model, plane))
            Jf = np.asarray(jac_fd(x, u, model, plane))
            assert np.all(np.isfinite(Ja))
            # relative to the entry and to its row's scale (rows span 1e0 .. 1e5), plus the
            # finite-difference round-off floor eps |f| / h ~ 2e-10 |f| (rows that vanish)
            fmax = float(np.max(np.abs(np.asarray(f_jit(x, u, model, plane)))))
            tol = (rtol * (np.abs(Ja) + np.max(np.abs(Ja), axis=1, keepdims=True))
                   + 1e-8 * (1 + fmax))
            assert np.all(np.abs(Ja - Jf) <= tol), (support, np.max(np.abs(Ja - Jf) / tol))


def test_jacobian_finite_at_contact_breakpoints():
    """No NaN in the autodiff Jacobian when a contact point sits exactly on a breakpoint."""
    X = jnp.zeros((len(BREAK_G) + len(BREAK_V), 6))
    X = X.at[: len(BREAK_G), 1].set(jnp.array(BREAK_G))  # all four points at g_N = b, dg_N = 0
    X = X.at[len(BREAK_G) :, 1].set(-3e-3).at[len(BREAK_G) :, 4].set(jnp.array(BREAK_V))
    for plane in ("V", "S"):
        u = standing_input(plane, "double")
        for x in X:  # reuses the compiled jac_ad of this plane
            assert np.all(np.isfinite(np.asarray(jac_ad(x, u, "KON", plane))))


# ----------------------------------------------------------------------------------------------
# Physical sanity: standing still
# ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("plane", ["V", "S"])
@pytest.mark.parametrize("support", ["double", "single"])
def test_kon_standing_equilibrium(plane, support):
    u = standing_input(plane, support)
    x = equilibrium(u, plane)
    F = D.contact_point_forces(x, u, PRM, plane)
    mg = R.m * R.g
    assert abs(float(jnp.sum(F[:, 2])) / mg - 1.0) <= 1e-6
    np.testing.assert_allclose(F[:, 1 if plane == "V" else 0], 0.0, atol=1e-9)
    np.testing.assert_allclose(f_jit(x, u, "KON", plane), 0.0, atol=1e-9)
    # the equilibrium penetration lies in the spring's quadratic region (C.15):
    # c/(2 g_Ngrenz) g_N^2 = m g / n_points, n_points = 4 (double) or 2 (single)
    npts = 4 if support == "double" else 2
    g_eq = -np.sqrt(2 * PRM.contact.gN_grenz * mg / npts / PRM.contact.c_cont)
    gN = np.asarray(gaps_jit(x, u, R, plane)[0])
    closed = gN < 0.01
    assert closed.sum() == npts
    np.testing.assert_allclose(gN[closed], g_eq, rtol=1e-9)
    np.testing.assert_allclose(x[0], 0.0, atol=1e-12)


@pytest.mark.parametrize("plane", ["V", "S"])
def test_kms_standing_still(plane):
    """KMS with measured wrenches carrying the weight (and no net moment about the COM)."""
    mg = R.m * R.g
    u = standing_input(plane, "double")._replace(r_com=jnp.array([-0.05, 0.03, H_COM]))
    x = jnp.array([0.0, 0.01, 0.2, 0.0, 0.0, 0.0])
    rK, rL = K.sensor_points(x, u, R, plane)
    rc = K.com_position(x, u, plane)
    hi = 1 if plane == "V" else 0
    if plane == "V":  # split the weight by the lever rule: no moment, no torques needed
        lam = float((rL[hi] - rc[hi]) / (rL[hi] - rK[hi]))
        FK, FL = jnp.array([0, 0, lam * mg]), jnp.array([0, 0, (1 - lam) * mg])
        MK = ML = jnp.zeros(3)
    else:  # K and L have the same x: equal split, the ankle torques cancel the moment
        FK = FL = jnp.array([0, 0, mg / 2])
        MK = -jnp.cross(rK - rc, FK) * jnp.array([0, 1.0, 0])
        ML = -jnp.cross(rL - rc, FL) * jnp.array([0, 1.0, 0])
    u = u._replace(F_K=FK, F_L=FL, M_K=MK, M_L=ML)
    np.testing.assert_allclose(f_jit(x, u, "KMS", plane), 0.0, atol=1e-10)


# ----------------------------------------------------------------------------------------------
# Stiffness: eigenvalues of the KON state Jacobian at standing equilibria (recorded figures)
# ----------------------------------------------------------------------------------------------
def test_kon_equilibrium_eigenvalues_and_explicit_euler():
    dt = float(P.TIMES.dt)
    cp = PRM.contact
    rows = []
    for plane in ("V", "S"):
        for support in ("double", "single"):
            u = standing_input(plane, support)
            x = equilibrium(u, plane)
            J = np.asarray(jac_ad(x, u, "KON", plane))
            ev = np.linalg.eigvals(J)
            ev = ev[np.argsort(ev.real)]
            k1 = float(K.k_terms(x[0], u.r_com, plane)[0])
            # friction mode: d(ddh)/d(dh) = -(2 mu0 kappa/pi) g (1 + m k1^2/theta)  (M^-1_33 * sum)
            lam_fric = -2 * cp.mu0 * cp.kappa / np.pi * R.g * (1 + R.m * k1**2 / R.theta(plane))
            np.testing.assert_allclose(ev[0].real, lam_fric, rtol=1e-3)
            np.testing.assert_allclose(J[5, 5], lam_fric, rtol=1e-9)
            assert np.min(np.abs(ev)) < 1e-6  # horizontal translation does not act on the model
            assert np.all(ev.real <= 1e-9)  # no unstable continuous-time mode at equilibrium
            amp = np.abs(1 + dt * ev)
            assert amp.max() > 60  # explicit Euler at 2 ms: |1 + dt*lambda| ~ 69 (unstable)
            rows.append((plane, support, ev, dt * ev, amp.max()))
    print(f"\nKON state-Jacobian eigenvalues at standing equilibria "
          f"(COM {H_COM} m above the soles):")
    for plane, support, ev, dtev, amax in rows:
        s = ", ".join(f"{e.real:.4g}{e.imag:+.4g}j" for e in ev)
        print(f"  {plane} {support:6s}: lambda = [{s}]")
        print(f"  {'':8s}  dt*lambda(min re) = {dtev[0].real:.4g}, max |1+dt*lambda| = {amax:.4g}")


# ----------------------------------------------------------------------------------------------
# Inputs from the log format; jit / vmap / grad
# ----------------------------------------------------------------------------------------------
def _plan(T=4, seed=5):
    rng = np.random.default_rng(seed)
    a = lambda n: rng.uniform(-1, 1, (T, n))  # noqa: E731
    return {
        "com_position": a(3) * 0.01 + [0, 0, H_COM],
        "com_velocity": a(3),
        "com_acceleration": a(3),
        "right_foot_position": a(3) * 0.01 + [0, -0.1, 0],
        "right_foot_velocity": a(3),
        "left_foot_position": a(3) * 0.01 + [0, 0.1, 0],
        "left_foot_velocity": a(3),
        "torso_tilt": a(2),
        "torso_tilt_rate": a(2),
        "torso_tilt_acceleration": a(2),
        "torso_yaw": a(1)[:, 0],
        "foot_tilt_correction": a(4),
        "foot_tilt_correction_rate": a(4),
        "foot_height_correction": a(2) * 0.001,
        "stance_switch": None,
    }, {"force": a(3) * 100, "torque": a(3)}, {"force": a(3) * 100, "torque": a(3)}


def test_plane_input_from_log_fields():
    plan, wr, wl = _plan()
    for plane, ib, ia in (("V", 0, (0, 1)), ("S", 1, (2, 3))):
        u = D.plane_input(plan, plane, wr, wl)
        np.testing.assert_array_equal(u.beta, plan["torso_tilt"][:, ib])
        np.testing.assert_array_equal(u.ddbeta, plan["torso_tilt_acceleration"][:, ib])
        np.testing.assert_array_equal(u.alpha_r, plan["foot_tilt_correction"][:, ia[0]])
        np.testing.assert_array_equal(u.dalpha_l, plan["foot_tilt_correction_rate"][:, ia[1]])
        np.testing.assert_allclose(
            u.r_E[:, 2], plan["right_foot_position"][:, 2] + plan["foot_height_correction"][:, 0]
        )
        np.testing.assert_allclose(
            u.r_F[:, 2], plan["left_foot_position"][:, 2] + plan["foot_height_correction"][:, 1]
        )
        np.testing.assert_array_equal(u.r_E[:, :2], plan["right_foot_position"][:, :2])
        keepF = [0, 1, 1] if plane == "V" else [1, 0, 1]  # eq. E.12 / E.13
        keepM = [1, 0, 0] if plane == "V" else [0, 1, 0]  # eq. E.14 / E.15
        np.testing.assert_array_equal(u.F_K, wr["force"] * keepF)
        np.testing.assert_array_equal(u.M_L, wl["torque"] * keepM)
        # vmap over the time axis == a Python loop over steps
        X = jnp.zeros((4, 6)).at[:, 1].set(-0.002)
        out = jax.jit(jax.vmap(lambda x, uu: _f(x, uu, "KON", plane)))(X, u)
        step2 = jax.tree_util.tree_map(lambda a: a[2], u)
        np.testing.assert_allclose(out[2], f_jit(X[2], step2, "KON", plane), rtol=1e-12)
    # object-style plan, no wrenches, no height correction
    obj = types.SimpleNamespace(**{k: v for k, v in plan.items() if k != "foot_height_correction"})
    u = D.plane_input(obj, "S")
    np.testing.assert_array_equal(u.r_F, plan["left_foot_position"])
    assert u.F_K.shape == (4, 3) and float(jnp.abs(u.F_K).max()) == 0.0
    with pytest.raises(KeyError):
        D.plane_input({"com_position": [0, 0, 1]}, "V")


def test_jit_vmap_grad_through_models():
    rng = np.random.default_rng(6)
    X = jnp.stack([random_state(rng) for _ in range(8)])
    u = random_input(rng, "double")
    for model, plane in (("KMS", "V"), ("KON", "S")):  # the other two pairs are in grad below
        out = jax.jit(jax.vmap(lambda x: _f(x, u, model, plane)))(X)
        assert out.shape == (8, 6) and np.all(np.isfinite(np.asarray(out)))
        np.testing.assert_allclose(out[3], f_jit(X[3], u, model, plane), rtol=1e-12, atol=1e-12)

    def loss(params):
        return jnp.sum(jax.vmap(lambda x: D.f_kon(x, u, 0.0, params, plane="V"))(X) ** 2) + jnp.sum(
            jax.vmap(lambda x: D.f_kms(x, u, 0.0, params, plane="S"))(X) ** 2
        )

    g = jax.jit(jax.grad(loss))(PRM)
    leaves = jax.tree_util.tree_leaves(g)
    assert all(np.isfinite(np.asarray(leaf)) for leaf in leaves)
    assert float(g.contact.c_cont) != 0.0 and float(g.robot.m) != 0.0
    # state function via state_function(): the exact-arctan option and errors
    fe = D.state_function("KON", "S", exact_friction=True)
    assert fe(X[0], u, 0.0, PRM).shape == (6,)
    with pytest.raises(ValueError):
        D.state_function("LIPM", "V")
    with pytest.raises(ValueError):
        D.state_function("KON", "X")


def test_virtual_sensor_wrenches_balance_at_equilibrium():
    """E.16–E.23: at the standing equilibrium the virtual sensor forces carry the weight."""
    u = standing_input("S", "double")
    x = equilibrium(u, "S")
    FK, MK, FL, ML = D.virtual_sensor_wrenches(x, u, PRM, "S")
    np.testing.assert_allclose(FK[2] + FL[2], R.m * R.g, rtol=1e-9)
    # moment of the sole forces about K: the contact centroid lies (l2 - l1)/2 - u from K in x
    lever = (R.l2 - R.l1) / 2 - R.u
    np.testing.assert_allclose(MK[1], -lever * FK[2], rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("model", ["KMS", "KON"])
def test_each_plane_is_the_front_plane_model_of_its_mirrored_input(model):
    """``as_front_plane``: the side plane's model equals the front plane's on the input with
    x and y swapped (moments also negated) and the side plane's feet and inertia as data,
    on random states and plans in and out of contact, with the ground raised under some
    points and an external force; also as a vmap over the stacked planes (what the
    estimator runs), and in the Jacobians."""
    rng = np.random.default_rng(7)
    f_front = D.state_function(model, "V")
    for support in ("double", "single"):
        for _ in range(4):
            x = random_state(rng)
            u = random_input(rng, support)._replace(
                F_ext=jnp.asarray(rng.uniform(-30, 30, 3)),
                ground=jnp.asarray(rng.uniform(-1e-3, 1e-3, 4)))
            own = [f_jit(x, u, model, p) for p in ("V", "S")]
            mirrored = [D.as_front_plane(u, R, p) for p in ("V", "S")]
            for o, m in zip(own, mirrored):
                np.testing.assert_allclose(f_front(x, m, 0.0, PRM), o, rtol=1e-13, atol=1e-12)
            both = jax.tree_util.tree_map(lambda a, b: jnp.stack([a, b]), *mirrored)
            stacked = jax.vmap(lambda xi, ui: f_front(xi, ui, 0.0, PRM))(jnp.stack([x, x]), both)
            np.testing.assert_allclose(stacked, jnp.stack(own), rtol=1e-13, atol=1e-12)
            J = jax.jacfwd(lambda xx: f_front(xx, mirrored[1], 0.0, PRM))(x)
            np.testing.assert_allclose(J, jac_ad(x, u, model, "S"), rtol=1e-11, atol=1e-8)
    # the geometry is the robot's, so gradients with respect to it reach the side plane
    f_side = D.state_function(model, "S")
    g = jax.grad(lambda r: f_front(x, D.as_front_plane(u, r, "S"), 0.0,
                                   PRM._replace(robot=r))[3])(R)
    g_own = jax.grad(lambda r: f_side(x, u, 0.0, PRM._replace(robot=r))[3])(R)
    for a, b in zip(g, g_own):
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("model", ["KMS", "KON"])
def test_the_front_plane_in_components_is_the_thesis_form(model):
    """``f_front`` (what ``state_function(model, "V")`` and the estimators run) equals the
    thesis-form :func:`f_kon` / :func:`f_kms` built of 3-vectors, in both planes (the side
    plane through :func:`as_front_plane`), in and out of contact, on a ground raised under
    some points or given per pad (k, 4), with a push, with the exact friction law, and in
    the state Jacobian."""
    rng = np.random.default_rng(11)
    thesis = D.f_kon if model == "KON" else D.f_kms
    for support in ("double", "single"):
        for pads in (False, True):
            x = random_state(rng)
            ground = rng.uniform(-1e-3, 1e-3, (2, 4) if pads else 4)
            u = random_input(rng, support)._replace(
                F_ext=jnp.asarray(rng.uniform(-30, 30, 3)), ground=jnp.asarray(ground),
                dground=jnp.asarray(rng.uniform(-1e-2, 1e-2, ground.shape)))
            for plane in ("V", "S"):
                for exact in ((False, True) if model == "KON" else (False,)):
                    opt = {"exact_friction": exact} if model == "KON" else {}
                    ref = lambda xx: thesis(xx, u, 0.0, PRM, plane=plane, **opt)  # noqa: E731
                    uf = D.as_front_plane(u, R, plane)
                    new = lambda xx: D.f_front(xx, uf, 0.0, PRM, model=model, **opt)  # noqa: E731
                    np.testing.assert_allclose(new(x), ref(x), rtol=1e-13, atol=1e-12)
                    np.testing.assert_allclose(jax.jacfwd(new)(x), jax.jacfwd(ref)(x),
                                               rtol=1e-11, atol=1e-8)
            # no geometry: the front plane's own
            np.testing.assert_allclose(D.f_front(x, u, 0.0, PRM, model=model),
                                       thesis(x, u, 0.0, PRM, plane="V"), rtol=1e-13, atol=1e-12)
    with pytest.raises(ValueError, match="model"):
        D.f_front(x, u, 0.0, PRM, model="KOM")
