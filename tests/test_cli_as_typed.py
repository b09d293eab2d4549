"""Every command of the ``jaxest`` command line once, as a user types it: a new process of the
installed entry point, default options (only a shorter simulation here; two tuning steps of
the thesis's estimator in test_cli_as_typed_tune.py and ``demo-core`` in test_cache.py, so
that the suite stays short), the default progress output, nothing patched. A dependency that
a command imports but the package does not declare fails here, not on a user's machine."""

import json

import pytest

from jaxest import bags, io, pipeline


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    return tmp_path_factory.mktemp("typed")


def test_help_and_every_command_as_typed(work, jaxest_cli):
    jaxest_cli("--help", cwd=work)
    # 6 s: the demo's length, so that the demo reuses this compiled simulator (the cache)
    r = jaxest_cli("simulate", "-o", "walk.mcap", "--duration", "6", cwd=work)
    assert "walk: 3000 steps" in r.stdout
    r = jaxest_cli("filter", "walk.mcap", "-o", "est.mcap", cwd=work)
    assert "RMSE vs truth" in r.stdout and "1 done" in r.stdout
    est = pipeline.read_topics(work / "est.mcap", ["/estimate", "/external_force"])
    assert est["/estimate"]["x_V"].shape == (3000, 6) and "/external_force" in est
    jaxest_cli("plot", "est.mcap", "--log", "walk.mcap", "-o", "fig.png", cwd=work)
    assert (work / "fig.png").stat().st_size > 10_000
    r = jaxest_cli("evaluate", "walk.mcap", "--json", "eval.json", cwd=work)
    assert "| walk.mcap | dz_S |" in r.stdout and "| walk.mcap | vcom_z |" in r.stdout
    data = json.loads((work / "eval.json").read_text())
    assert data["estimator"]["estimator"] == "robust"
    dz = data["logs"]["walk.mcap"]["dz_S"]
    assert dz["rmse"] < dz["reference_rmse"]  # better than reporting 0
    # a ROS 2 bag of the walk, as a robot would record it, converted back
    bags.write_bag(work / "walk.mcap", work / "walk_bag", imu_rotation=(0.0, 0.0, 0.6, 0.8),
                   map_path=work / "map.toml")
    r = jaxest_cli("convert", "walk_bag", "-o", "converted.mcap", "--map", "map.toml", cwd=work)
    assert "/plan 3000, /imu 1200" in r.stdout and "messages/s" in r.stdout
    assert "LOLA's parameters" in r.stderr
    assert io.read_log(work / "converted.mcap").imu_mask.sum() == 1200


def test_demos_as_typed(work, jaxest_cli):
    r = jaxest_cli("demo", cwd=work)
    assert "plot written" in r.stdout and (work / "demo" / "walk.png").exists()
    assert "| walk | dz_V |" in r.stdout
    # demo-core as typed: tests/test_cache.py


def test_the_readmes_bag_quick_start_runs_as_printed(work, tmp_path, monkeypatch):
    """The README's "bag -> estimate -> DataFrame -> plot" lines, as printed, on the bag of
    the walk simulated above (after it: the default filter is compiled by then)."""
    import re
    import shutil
    from pathlib import Path

    import matplotlib

    text = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    section = text[text.index("### ROS bags in, Foxglove and pandas out"):]
    code = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    assert len(code.strip().splitlines()) <= 10
    shutil.copytree(work / "walk_bag", tmp_path / "walk_bag")
    shutil.copy(work / "map.toml", tmp_path / "walk_map.toml")
    (tmp_path / "robot.toml").write_text("".join(f"{k} = {v!r}\n"
                                                 for k, v in io.LOLA_ROBOT.items()))
    monkeypatch.chdir(tmp_path)
    matplotlib.use("Agg")
    scope: dict = {}
    exec(compile(code, "README.md", "exec"), scope)
    df = scope["df"]
    assert df.shape[0] == 3000 and (tmp_path / "walk_estimate.mcap").exists()
    assert abs(df["z_V"]).max() < 0.01  # a sensible estimate, not just a table
