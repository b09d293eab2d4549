"""A tuned-parameter file round trip: what :mod:`tuning.output` writes is what
:mod:`jaxest.pipeline` applies (full Cholesky covariances, P0, model multipliers)."""

from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxest import pipeline
from jaxest.biped import estimator as E
from tuning import output
from tuning.biped import biped_parameterization


def test_pipeline_applies_every_fitted_quantity_of_a_file(tmp_path):
    config = E.EstimatorConfig.thesis()
    log = SimpleNamespace(robot={})  # metadata-free log: table F.1 values
    base = pipeline.params_from_log(log, "SIM", config)
    param = biped_parameterization(config, E.noise_preset("SIM", config), base,
                                   kind="cholesky", fit_P0=True,
                                   model_params=("c_cont", "m"))
    # move every parameter away from its initial value
    leaves, tree = jax.tree_util.tree_flatten(param.init())
    keys = jax.random.split(jax.random.PRNGKey(0), len(leaves))
    theta = jax.tree_util.tree_unflatten(
        tree, [a + 0.3 * jax.random.normal(k, jnp.shape(a)) for a, k in zip(leaves, keys)])
    path = tmp_path / "tuned.json"
    output.save_params(path, param, theta, config=output.estimator_config_dict(config, "SIM"))

    tuned = pipeline.load_params(path)
    noise_file = pipeline.noise_for("SIM", config, tuned)
    noise_fit, params_fit = param.apply(theta, base)
    np.testing.assert_allclose(noise_file.Q, noise_fit.Q, rtol=1e-12, atol=1e-300)
    np.testing.assert_allclose(noise_file.R, noise_fit.R, rtol=1e-12, atol=1e-300)
    assert np.count_nonzero(np.asarray(noise_file.Q) - np.diag(np.diagonal(noise_file.Q)))

    params_file = pipeline.params_from_log(log, "SIM", config, tuned)
    for a, b in zip(jax.tree_util.tree_leaves(params_file), jax.tree_util.tree_leaves(params_fit)):
        np.testing.assert_allclose(a, b, rtol=1e-12)
    assert float(params_file.biped.contact.c_cont) != float(base.biped.contact.c_cont)
    assert float(params_file.biped.robot.m) != float(base.biped.robot.m)

    bad = dict(tuned, model_paths={"c_cont": "biped.contact.no_such_leaf", "m": "biped.robot.m"})
    with pytest.raises(ValueError, match="no_such_leaf"):
        pipeline.params_from_log(log, "SIM", config, bad)
