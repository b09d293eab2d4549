"""``jaxest tune`` as a user types it (see test_cli_as_typed.py: two optimiser steps, the rest
its defaults, the default estimator), then its file used by ``jaxest filter``. A module of its
own, so that the test workers share the load: the gradient compiles for about 2.5 minutes."""

import json

from jaxest import io, pipeline


def test_tune_then_filter_with_the_file_as_typed(tmp_path, jaxest_cli):
    jaxest_cli("simulate", "-o", "walk.mcap", "--duration", "3", cwd=tmp_path)
    r = jaxest_cli("tune", "walk.mcap", "-o", "tuned.json", "--steps", "2", cwd=tmp_path)
    assert "wrote tuned.json" in r.stdout and "first step" in r.stdout
    tuned = json.loads((tmp_path / "tuned.json").read_text())
    assert tuned["config"]["estimator"] == "robust" and tuned["config"]["n"] == 16
    fo = tuned["fitted_on"]
    assert fo["objective"] == "nll" and fo["final_train_loss"] < fo["initial_train_loss"]
    r = jaxest_cli("filter", "walk.mcap", "-o", "est_tuned.mcap", "--params", "tuned.json",
                   cwd=tmp_path)
    assert "1 done" in r.stdout
    log = io.read_log(tmp_path / "walk.mcap")
    est = pipeline.read_topics(tmp_path / "est_tuned.mcap", ["/estimate"])["/estimate"]
    assert est["x_S"].shape[0] == log.t.shape[0]
