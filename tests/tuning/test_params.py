"""Parameterisations: Cholesky round trip and PSD, shared blocks, bounds, frozen entries,
model-parameter multipliers and the biped layout."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxest.biped import estimator as E
from jaxest.core import Noise
from tuning import Bounds, biped_parameterization, covariance, parameterization
from tuning.params import get_path, set_path


def random_spd(key, d):
    A = jax.random.normal(key, (d, d))
    return A @ A.T + 0.1 * jnp.eye(d)


def test_cholesky_round_trip_and_psd_for_any_theta():
    S = jax.scipy.linalg.block_diag(random_spd(jax.random.PRNGKey(0), 3),
                                    random_spd(jax.random.PRNGKey(1), 2))
    cp = covariance(S, kind="cholesky", blocks=[3, 2])
    np.testing.assert_allclose(cp.matrix(cp.init()), S, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(cp.matrix(cp.encode(S)), S, rtol=1e-12, atol=1e-12)
    # any raw values give a symmetric positive definite matrix
    leaves, treedef = jax.tree_util.tree_flatten(cp.init())
    keys = jax.random.split(jax.random.PRNGKey(2), len(leaves))
    raw = jax.tree_util.tree_unflatten(
        treedef, [3.0 * jax.random.normal(k, leaf.shape) for k, leaf in zip(keys, leaves)])
    M = cp.matrix(raw)
    np.testing.assert_array_equal(M, M.T)
    assert np.all(np.linalg.eigvalsh(np.asarray(M)) > 0)
    np.testing.assert_array_equal(M[:3, 3:], 0.0)  # block-diagonal
    d = cp.describe(cp.init())
    np.testing.assert_allclose(d["full"], S, rtol=1e-12, atol=1e-12)


def test_shared_blocks_use_one_parameter_set():
    S = jnp.diag(jnp.array([1.0, 2.0, 4.0, 8.0]))
    cp = covariance(S, blocks=[2, 2], groups=[0, 0])
    (raw,) = cp.init()
    assert raw.shape == (2,)
    np.testing.assert_allclose(jnp.exp(raw), [2.0, 4.0])  # geometric means of the blocks
    M = cp.matrix((raw + 1.0,))
    np.testing.assert_allclose(jnp.diagonal(M)[:2], jnp.diagonal(M)[2:])
    with pytest.raises(ValueError):
        covariance(jnp.eye(5), blocks=[2, 3], groups=[0, 0])


@pytest.mark.parametrize("mode", ["clip", "sigmoid"])
def test_bounds_are_respected(mode):
    S = jnp.diag(jnp.array([1.0, 0.01, 100.0]))
    cp = covariance(S, bounds=Bounds(0.1, 10.0, mode))
    np.testing.assert_allclose(jnp.diagonal(cp.matrix(cp.init())), [1.0, 0.1, 10.0],
                               rtol=1e-9)
    for shift in (-50.0, 50.0):
        raw = cp.project((cp.init()[0] + shift,))
        v = jnp.diagonal(cp.matrix(raw))
        assert np.all(v >= 0.1 * (1 - 1e-9)) and np.all(v <= 10.0 * (1 + 1e-9))
    # the gradient inside the box is not zero (the map is not stuck)
    g = jax.grad(lambda r: jnp.sum(jnp.diagonal(cp.matrix((r,)))))(cp.init()[0])
    assert g[0] != 0.0


def test_frozen_entries_keep_their_value_and_get_zero_gradient():
    S = jnp.diag(jnp.array([1.0, 2.0, 3.0]))
    frozen = np.array([False, True, False])
    for kind in ("diag", "cholesky"):
        cp = covariance(S, kind=kind, frozen=frozen)
        raw = jax.tree_util.tree_map(lambda a: a + 0.7, cp.init())
        M = cp.matrix(raw)
        assert float(M[1, 1]) == pytest.approx(2.0, rel=1e-12)
        g = jax.grad(lambda r: jnp.sum(cp.matrix(r) ** 2))(raw)
        tr = cp.trainable()
        for gi, ti in zip(jax.tree_util.tree_leaves(g), jax.tree_util.tree_leaves(tr)):
            np.testing.assert_array_equal(np.asarray(gi)[~np.asarray(ti)], 0.0)
        assert not np.all(np.asarray(jax.tree_util.tree_leaves(tr)[0]))


def test_model_multipliers_and_p0_on_batched_params():
    config = E.EstimatorConfig.thesis()
    noise0 = E.noise_preset("SIM", config)
    p0 = E.default_params("SIM", config)
    param = biped_parameterization(config, noise0, p0, share_planes=True, fit_P0=True,
                                   model_params=("c_cont", "m"),
                                   model_bounds={"c_cont": Bounds(0.5, 2.0)})
    th = param.init()
    assert th.Q[0].shape == (6,) and len(th.Q) == 1 and len(th.R) == 1
    batched = jax.tree_util.tree_map(lambda a: jnp.stack([a, a]), p0)
    th = th._replace(model={"c_cont": jnp.asarray(5.0), "m": jnp.log(jnp.asarray(1.1))})
    noise, p = param.apply(th, batched)
    np.testing.assert_allclose(p.biped.contact.c_cont, 2.0 * p0.biped.contact.c_cont)  # bound
    np.testing.assert_allclose(p.biped.robot.m, 1.1 * p0.biped.robot.m)
    assert p.P0.shape == (2, 12, 12)
    assert noise.Q.shape == (12, 12) and noise.R.shape == (12, 12)
    np.testing.assert_allclose(jnp.diagonal(noise.Q)[:6], jnp.diagonal(noise.Q)[6:])
    d = param.describe(th)
    assert len(d["Q_diag"]) == 12 and len(d["P0_diag"]) == 12
    assert d["model_multipliers"]["c_cont"] == pytest.approx(2.0)
    # the ACC variant has 4 + 4 measurements and the force extension 6 + 6 + 2 states
    cfg = E.EstimatorConfig.thesis(meas="ACC", external_force=True)
    pa = biped_parameterization(cfg, E.noise_preset("SIM", cfg))
    na = pa.noise(pa.init())
    assert na.Q.shape == (14, 14) and na.R.shape == (8, 8)
    np.testing.assert_allclose(jnp.diagonal(na.Q), jnp.diagonal(E.noise_preset("SIM", cfg).Q))


def test_paths_and_generic_parameterization():
    tree = {"a": {"b": jnp.asarray(2.0)}, "c": jnp.asarray(1.0)}
    assert float(get_path(set_path(tree, "a.b", 3.0), "a.b")) == 3.0
    noise0 = Noise(jnp.eye(2), jnp.eye(1) * 0.5)
    param = parameterization(noise0, model_params=("a.b",))
    n, p = param.apply(param.init(), tree)
    np.testing.assert_allclose(n.R, noise0.R)
    assert float(p["a"]["b"]) == 2.0
    with pytest.raises(ValueError):
        parameterization(noise0, model_bounds={"x": Bounds(1, 2)})
