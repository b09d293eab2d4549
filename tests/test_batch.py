"""Batch reliability of ``jaxest filter``: per-log failures, health flags in the output,
resume without redoing finished logs, atomic outputs when interrupted, exit codes.

Every run here uses explicit Euler, chunks of 256 steps and batches of 2 logs, so that all of
them share one compiled filter program (about 20 s of compilation for the module).
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from typer.testing import CliRunner

from jaxest import batch, io, pipeline, tables
from jaxest.biped import estimator as E
from jaxest.cli import app
from jaxest.core import health as H
from jaxest.core.theta import ThetaConfig

DATA = Path(__file__).resolve().parents[1] / "data"
FAST = ["--estimator", "thesis", "--theta", "0", "--chunk", "256", "--batch-size", "2"]
runner = CliRunner()


def _cut(log: io.Log, T: int, **replace) -> dict:
    d = {k: (v[:T] if isinstance(v, np.ndarray) and v.shape[:1] == log.t.shape else v)
         for k, v in log._asdict().items()}
    d["truth"] = {k: v[:T] for k, v in log.truth._asdict().items()}
    d.update(replace)
    return d


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    """walk (500 steps), curve (400), a walk with saturated IMU samples, a walk whose plan
    makes the filter's innovations explode (finite values, within PLAN_LIMITS), a file that is
    not MCAP and a truncated log."""
    folder = tmp_path_factory.mktemp("logs")
    walk, curve = io.read_log(DATA / "walk.mcap"), io.read_log(DATA / "curve.mcap")
    paths = {}
    for name, src, T, extra in (("walk", walk, 500, {}), ("curve", curve, 400, {})):
        paths[name] = folder / f"{name}.mcap"
        io.write_log(paths[name], _cut(src, T, **extra), robot=src.robot, source="sim")
    acc = walk.imu_linear_acceleration[:500].copy()
    acc[np.flatnonzero(walk.imu_mask[:500])[40:60], 2] = 156.9  # a 16 g accelerometer, saturated
    paths["saturated"] = folder / "saturated.mcap"
    io.write_log(paths["saturated"], _cut(walk, 500, imu_linear_acceleration=acc), source="sim")
    tilt = walk.torso_tilt_acceleration[:500].copy()
    tilt[200:205] = 9.0e3
    paths["wild"] = folder / "wild.mcap"
    io.write_log(paths["wild"], _cut(walk, 500, torso_tilt_acceleration=tilt), source="sim")
    paths["broken"] = folder / "broken.mcap"
    paths["broken"].write_bytes(b"this is not an MCAP file")
    paths["truncated"] = folder / "truncated.mcap"
    paths["truncated"].write_bytes(paths["curve"].read_bytes()[:-5000])
    return paths


def _meta(path: Path) -> dict:
    with open(path, "rb") as f:
        return {m.name: dict(m.metadata) for m in make_reader(f).iter_metadata()}


def _stale_temporaries(folder: Path) -> list[str]:
    return [p.name for p in folder.iterdir() if p.name.endswith(".tmp")]


def test_a_bad_log_is_reported_and_the_rest_are_filtered(logs, tmp_path, caplog):
    out = tmp_path / "out"
    report = tmp_path / "report.json"
    order = ["walk", "broken", "saturated", "truncated", "wild", "curve"]
    with caplog.at_level(logging.WARNING, logger="jaxest"):
        r = runner.invoke(app, ["filter", *(str(logs[k]) for k in order), "-o", str(out),
                                "--report", str(report), *FAST])
    assert r.exit_code == 3, r.output  # refused inputs outrank the diverged output (1)
    text = r.output
    assert f"broken.mcap: REFUSED: {logs['broken']}: not an MCAP file" in text
    assert ("truncated.mcap: REFUSED: " in text
            and "truncated" in text.split("truncated.mcap: REFUSED")[1])
    # refusals and warnings on stderr (and in the log), results and the summary on stdout
    for line in ("broken.mcap: REFUSED: ", "truncated.mcap: REFUSED: ",
                 "warning: saturated.mcap: /imu: 20 implausible samples skipped"):
        assert line in r.stderr and line not in r.stdout, line
    assert "walk.mcap: 500 steps" in r.stdout and "walk.mcap" not in r.stderr
    assert "summary: 6 logs in" in r.stdout and "  refused: " in r.stdout
    logged = [(rec.levelno, rec.getMessage()) for rec in caplog.records if rec.name == "jaxest"]
    assert any(lv == logging.WARNING and m.startswith(
        "saturated.mcap: /imu: 20 implausible samples skipped") for lv, m in logged), logged
    assert sum(lv == logging.ERROR and "REFUSED" in m for lv, m in logged) == 2
    assert ("summary: 6 logs in" in text and "3 done, 1 diverged, 0 up to date (skipped), "
            "2 refused, 0 failed" in text), text
    # the saturated samples were skipped and counted, with a warning naming time and field
    assert "saturated.mcap: 500 steps, IMU samples skipped 0 non-finite + 20 implausible" in text
    assert "warning: saturated.mcap: /imu: 20 implausible samples skipped" in text
    assert "field 'linear_acceleration': value [" in text
    for k in ("walk", "saturated", "wild", "curve"):
        est = pipeline.read_topics(out / f"{k}.mcap", ["/estimate"])["/estimate"]
        assert est["x_V"].shape[0] == io.read_log(logs[k]).t.shape[0]
    assert not (out / "broken.mcap").exists() and not (out / "truncated.mcap").exists()
    assert _stale_temporaries(out) == []

    # health: the wild log is flagged in the summary, the metadata and per step
    assert ("  diverged: wild.mcap: DIVERGED: innovations far outside their covariance "
            "from step") in text
    assert ("saturated.mcap: 500 steps" in text
            and "health ok" in text.split("saturated.mcap: 500")[1])
    wild = _meta(out / "wild.mcap")["jaxest.health"]
    assert wild["status"] == "diverged" and int(wild["flags"]) == H.NIS_HIGH
    assert 200 <= int(wild["first_nis_high"]) < 210
    fh = pipeline.read_topics(out / "wild.mcap", ["/filter_health"])["/filter_health"]
    flags = fh["health_flags"].astype(int)
    assert (flags[int(wild["first_nis_high"])] & H.NIS_HIGH) and not flags[:200].any()
    assert np.nanmax(fh["nis_window_ratio"]) > 10.0
    assert _meta(out / "walk.mcap")["jaxest.health"]["status"] == "ok"

    rep = json.loads(report.read_text())
    status = {Path(o["log"]).name: o["status"] for o in rep["logs"]}
    assert status == {"walk.mcap": "done", "broken.mcap": "refused", "saturated.mcap": "done",
                      "truncated.mcap": "refused", "wild.mcap": "diverged", "curve.mcap": "done"}
    assert rep["counts"]["refused"] == 2 and rep["counts"]["diverged outputs"] == 1


def test_resume_skips_finished_logs_and_redoes_changed_ones(logs, tmp_path, monkeypatch):
    out = tmp_path / "out"
    two = [str(logs["walk"]), str(logs["curve"])]
    r = runner.invoke(app, ["filter", *two, "-o", str(out), *FAST])
    assert r.exit_code == 0, r.output
    first = {p.name: p.stat().st_mtime_ns for p in out.iterdir()}
    r = runner.invoke(app, ["filter", *two, "-o", str(out), *FAST])
    assert r.exit_code == 0 and r.output.count("up to date, skipped (ok)") == 2, r.output
    assert {p.name: p.stat().st_mtime_ns for p in out.iterdir()} == first
    # a setting that changes the result, or --overwrite, redoes the logs
    r = runner.invoke(app, ["filter", *two, "-o", str(out), *FAST, "--preset", "REAL"])
    assert r.exit_code == 0 and "2 done" in r.output and "up to date, skipped" not in r.output
    r = runner.invoke(app, ["filter", *two, "-o", str(out), *FAST, "--preset", "REAL",
                            "--overwrite"])
    assert "2 done" in r.output, r.output
    # a changed input (new modification time) is redone; an output cut short is redone
    os.utime(logs["curve"])
    (out / "walk.mcap").write_bytes((out / "walk.mcap").read_bytes()[:-100])
    r = runner.invoke(app, ["filter", *two, "-o", str(out), *FAST, "--preset", "REAL"])
    assert "2 done" in r.output, r.output


class _Output:
    """An output file being written (``pipeline.open_outputs``) whose ``add`` can fail."""

    def __init__(self, out, fail):
        self.out, self.fail, self.blocks = out, fail, 0

    def add(self, start, rows):
        self.blocks += 1
        self.fail(self.blocks)
        self.out.add(start, rows)

    def finish(self, *a, **kw):
        self.out.finish(*a, **kw)


def _failing_outputs(monkeypatch, name: str, exc: BaseException, after_blocks: int) -> None:
    """``pipeline.open_outputs`` whose file ``name`` raises ``exc`` when its block
    ``after_blocks + 1`` is added (the blocks before it are written)."""
    real_open = pipeline.open_outputs

    @contextlib.contextmanager
    def opened(path, log, *a, **kw):
        with real_open(path, log, *a, **kw) as out:
            def fail(k):
                if Path(path).name == name and k > after_blocks:
                    assert any(p.name.startswith(f".{name}.") for p in Path(path).parent.iterdir())
                    raise exc
            yield _Output(out, fail)

    monkeypatch.setattr(pipeline, "open_outputs", opened)


def test_an_interrupted_batch_leaves_complete_outputs_and_resumes(logs, tmp_path, monkeypatch):
    """An interrupt while the second batch (the wild log) is filtered and written, after
    its first chunk is in its file: the first batch's outputs are complete, the wild
    log's file is gone (no temporary left), and a rerun resumes with it alone."""
    out = tmp_path / "out"
    three = [str(logs[k]) for k in ("walk", "curve", "wild")]
    _failing_outputs(monkeypatch, "wild.mcap", KeyboardInterrupt(), after_blocks=1)
    r = runner.invoke(app, ["filter", *three, "-o", str(out), *FAST])
    assert r.exit_code == 130, r.output
    assert "interrupted" in r.stderr and "rerun the same command to resume" in r.stderr
    assert "rerun the same command" not in r.stdout
    assert sorted(p.name for p in out.iterdir()) == ["curve.mcap", "walk.mcap"]  # no partial
    monkeypatch.undo()
    r = runner.invoke(app, ["filter", *three, "-o", str(out), *FAST])
    assert "walk.mcap: up to date, skipped (ok)" in r.output, r.output
    assert "0 done, 1 diverged, 2 up to date" in r.output
    assert r.exit_code == 1  # the wild log's output is flagged


