"""The filter's affine stand-in (tuning.linearized): at its linearisation point it is the EKF
and its gradient the frozen-Jacobian one; a fit that records it again resumes exactly."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxest import examples as ex
from jaxest import pipeline
from jaxest.biped import estimator as E
from jaxest.core import Gaussian, Noise, ThetaConfig
from tuning import FitConfig, Problem, fit, make_batch, nll_objective, parameterization
from tuning import cli as C
from tuning import linearized as L
from tuning.biped import biped_parameterization, biped_rate_objective

ROOT = __import__("pathlib").Path(__file__).resolve().parents[2]


def test_at_its_point_the_stand_in_is_the_filter_with_the_frozen_gradient():
    """The default biped estimator (z_full built from the last estimate, terrain states with
    a gated noise) on a 300-step stretch of a sample log, at a theta away from the presets:
    the stand-in's likelihood equals the EKF's and its gradient the EKF's with the Jacobians
    held fixed (``differentiate_jacobians=False``), and so does the rate objective."""
    config = pipeline.estimator_config("robust")
    logs, src, steps, params = C.read_logs([str(ROOT / "data" / "walk.mcap")], config, None,
                                           False)
    steps = [jax.tree_util.tree_map(lambda a: np.asarray(a)[600:900], s) for s in steps]
    batch = C.log_batch(logs, steps, params, None, False)
    comp = C.SENSOR_COMPONENTS[config.meas]
    comp = None if len(comp) == config.m else comp
    param = biped_parameterization(config, E.noise_preset(src[0], config), params[0],
                                   frozen_r=C.frozen_r_mask(config.m, comp, False))
    model = E.make_model(config)
    problem = Problem(model, param, E.initial_belief)
    frozen = Problem(dataclasses.replace(model, differentiate_jacobians=False), param,
                     E.initial_belief)
    theta = jax.tree_util.tree_map(
        lambda a: a + 0.3 * jnp.cos(jnp.arange(a.size).reshape(a.shape)), param.init())
    data = L.relinearizer(problem)(theta, batch)
    want, g_want = jax.value_and_grad(nll_objective(frozen, components=comp))(theta, batch)
    got, g_got = jax.value_and_grad(nll_objective(L.linearized_problem(problem),
                                                  components=comp))(theta, data)
    np.testing.assert_allclose(got, want, rtol=1e-12)
    leaves = list(zip(jax.tree_util.tree_leaves(g_got), jax.tree_util.tree_leaves(g_want)))
    scale = max(float(np.abs(b).max()) for _a, b in leaves)
    assert scale > 0
    for a, b in leaves:
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12 * scale)
    # an objective with a data-only term (the rate objective's gyro rates) reads the log's
    # own inputs, not the records
    rate = biped_rate_objective(L.linearized_problem(problem))(theta, data)
    np.testing.assert_allclose(rate, biped_rate_objective(problem)(theta, batch), rtol=1e-12)


def _body_fit(folder, *, stop_after=None, resume=False):
    """A relinearized fit of Q and R on the nonlinear body (stiff contact, friction), 7 steps,
    linearised every 2, a checkpoint at every step in ``folder``."""
    keys = jax.random.split(jax.random.PRNGKey(0), 3)
    sims = [ex.simulate_body(k, T=120, every=2) for k in keys]
    P0 = jnp.diag(jnp.array([1e-4, 1e-6, 1e-6, 1e-2, 1e-2, 1e-2]))
    batch = make_batch([s[0] for s in sims], ex.BODY_PARAMS,
                       init=Gaussian(ex.body_equilibrium(), P0))
    noise = sims[0][2]
    param = parameterization(Noise(noise.Q * 4.0, noise.R / 4.0))
    problem = Problem(ex.body_model(ThetaConfig(theta=1.0)), param)
    ck = str(folder / "ck.npz")
    config = FitConfig(steps=7, learning_rate=0.2, warmup_steps=0, relinearize_every=2,
                       checkpoint=ck, checkpoint_every=1, stop_after=stop_after)
    return fit(nll_objective(L.linearized_problem(problem)), param.init(), batch, None,
               config, trainable=param.trainable(), project=param.project,
               relinearize=L.relinearizer(problem), resume=ck if resume else None)


def test_a_relinearized_fit_lowers_the_loss_and_resumes_as_the_uninterrupted_one(tmp_path):
    """Stopped at step 5, between two linearisations (at 4 and 6), and resumed: the same
    losses and end point as the run without a stop (the checkpoint keeps the theta of the
    last linearisation)."""
    whole = _body_fit(tmp_path / "a")
    assert whole.final_train_loss < whole.initial_train_loss
    assert _body_fit(tmp_path / "b", stop_after=5).interrupted
    cont = _body_fit(tmp_path / "b", resume=True)
    for a, b in zip(jax.tree_util.tree_leaves(cont.final_theta),
                    jax.tree_util.tree_leaves(whole.final_theta)):
        np.testing.assert_allclose(a, b, rtol=1e-12)
    np.testing.assert_allclose(cont.train_loss, whole.train_loss, rtol=1e-12)
    assert cont.final_train_loss == pytest.approx(whole.final_train_loss, rel=1e-12)


def test_what_the_stand_in_cannot_follow_is_refused(tmp_path):
    problem = Problem(E.make_model(E.EstimatorConfig(reset=True)), None, E.initial_belief)
    with pytest.raises(ValueError, match="resets"):
        L.linearized_problem(problem)
    code = C.tune_command([str(ROOT / "data" / "walk.mcap")], str(tmp_path / "t.json"),
                          gradient="linearized", model_params=("c_cont",), steps=1,
                          progress=False)
    assert code == 2 and not (tmp_path / "t.json").exists()


def test_auto_runs_the_stand_in_where_it_follows_the_options_and_exact_elsewhere():
    robust = pipeline.estimator_config("robust")
    auto = C.TuneOptions()
    assert auto.gradient == "auto"
    assert C.resolve_gradient(auto, robust) == "linearized"
    assert C.resolve_gradient(auto, E.EstimatorConfig.thesis()) == "linearized"
    assert C.resolve_gradient(auto._replace(model_params=("c_cont",)), robust) == "exact"
    assert C.resolve_gradient(auto, dataclasses.replace(robust, reset=True)) == "exact"
    assert C.resolve_gradient(auto, dataclasses.replace(robust, meas="ACC",
                                                        acc_evaluation="previous")) == "exact"
    for asked in ("exact", "frozen", "linearized"):  # what is asked for is what runs
        assert C.resolve_gradient(auto._replace(gradient=asked), robust) == asked
