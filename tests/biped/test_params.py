"""Tests of jaxest.biped.params: the tables of appendix F of the seed thesis."""

import jaxest  # noqa: F401  (float64 first)

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxest.biped import params as P

COMBOS = list(itertools.product(("SIM", "REAL"), ("KMS", "KON"), ("ACC", "FULL"), ("V", "S")))


def test_table_f1_values_si():
    r = P.LOLA
    assert r.m == 60.885 and r.g == 9.81
    assert r.theta_V == 10.66 and r.theta_S == 10.66
    assert (r.b1, r.b2, r.l1, r.l2) == (0.110, 0.110, 0.235, 0.045)
    assert (r.u, r.v, r.w) == (-0.105, 0.0, 0.038)
    assert r.theta("V") == r.theta_V and r.theta("S") == r.theta_S
    assert (P.TIMES.t0, P.TIMES.te, P.TIMES.dt) == (0.0, 10.0, 0.002)
    for leaf in jax.tree_util.tree_leaves(P.DEFAULT):
        assert np.asarray(leaf).dtype == np.float64


def test_table_f2_values_and_eq_c1():
    c = P.CONTACT
    assert (c.c_cont, c.d_cont, c.mu0) == (3e5, 2.4e3, 1.0)
    assert (c.gN_grenz, c.dgN_grenz, c.gN3, c.kappa, c.n) == (2e-3, 3e-3, -6e-3, 1e3, 10.0)
    # the table's g_N1, g_N2 satisfy eq. C.1, which the contact law uses
    assert np.isclose(c.gN1, P.CONTACT_TABLE_GN1, rtol=0, atol=1e-15)
    assert np.isclose(c.gN2, P.CONTACT_TABLE_GN2, rtol=0, atol=1e-15)
    assert (P.FILTER.theta, P.FILTER.gamma) == (0.0, 0.5)
    assert P.MATLAB_SIMULATOR.theta == 0.5 and P.MATLAB_SIMULATOR.dx_tol == 1e-4


@pytest.mark.parametrize("source,model,meas,plane", COMBOS)
def test_preset_shapes_diagonal_positive(source, model, meas, plane):
    p = P.preset(source, model, meas, plane)
    m = 4 if meas == "ACC" else 6
    assert p.Q.shape == (6, 6) and p.R.shape == (m, m) and p.P0.shape == (6, 6)
    for M in p:
        assert M.dtype == jnp.float64
        d = jnp.diag(M)
        assert bool(jnp.all(d > 0))
        assert bool(jnp.all(M == jnp.diag(d)))


def test_preset_spot_values():
    p = P.preset("SIM", "KON", "FULL", "V")
    np.testing.assert_array_equal(jnp.diag(p.Q), [1e-2, 3e-4, 1e0, 1e-3, 5e-2, 1e-4])
    np.testing.assert_array_equal(jnp.diag(p.R), [3e-3, 1e-2, 1e0, 7e-1, 1e-3, 5e-2])
    np.testing.assert_array_equal(jnp.diag(p.P0), [1e-6] * 6)
    p = P.preset("REAL", "KON", "FULL", "S")
    np.testing.assert_array_equal(jnp.diag(p.Q), [1e-4, 5e-4, 1e0, 3e-4, 7e-1, 1e-5])
    np.testing.assert_array_equal(jnp.diag(p.R), [2e-3, 1e-3, 1e0, 5e-1, 5e-4, 1e-2])
    np.testing.assert_array_equal(jnp.diag(p.P0), [1e-1, 1e-1, 1e-6, 1e-1, 1e-1, 1e-1])
    p = P.preset("real", "kms", "acc", "v")  # case-insensitive
    np.testing.assert_array_equal(jnp.diag(p.R), [1e-4, 1e-3, 1e2, 1e3])
    np.testing.assert_array_equal(jnp.diag(P.preset("SIM", "KMS", "FULL", "S").R),
                                  [1e-3, 1e-2, 2e-3, 5e-1, 1e-3, 3e-4])  # fmt: skip
    np.testing.assert_array_equal(jnp.diag(P.preset("REAL", "KON", "ACC", "V").Q),
                                  [1e-3, 1e-6, 1e0, 5e-3, 1e-2, 3e-3])  # fmt: skip


def test_preset_rejects_unknown():
    with pytest.raises(ValueError):
        P.preset("SIM", "KON", "FULL", "X")
    with pytest.raises(ValueError):
        P.preset("HIL", "KON", "FULL", "V")


def test_initial_states():
    np.testing.assert_array_equal(P.initial_state("SIM", "V"), [0, 0.020, 0.137, 0, 0, 0])
    np.testing.assert_array_equal(P.initial_state("SIM", "S"), [0, 0.020, -0.045, 0, 0, 0])
    x = P.initial_state("REAL", "S", phi_ims0=0.01, dphi_ims0=-0.2)
    np.testing.assert_array_equal(x, [0.01, -0.235, 0.0, -0.2, 0.0, 0.0])
    assert x.dtype == jnp.float64 and x.shape == (6,)
    xb = P.initial_state("REAL", "V", phi_ims0=jnp.array([0.0, 0.1]),
                         dphi_ims0=jnp.array([1.0, 2.0]))
    assert xb.shape == (2, 6)
    with pytest.raises(ValueError):
        P.initial_state("REAL", "V")


def test_params_are_pytrees_for_jit_vmap_grad():
    def total(p: P.BipedParams) -> jnp.ndarray:
        return p.robot.m * p.robot.g + p.contact.c_cont * p.contact.gN1 + p.contact.n

    g = jax.jit(jax.grad(total))(P.DEFAULT)
    assert isinstance(g, P.BipedParams)
    assert np.isclose(g.robot.m, 9.81) and np.isclose(g.contact.gN3, 3e5 / 3.0)
    batch = jax.tree_util.tree_map(lambda a: jnp.stack([a, 2 * a]), P.DEFAULT)
    out = jax.vmap(total)(batch)
    assert out.shape == (2,)


def test_robot_params_take_the_record_and_lola_for_the_rest():
    r = P.robot_params({"mass": 55.5, "l1": 0.2, "c_cont": 1e6})
    assert r.m == 55.5 and r.l1 == 0.2 and r.theta_V == P.LOLA.theta_V
    assert P.robot_params() == P.robot_params({}) == P.LOLA
    # LOLA is table F.1 as the log contract's schema keys it (one definition)
    from jaxest import schema
    assert float(P.LOLA.m) == schema.LOLA_ROBOT["mass"] == 60.885
    assert P.robot_params(schema.LOLA_ROBOT) == P.LOLA