def test_a_failed_write_is_reported_with_exit_4(logs, tmp_path, monkeypatch):
    """A full disk while one output of a batch is written (after its first chunk): that log
    fails, its file is gone, the other log of the batch is written."""
    out = tmp_path / "out"
    _failing_outputs(monkeypatch, "curve.mcap", OSError(28, "No space left on device"),
                     after_blocks=1)
    r = runner.invoke(app, ["filter", str(logs["walk"]), str(logs["curve"]), "-o", str(out),
                            *FAST])
    assert r.exit_code == 4, r.output
    assert "curve.mcap: FAILED: " in r.output and "No space left on device" in r.output
    assert "curve.mcap: FAILED: " in r.stderr and "curve.mcap: FAILED: " not in r.stdout
    assert (out / "walk.mcap").exists() and not (out / "curve.mcap").exists()
    assert _stale_temporaries(out) == []


def test_outputs_written_as_the_filter_goes_are_the_whole_estimates_files(logs, tmp_path):
    """``jaxest filter`` writes each output a chunk at a time (chunks of 256 steps here, two
    logs of 500 and 400 steps in one batch); every file is byte for byte the one
    ``write_outputs`` writes of the log's whole estimate, with the same metadata, and the
    table that ``--export`` writes from it is the estimate's."""
    out = tmp_path / "out"
    two = [logs["walk"], logs["curve"]]
    r = runner.invoke(app, ["filter", *map(str, two), "-o", str(out), *FAST, "--export", "csv"])
    assert r.exit_code == 0, r.output
    config = pipeline.estimator_config("thesis", theta=0.0)  # FAST's
    lgs = [io.read_log(p) for p in two]
    ests = pipeline.estimate_steps(
        [pipeline.steps_from_log(lg, config) for lg in lgs],
        [pipeline.params_from_log(lg, "SIM", config) for lg in lgs],
        pipeline.noise_for("SIM", config), config, chunk=256)
    for p, lg, est in zip(two, lgs, ests):
        meta = _meta(out / p.name)["jaxest.estimate"]
        del meta["source_log"]
        whole = tmp_path / f"whole_{p.name}"
        pipeline.write_outputs(whole, lg, est, metadata=meta, config=config)
        assert (out / p.name).read_bytes() == whole.read_bytes()
        table = tmp_path / f"whole_{p.stem}.csv"  # the table of the whole estimate
        tables.export(tables.estimate_frame(lg.t_ns, est, config), table, "csv")
        assert (out / f"{p.stem}.csv").read_bytes() == table.read_bytes()


