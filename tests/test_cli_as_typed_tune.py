"""``jaxest tune`` as a user types it (see test_cli_as_typed.py: the default progress output,
nothing patched), and its file as the pipeline reads it for ``jaxest filter --params`` (the
command itself reads a tuned file in test_cli.py). Its default options on one 6 s log, two
optimiser steps: the default estimator with the default ``--gradient auto``, which runs the
affine stand-in (``linearized``, about 12 s to its first step with an empty cache); the exact
gradient's program compiles in about three minutes (docs/tuning.md), which this suite cannot
afford. A module of its own, so that the test workers share the load."""

import json

import numpy as np
import pytest

from jaxest import pipeline
from jaxest.biped import estimator as E


def test_tune_then_filter_with_the_file_as_typed(tmp_path, jaxest_cli):
    # 6 s, as in test_cli_as_typed.py: the compiled simulator is shared (the cache)
    jaxest_cli("simulate", "-o", "walk.mcap", "--duration", "6", cwd=tmp_path)
    r = jaxest_cli("tune", "walk.mcap", "-o", "tuned.json", "--steps", "2", cwd=tmp_path)
    assert "wrote tuned.json" in r.stdout and "first step" in r.stdout
    assert "train loss" in r.stdout and "ms/step" in r.stdout
    assert "gradient linearized" in r.stdout  # what auto chose, said
    data = json.loads((tmp_path / "tuned.json").read_text())
    assert data["version"] == 1
    assert data["config"]["estimator"] == "robust" and data["config"]["n"] == 16
    fo = data["fitted_on"]
    assert fo["objective"] == "nll" and fo["steps"] == 2
    assert fo["final_train_loss"] < fo["initial_train_loss"]
    assert fo["likelihood_scores"] == "new IMU samples"  # hold mode: each sample once
    from tuning.cli import LINEARIZED_TAPE_BYTES_PER_STEP, auto_remat_chunk

    assert fo["gradient"] == "linearized" and fo["relinearize_every"] == 20
    assert fo["remat_chunk"] == auto_remat_chunk(1, 3000,
                                                 tape_bytes=LINEARIZED_TAPE_BYTES_PER_STEP)
    # the pipeline reads it back: the estimator it was fitted for, its fitted noise
    tuned = pipeline.load_params(tmp_path / "tuned.json")
    config = E.config_from_dict(tuned["config"])
    assert config == E.EstimatorConfig()
    noise = pipeline.noise_for("SIM", config, tuned)
    assert noise.Q.shape == (16, 16) and noise.R.shape == (config.m, config.m)
    assert not np.allclose(np.diagonal(noise.Q), np.diagonal(E.noise_preset("SIM", config).Q))
    with pytest.raises(ValueError):  # another estimator refuses it
        pipeline.noise_for("SIM", E.EstimatorConfig.thesis(), tuned)