def _flat(text: str) -> str:
    """A usage error's text without the box and line breaks of its panel, which wraps the
    message at the terminal's width (long temporary paths move the breaks)."""
    return " ".join(text.replace("│", " ").split())


def test_outputs_that_collide_or_replace_inputs_are_a_usage_error(logs, tmp_path):
    other = tmp_path / "elsewhere"
    other.mkdir()
    twin = other / "walk.mcap"
    twin.write_bytes(logs["walk"].read_bytes())
    r = runner.invoke(app, ["filter", str(logs["walk"]), str(twin), "-o", str(tmp_path / "o")])
    assert r.exit_code == 2 and "would be written to the same output" in _flat(r.output)
    r = runner.invoke(app, ["filter", str(logs["walk"]), str(logs["curve"]),
                            "-o", str(logs["walk"].parent)])
    assert r.exit_code == 2 and "would replace an input log" in _flat(r.output)
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"version": 1, "Q_diag": [-1.0] * 12, "R_diag": [1.0] * 12}))
    r = runner.invoke(app, ["filter", str(logs["walk"]), "-o", str(tmp_path / "x.mcap"),
                            "--params", str(bad)])
    assert r.exit_code == 2 and (
        "Q_diag[0] = -1.0 is not a positive finite variance" in _flat(r.output))


def test_a_non_finite_estimate_is_never_written_silently(logs, tmp_path):
    """A negative process noise (through the Python API, which does not screen it) turns the
    estimate into NaN: the output holds nulls, and every such step carries the flag."""
    config = E.EstimatorConfig.thesis(theta=ThetaConfig(theta=0.0, solver="newton", tol=1e-9,
                                                 max_iter=20))
    lgs = [io.read_log(logs["walk"]), io.read_log(logs["curve"])]
    noise = pipeline.noise_for("SIM", config)
    noise = noise._replace(Q=-noise.Q)
    ests = pipeline.estimate_steps(
        [pipeline.steps_from_log(lg, config) for lg in lgs],
        [pipeline.params_from_log(lg, "SIM", config) for lg in lgs], noise, config, chunk=256)
    out = tmp_path / "nan.mcap"
    pipeline.write_outputs(out, lgs[0], ests[0])
    topics = pipeline.read_topics(out, ["/estimate", "/filter_health"])
    x = topics["/estimate"]["x_V"]
    flags = topics["/filter_health"]["health_flags"].astype(int)
    nonfinite = ~np.isfinite(x).all(axis=1)
    assert nonfinite.any()
    assert ((flags[nonfinite] & H.NONFINITE) != 0).all()
    meta = _meta(out)["jaxest.health"]
    assert (meta["status"] == "diverged"
            and int(meta["first_nonfinite"]) == int(np.argmax(nonfinite)))
    assert meta["description"].startswith("DIVERGED: non-finite state from step")
    assert batch.exit_code([batch.Outcome("a", "b", "diverged", "", "diverged", 1)]) == 1


def test_reset_option_also_restarts_a_diverged_filter(logs):
    """With --reset, the estimator's reset hook (COM height implausible, the thesis's proposal)
    also fires on a posterior that is non-finite or has an indefinite covariance."""
    import jax
    import jax.numpy as jnp

    config = E.EstimatorConfig.thesis(reset=True)
    model = pipeline._model(config)
    assert pipeline._model(config) is model  # cached: one compilation per configuration
    lg = io.read_log(logs["walk"])
    steps = pipeline.steps_from_log(lg, config)
    row = jax.tree_util.tree_map(lambda a: a[10], steps)
    params = pipeline.params_from_log(lg, "SIM", config)
    good = E.initial_belief(params, steps)
    _, flag = model.reset(params, good, row)
    assert not bool(flag)
    for broken in (good._replace(cov=good.cov.at[3, 3].set(jnp.nan)),
                   good._replace(cov=good.cov.at[0, 0].set(-1.0))):
        new, flag = model.reset(params, broken, row)
        assert bool(flag) and int(H.covariance_flags(new.mean, new.cov)) == 0
        np.testing.assert_array_equal(new.cov, params.P0)
    assert E.make_model(E.EstimatorConfig()).reset is None


def test_late_imu_start_and_dropouts(logs):
    """An IMU that starts 3 steps after the plan seeds the prior with its first sample (it
    gave an all-NaN estimate); in a dropout the held sample is used for 0.1 s only."""
    config = E.EstimatorConfig.thesis(theta=ThetaConfig(theta=0.0, solver="newton", tol=1e-9,
                                                 max_iter=20))
    walk, curve = io.read_log(logs["walk"]), io.read_log(logs["curve"])
    late = walk.imu_mask.copy()
    late[:3] = False
    gap = walk.imu_mask.copy()
    gap[100:300] = False  # 0.4 s without IMU
    lgs = [walk._replace(imu_mask=late), curve]
    steps = [pipeline.steps_from_log(lg, config) for lg in lgs]
    ests = pipeline.estimate_steps(steps, [pipeline.params_from_log(lg, "SIM", config)
                                           for lg in lgs], pipeline.noise_for("SIM", config),
                                   config, chunk=256)
    assert np.isfinite(ests[0].mean).all() and int(ests[0].health_summary.flags) == 0
    rows = np.asarray(pipeline.steps_from_log(walk._replace(imu_mask=gap), config).mask[:, 0])
    last = np.flatnonzero(gap[:100])[-1]  # the last sample before the gap
    held = np.flatnonzero(rows[last:300]) + last
    assert held.max() in (last + 49, last + 50)  # 0.1 s at 2 ms a step, then predictions
    assert rows[300:].any()
    thesis = np.asarray(pipeline.steps_from_log(walk._replace(imu_mask=gap), config,
                                                max_hold=None).mask[:, 0])
    assert thesis[last:300].all()


def test_a_reader_bug_fails_one_log_and_a_repeated_log_runs_once(logs, tmp_path, monkeypatch):
    real_read = io.read_log

    def buggy(path, *a, **k):
        if Path(path).name == "curve.mcap":
            raise RuntimeError("a bug")
        return real_read(path, *a, **k)

    monkeypatch.setattr(io, "read_log", buggy)
    out = tmp_path / "out"
    r = runner.invoke(app, ["filter", str(logs["walk"]), str(logs["curve"]), str(logs["wild"]),
                            str(logs["walk"]), "-o", str(out), *FAST])
    assert r.exit_code == 4, r.output  # a failure outranks the diverged output (1)
    assert "curve.mcap: FAILED: " in r.output and "(RuntimeError: a bug)" in r.output
    assert "summary: 3 logs in" in r.output and "1 done, 1 diverged" in r.output  # walk once
    assert sorted(p.name for p in out.iterdir()) == ["walk.mcap", "wild.mcap"]


def test_progress_says_when_it_compiles_and_counts_every_log(logs, tmp_path):
    settings = batch.Settings(config=E.EstimatorConfig.thesis(theta=ThetaConfig(theta=0.0)),
                              chunk=256, batch_size=2)
    seen, outcomes = [], []
    batch.run_batch([logs["walk"], logs["curve"], logs["saturated"]], tmp_path / "out",
                    settings, echo=lambda _l: None,
                    progress=lambda what, d, n: seen.append((what, d, n)),
                    on_outcome=outcomes.append)
    assert seen[0][0].startswith("compiling the filter") and seen[0][1] == 0
    assert [w for w, d, _n in seen if d == 0][1].startswith("filtering 1 log(s)")  # 2nd batch
    assert all(not w.startswith("compiling") for w, d, _n in seen if d > 0)
    assert [Path(o.log).name for o in outcomes] == ["walk.mcap", "curve.mcap", "saturated.mcap"]


def test_a_stop_request_ends_the_batch_at_a_safe_point_and_it_resumes(logs, tmp_path):
    """A :class:`batch.Stop` set from elsewhere (the command line's Ctrl-C handler, in the
    main thread) stops the batch before its next write: the first log's output is complete,
    the second log of the same batch is never written, no temporary file is left, and a
    rerun keeps the first and does the rest."""
    settings = batch.Settings(config=E.EstimatorConfig.thesis(theta=ThetaConfig(theta=0.0)),
                              chunk=256, batch_size=2)
    out = tmp_path / "out"
    stop = batch.Stop()
    done = []

    def on_outcome(o):
        done.append(Path(o.log).name)
        stop.set()  # as if Ctrl-C came while the first output was being written

    with pytest.raises(KeyboardInterrupt):
        batch.run_batch([logs["walk"], logs["curve"], logs["saturated"]], out, settings,
                        echo=lambda _l: None, on_outcome=on_outcome, stop=stop)
    assert done == ["walk.mcap"]
    assert sorted(p.name for p in out.iterdir()) == ["walk.mcap"]  # complete, nothing else
    outcomes = batch.run_batch([logs["walk"], logs["curve"]], out, settings,
                               echo=lambda _l: None)
    assert [o.status for o in outcomes] == ["up to date", "done"]


def test_stop_removes_the_temporary_files_of_the_writes_in_progress(tmp_path):
    """What the command line removes before it ends a process whose batch is stuck inside
    XLA: the temporary file io.atomic_path made for an output being written, and nothing
    else (another output's, or an older leftover of another run)."""
    stop = batch.Stop()
    target, other = tmp_path / "walk.mcap", tmp_path / "curve.mcap"
    old = tmp_path / ".walk.mcap.leftover.tmp"
    old.write_bytes(b"an older run's")
    os.utime(old, (time.time() - 3600, time.time() - 3600))
    with io.atomic_path(other) as other_tmp:
        Path(other_tmp).write_bytes(b"not registered")
        with contextlib.suppress(OSError):  # the abandoned write cannot complete any more
            with stop.writing(target), io.atomic_path(target) as tmp:
                Path(tmp).write_bytes(b"half a file")
                assert stop.remove_temporaries() == [Path(tmp)]
                assert not Path(tmp).exists()
        assert Path(other_tmp).exists() and old.exists()
    assert not target.exists() and other.read_bytes() == b"not registered"
    assert stop.remove_temporaries() == []  # nothing being written any more
    stop.set()
    with pytest.raises(KeyboardInterrupt):  # once set, no new write begins
        with stop.writing(target):
            pass


def test_export_writes_a_table_beside_each_output_also_for_finished_ones(logs, tmp_path):
    import pandas as pd

    from jaxest import tables

    out = tmp_path / "out"
    two = [str(logs["walk"]), str(logs["curve"])]
    r = runner.invoke(app, ["filter", *two, "-o", str(out), *FAST, "--export", "csv"])
    assert r.exit_code == 0, r.output
    for name, T in (("walk", 500), ("curve", 400)):
        df = pd.read_csv(out / f"{name}.csv", index_col="t")
        ref = tables.load_estimate(out / f"{name}.mcap")
        assert df.shape == ref.shape == (T, ref.shape[1]) and list(df.columns) == list(ref.columns)
        np.testing.assert_array_equal(df.to_numpy(), ref.to_numpy())  # %.17g: exact
    # a later run that only adds the Parquet tables filters nothing again
    before = (out / "walk.mcap").stat().st_mtime_ns
    r = runner.invoke(app, ["filter", *two, "-o", str(out), *FAST, "--export", "parquet"])
    assert r.exit_code == 0 and r.output.count("up to date, skipped") == 2, r.output
    assert (out / "walk.mcap").stat().st_mtime_ns == before
    pq = pd.read_parquet(out / "curve.parquet")
    np.testing.assert_array_equal(pq.to_numpy(),
                                  tables.load_estimate(out / "curve.mcap").to_numpy())
    r = runner.invoke(app, ["filter", *two, "-o", str(out), *FAST, "--export", "xlsx"])
    assert r.exit_code == 2
