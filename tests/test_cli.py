"""The command line end to end on the sample logs: filter, plot, evaluate, exit codes."""

import contextlib
import dataclasses
import json
import logging
from pathlib import Path

import jax
import numpy as np
import pytest
from mcap.reader import make_reader
from typer.testing import CliRunner

from jaxest import io, pipeline
from jaxest.biped import estimator as E
from jaxest.cli import app
from jaxest.core.notch import NotchConfig
from tuning.output import estimator_config_dict

DATA = Path(__file__).resolve().parents[1] / "data"
runner = CliRunner()


def _cut_log(name: str, T: int, path: Path) -> Path:
    """The sample log ``name``'s first T steps, rewritten as an MCAP file at ``path``."""
    log = io.read_log(DATA / name)
    cut = {k: (v[:T] if isinstance(v, np.ndarray) and v.shape[:1] == log.t.shape else v)
           for k, v in log._asdict().items()}
    cut["truth"] = {k: v[:T] for k, v in log.truth._asdict().items()}
    io.write_log(str(path), cut, robot=log.robot, source="sim", scenario=log.scenario)
    return path


@pytest.fixture(scope="module")
def short_logs(tmp_path_factory):
    """Two sample logs cut to 1 s and 0.8 s (unequal lengths), rewritten as MCAP files."""
    folder = tmp_path_factory.mktemp("logs")
    return [_cut_log(name, T, folder / name) for name, T in (("walk.mcap", 500),
                                                             ("curve.mcap", 400))]


def test_filter_one_log_writes_estimate_and_reports_truth_errors(short_logs, tmp_path):
    out = tmp_path / "est.mcap"
    r = runner.invoke(app, ["filter", str(short_logs[0]), "-o", str(out),
                            "--estimator", "thesis", "--theta", "0", "--smooth"])
    assert r.exit_code == 0, r.output
    assert "RMSE vs truth, filter" in r.output
    topics = pipeline.read_topics(out, ["/estimate", "/smoothed", "/filter_health"])
    est = topics["/estimate"]
    assert est["x_V"].shape == (500, 6) and est["P_S_diag"].shape == (500, 6)
    assert est["com_position"].shape == (500, 3)
    log = io.read_log(short_logs[0])
    np.testing.assert_array_equal(est["t_ns"], log.t_ns)  # the plan's exact timestamps
    assert "/smoothed" in topics and "/filter_health" in topics
    assert np.all(np.isfinite(est["x_S"]))


def test_filter_batch_to_folder_and_refused_log_gives_exit_3(short_logs, tmp_path):
    bad = tmp_path / "broken.mcap"
    bad.write_bytes(b"this is not an MCAP file")
    out = tmp_path / "out"
    r = runner.invoke(app, ["filter", *map(str, short_logs), str(bad), "-o", str(out),
                            "--estimator", "thesis", "--theta", "0"])
    assert r.exit_code == 3, r.output
    assert "broken.mcap" in r.output and "not an MCAP file" in r.output
    # the refusal on stderr, the results and the summary (which lists it) on stdout
    assert "broken.mcap: REFUSED:" in r.stderr and "broken.mcap: REFUSED:" not in r.stdout
    assert "summary: 3 logs" in r.stdout and "refused: " in r.stdout and "summary" not in r.stderr
    assert "walk.mcap: 500 steps" in r.stdout and "walk.mcap" not in r.stderr
    for p in short_logs:  # the good logs of the batch were still filtered
        est = pipeline.read_topics(out / p.name, ["/estimate"])["/estimate"]
        assert est["x_V"].shape[0] == io.read_log(p).t.shape[0]
    assert not (out / bad.name).exists()


def test_several_logs_need_a_folder(short_logs, tmp_path):
    r = runner.invoke(app, ["filter", *map(str, short_logs), "-o", str(tmp_path / "x.mcap")])
    assert r.exit_code == 2


def test_plot_and_evaluate(short_logs, tmp_path):
    est = tmp_path / "est.mcap"
    assert runner.invoke(app, ["filter", str(short_logs[0]), "-o", str(est),
                               "--estimator", "thesis", "--theta", "0"]).exit_code == 0
    fig = tmp_path / "fig.png"
    r = runner.invoke(app, ["plot", str(est), "--log", str(short_logs[0]), "-o", str(fig)])
    assert r.exit_code == 0, r.output
    assert fig.stat().st_size > 10_000 and "phase lag" in r.stdout and not r.stderr
    # errors on stderr only, with their exit code
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not a log")
    r = runner.invoke(app, ["plot", str(bad), "-o", str(tmp_path / "bad.png")])
    assert r.exit_code == 3 and "error: " in r.stderr and "error" not in r.stdout
    r = runner.invoke(app, ["evaluate", str(bad), "--estimator", "thesis", "--theta", "0"])
    assert r.exit_code == 3 and "error: " in r.stderr and not r.stdout
    js = tmp_path / "eval.json"
    r = runner.invoke(app, ["evaluate", str(short_logs[0]), "--estimator", "thesis", "--theta",
                            "0", "--json", str(js)])
    assert r.exit_code == 0, r.output
    from jaxest.evaluation import STATES

    for state in STATES:  # every state, beside its reference
        assert f"| walk.mcap | {state} |" in r.output
    assert "| raw gyro |" in r.output and "| plan odometry |" in r.output
    data = json.loads(js.read_text())
    row = data["logs"]["walk.mcap"]["dz_S"]
    assert row["reference"] == "zero" and row["reference_rmse"] == pytest.approx(row["truth_rms"])
    assert set(data["logs"]["walk.mcap"]) == set(STATES)
    assert data["estimator"]["estimator"] == "thesis"


def test_filter_and_evaluate_read_the_force_sensors_the_default_estimator_uses(tmp_path):
    """The default estimator's stance-gap rows follow the feet's force sensors
    (``ft_stance``), so ``jaxest filter`` and ``jaxest evaluate`` read ``/ft/*`` although
    the contact model (KON) takes no wrench: the written estimate is the one of the log
    read whole, not the one of the plan's stance (the walk's first 2 s, two touchdowns),
    which ``--no-ft-stance`` gives."""
    path = _cut_log("walk.mcap", 1000, tmp_path / "walk.mcap")
    log = io.read_log(path)
    config = E.EstimatorConfig()
    sensed = pipeline._sensed_stance(log, config)
    feet = np.stack([log.right_foot_position[:, 2], log.left_foot_position[:, 2]], -1)
    assert (sensed != (feet < 0.2 * config.swing_height)).any()  # the sensor moves a touchdown
    written, rmse = {}, {}
    for flag in ([], ["--no-ft-stance"]):  # the default, and the plan's stance
        out, js = tmp_path / f"est{len(flag)}.mcap", tmp_path / f"eval{len(flag)}.json"
        r = runner.invoke(app, ["filter", str(path), "-o", str(out), *flag])
        assert r.exit_code == 0, r.output
        said = "plan (ft_stance off)" if flag else "force sensors (right, left)"
        assert f"stance: {said}" in r.output
        with open(out, "rb") as f:
            meta = {m.name: dict(m.metadata) for m in make_reader(f).iter_metadata()}
        assert meta["jaxest.estimate"]["stance"] == said
        written[bool(flag)] = pipeline.read_topics(out, ["/estimate"])["/estimate"]["x_V"]
        r = runner.invoke(app, ["evaluate", str(path), "--json", str(js), *flag])
        assert r.exit_code == 0, r.output
        rmse[bool(flag)] = json.loads(js.read_text())["logs"]["walk.mcap"]["z_V"]["rmse"]
    for c in (config, dataclasses.replace(config, ft_stance=None)):
        est = pipeline.estimate_steps([pipeline.steps_from_log(log, c)],
                                      [pipeline.params_from_log(log, "SIM", c)],
                                      pipeline.noise_for("SIM", c), c)[0]
        z = np.sqrt(np.mean((est.mean[:, 1] - log.truth.x_V[:, 1]) ** 2))
        for off in (False, True):  # each run gives its own estimate and no other
            same = np.allclose(written[off], est.mean[:, :6], rtol=1e-10, atol=1e-12)
            assert same == (off == (c.ft_stance is None))
            assert (abs(z - rmse[off]) < 1e-12 * rmse[off]) == (off == (c.ft_stance is None))


def test_help_explains_every_command():
    r = runner.invoke(app, ["--help"])
    for cmd in ("filter", "plot", "simulate", "evaluate", "tune", "demo"):
        assert cmd in r.output
    r = runner.invoke(app, ["filter", "--help"])
    assert "--smooth" in r.output and "--preset" in r.output


def test_the_filter_chunk_has_one_default():
    """``jaxest filter --chunk`` defaults to :data:`jaxest.pipeline.CHUNK`, as the library's
    functions and :class:`jaxest.batch.Settings` do (the command line cannot import pipeline
    for its --help, so it spells the number out)."""
    import inspect

    import typer.main

    from jaxest import batch

    option = {p.name: p for p in typer.main.get_command(app).commands["filter"].params}["chunk"]
    assert option.default == pipeline.CHUNK == batch.Settings._field_defaults["chunk"]
    for fn in (pipeline.estimate_steps, pipeline.compile_estimator, pipeline.filter_log):
        assert inspect.signature(fn).parameters["chunk"].default == pipeline.CHUNK


def test_help_lists_the_exit_codes_and_every_fixed_choice():
    r = runner.invoke(app, ["--help"], env={"COLUMNS": "200"})
    assert r.exit_code == 0 and "Exit codes" in r.stdout and "--version" in r.stdout
    for code in ("0    success", "1    a result failed", "2    bad usage", "3    one or more input",
                 "4    one or more logs failed", "130  interrupted (Ctrl-C)"):
        assert code in r.stdout, code
    r = runner.invoke(app, ["tune", "--help"], env={"COLUMNS": "200"})
    assert "<nll|nll_all|truth|rate>" in r.stdout and "<diag|cholesky>" in r.stdout
    assert "<robust|thesis>" in r.stdout and "<hold|mask>" in r.stdout
    lines = {line.split()[1]: line for line in r.stdout.splitlines()
             if line.startswith("│") and len(line.split()) > 2 and line.split()[1].startswith("--")}
    assert "<str>" not in lines["--objective"] and "<str>" not in lines["--kind"]
    assert "<str>" in lines["--imu-notch"]  # free text: off, auto or frequencies


def test_version_is_the_installed_package_version():
    from importlib.metadata import version

    r = runner.invoke(app, ["--version"])
    assert r.exit_code == 0 and r.stdout.strip() == version("jaxest") and not r.stderr


def test_python_dash_m_jaxest_is_the_command_line():
    import subprocess
    import sys
    from importlib.metadata import version

    r = subprocess.run([sys.executable, "-m", "jaxest", "--version"], capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0 and r.stdout.strip() == version("jaxest"), r.stderr
    r = subprocess.run([sys.executable, "-m", "jaxest", "--help"], capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0 and "Usage: jaxest" in r.stdout and "filter" in r.stdout


def test_tune_choices_reach_tune_command_as_the_same_strings(monkeypatch, tmp_path, capsys,
                                                             caplog):
    import tuning.cli
    from jaxest.cli.common import GradientChoice, KindChoice, ObjectiveChoice

    assert tuple(c.value for c in ObjectiveChoice) == tuning.cli.OBJECTIVES
    assert tuple(c.value for c in KindChoice) == ("diag", "cholesky")
    real = tuning.cli.tune_command
    seen = {}
    monkeypatch.setattr(tuning.cli, "tune_command",
                        lambda logs, out, options: seen.update(options._asdict()) or 0)
    for objective in tuning.cli.OBJECTIVES:
        for kind in ("diag", "cholesky"):
            r = runner.invoke(app, ["tune", "a.mcap", "-o", str(tmp_path / "t.json"),
                                    "--objective", objective, "--kind", kind])
            assert r.exit_code == 0, r.output
            assert seen["objective"] == objective and type(seen["objective"]) is str
            assert seen["kind"] == kind and type(seen["kind"]) is str
            assert seen["remat_chunk"] == "auto"  # no --remat-chunk: tune_command decides
            assert seen["gradient"] == "auto"  # tune_command resolves it
    r = runner.invoke(app, ["tune", "a.mcap", "-o", str(tmp_path / "t.json"),
                            "--gradient", "frozen"])
    assert r.exit_code == 0 and seen["gradient"] == "frozen" and type(seen["gradient"]) is str
    assert seen["relinearize_every"] == 20
    r = runner.invoke(app, ["tune", "a.mcap", "-o", str(tmp_path / "t.json"),
                            "--gradient", "linearized", "--relinearize-every", "5"])
    assert r.exit_code == 0 and seen["gradient"] == "linearized", r.output
    assert seen["relinearize_every"] == 5
    assert tuple(c.value for c in GradientChoice) == tuning.cli.GRADIENTS
    for chunk in (0, 300):
        r = runner.invoke(app, ["tune", "a.mcap", "-o", str(tmp_path / "t.json"),
                                "--remat-chunk", str(chunk)])
        assert r.exit_code == 0 and seen["remat_chunk"] == chunk, r.output
    r = runner.invoke(app, ["tune", "a.mcap", "-o", str(tmp_path / "t.json"), "--kind", "full"])
    assert r.exit_code == 2 and "full" in r.stderr and not r.stdout
    # tune_command's own refusals: stderr and the "jaxest" logger, exit code 2
    with caplog.at_level(logging.ERROR, logger="jaxest"):
        assert real([str(tmp_path / "missing.mcap")], str(tmp_path / "t.json"),
                    objective="truth", progress=False) == 2
    err = capsys.readouterr()
    assert "error: " in err.err and "missing.mcap" in err.err and not err.out
    assert any(rec.name == "jaxest" and rec.levelno == logging.ERROR
               and "missing.mcap" in rec.getMessage() for rec in caplog.records)
    assert not (tmp_path / "t.json").exists()


def test_plot_estimate_figure_leaves_matplotlib_alone(short_logs, tmp_path):
    """plot_estimate_figure returns a Figure made without pyplot (nothing registered there,
    the backend not switched) and draws into given axes; plot_estimate still writes the PNG
    and returns the lags, also without switching the backend."""
    import matplotlib
    import matplotlib.pyplot as plt
    from matplotlib.figure import Figure

    from jaxest import plots

    config = E.EstimatorConfig.thesis(theta=E.EstimatorConfig.thesis().theta._replace(theta=0.0))
    log = io.read_log(short_logs[0])
    est = pipeline.estimate_steps([pipeline.steps_from_log(log, config)],
                                  [pipeline.params_from_log(log, "SIM", config)],
                                  pipeline.noise_for("SIM", config), config)[0]
    est_path = tmp_path / "est.mcap"
    pipeline.write_outputs(est_path, log, est, config=config)
    before = matplotlib.get_backend()
    matplotlib.use("svg")  # anything but Agg, which the old plot_estimate switched to
    try:
        figs = plt.get_fignums()
        fig = plots.plot_estimate_figure(est_path, log=short_logs[0])
        assert isinstance(fig, Figure) and len(fig.axes) == 6
        assert (set(fig.jaxest_lags) == {"V", "S"}
                and "lags the measurement" in fig.axes[2].get_title())
        assert plots.plot_estimate_figure(est_path).jaxest_lags == {}  # no log: no lags
        mine = Figure()
        axes = mine.subplots(3, 2)
        assert plots.plot_estimate_figure(est_path, log=log, axes=axes) is mine
        assert all(a.lines for a in axes.flat)
        lags = plots.plot_estimate(est_path, tmp_path / "fig.png", short_logs[0])
        assert lags == fig.jaxest_lags and (tmp_path / "fig.png").stat().st_size > 10_000
        assert [p.name for p in tmp_path.iterdir() if "tmp" in p.name] == []
        assert matplotlib.get_backend() == "svg" and plt.get_fignums() == figs
    finally:
        matplotlib.use(before)


@contextlib.contextmanager
def _compile_log():
    """The messages of jax's compile log (``jax.log_compiles``) inside the block, as a list."""
    import jax

    compiled: list[str] = []
    handler = logging.Handler()
    handler.emit = lambda record: compiled.append(record.getMessage())  # type: ignore[method-assign]
    logger = logging.getLogger("jax")
    logger.addHandler(handler)
    try:
        with jax.log_compiles(True):
            yield compiled
    finally:
        logger.removeHandler(handler)


@pytest.mark.parametrize("stored", [False, True], ids=["jit", "stored"])
def test_compiling_ahead_is_what_the_filter_then_runs(short_logs, stored, monkeypatch, tmp_path):
    """``compile_estimator`` (the demo runs it in a thread while it simulates) compiles
    exactly the programs ``estimate_steps`` needs: running the filter afterwards compiles
    nothing new; also when the filter is a stored program (``jaxest.cache``, what the
    command line runs), which gives the numbers of the jit-compiled one bit for bit."""
    from jaxest import cache
    from jaxest.biped import estimator as E
    from jaxest.core.theta import ThetaConfig

    config = E.EstimatorConfig.thesis(theta=ThetaConfig(theta=0.0))  # explicit Euler: fast
    monkeypatch.setattr(cache, "_programs", tmp_path / "programs" if stored else None)
    monkeypatch.setattr(cache, "_loaded", {})
    pipeline.compile_estimator(config, chunk=256)  # the logs are 2 chunks long: the second
    assert len(list(tmp_path.glob("programs/*.jaxprogram"))) == int(stored)  # reuses it too
    log = io.read_log(short_logs[0])
    steps = pipeline.steps_from_log(log, config)
    params = pipeline.params_from_log(log, "SIM", config)
    with _compile_log() as compiled:
        est = pipeline.estimate_steps([steps], [params], pipeline.noise_for("SIM", config),
                                      config, chunk=256)[0]
    assert np.all(np.isfinite(est.mean))
    big = [m for m in compiled if "XLA compilation" in m
           and any(k in m for k in ("filter", "_lean", "call"))]
    assert not big, big
    if stored:
        monkeypatch.setattr(cache, "_programs", None)
        plain = pipeline.estimate_steps([steps], [params], pipeline.noise_for("SIM", config),
                                        config, chunk=256)[0]
        np.testing.assert_array_equal(est.mean, plain.mean)
        np.testing.assert_array_equal(est.P_diag, plain.P_diag)


def test_the_truth_reference_reuses_the_estimators_input_program(short_logs):
    """The raw-IMU reference that ``jaxest filter`` prints beside the estimate of a log with
    truth (``evaluation.reference``) prepares its inputs with the default estimator's
    compiled program (:class:`~jaxest.biped.steps.StepsLayout`): it compiles nothing of its
    own but the COM, and its raw inclinations and rates equal the thesis configuration's (the
    rates to rounding: two compiled programs need not round alike)."""
    from jaxest import evaluation

    log = io.read_log(short_logs[0])
    pipeline.steps_from_log(log, E.EstimatorConfig())
    with _compile_log() as compiled:
        ref = evaluation.reference(log)
    assert not [m for m in compiled if "XLA compilation" in m and "_steps_arrays" in m], compiled
    raw = E.prepare_steps(log.plan(), log.imu(), log.imu_mask, log.t, log.dt,
                          E.EstimatorConfig.thesis())
    np.testing.assert_array_equal(ref.x[:, [0, 6]], np.asarray(raw.u.imu.phi))
    np.testing.assert_allclose(ref.x[:, [3, 9]], np.asarray(raw.u.imu.dphi), rtol=1e-12,
                               atol=1e-15)
    # the COM of a log of another length (within the same 1024-step block): no new program
    steps = pipeline.steps_from_log(log, E.EstimatorConfig())
    T = ref.x.shape[0] - 7
    short = jax.tree_util.tree_map(lambda a: np.asarray(a)[:T], steps.u)
    with _compile_log() as compiled:
        com, vcom = evaluation._com_of_states(ref.x[:T], short, 0.5)
    assert not [m for m in compiled if "XLA compilation" in m], compiled
    np.testing.assert_array_equal(com, ref.com[:T])
    np.testing.assert_array_equal(vcom, ref.vcom[:T])


def _estimate_metadata(path) -> dict:
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return {m.name: dict(m.metadata) for m in make_reader(f).iter_metadata()}["jaxest.estimate"]


def test_imu_notch_is_applied_recorded_and_taken_from_a_tuned_file(short_logs, tmp_path, caplog):
    """--imu-notch auto notches the sample log's vibration and says so (this 1 s cut resolves
    only the 52 Hz mode; the whole log's three are in tests/core/test_notch.py); a tuned file
    fitted with notches and the external-force states brings both along; a bad spelling is
    refused with exit 2."""
    out = tmp_path / "notched.mcap"
    r = runner.invoke(app, ["filter", str(short_logs[0]), "-o", str(out),
                            "--estimator", "thesis", "--theta", "0", "--imu-notch", "auto"])
    assert r.exit_code == 0, r.output
    line = "angular_velocity 52 Hz; linear_acceleration 52 Hz"
    assert f"IMU notches: {line}" in r.output
    assert _estimate_metadata(out)["imu_notch"] == line
    config = E.EstimatorConfig.thesis(imu_notch=NotchConfig(frequencies=(18.0, 31.0)),
                                      external_force=True)
    noise = E.noise_preset("SIM", config)
    tuned = {"version": 1, "config": estimator_config_dict(config, "SIM"),
             "Q_diag": np.diag(noise.Q).tolist(), "R_diag": np.diag(noise.R).tolist()}
    assert E.config_from_dict(tuned["config"]) == config
    params = tmp_path / "tuned.json"
    params.write_text(json.dumps(tuned))
    out2 = tmp_path / "from_file.mcap"
    with caplog.at_level(logging.WARNING, logger="jaxest"):
        r = runner.invoke(app, ["filter", str(short_logs[0]), "-o", str(out2), "--theta", "0",
                                "--params", str(params)])
    assert r.exit_code == 0, r.output
    # --theta differs from the file's: a warning on stderr (not stdout) and in the log
    warning = f"warning: {params} was fitted with theta="
    assert warning in r.stderr and warning not in r.stdout
    assert [rec.getMessage() for rec in caplog.records if rec.name == "jaxest"
            and rec.levelno == logging.WARNING and "was fitted with theta=" in rec.getMessage()]
    assert _estimate_metadata(out2)["imu_notch"] == ("angular_velocity 18, 31 Hz; "
                                                     "linear_acceleration 18, 31 Hz")
    assert "/external_force" in pipeline.read_topics(out2, ["/external_force"])  # from the file
    r = runner.invoke(app, ["filter", str(short_logs[0]), "-o", str(tmp_path / "x.mcap"),
                            "--imu-notch", "fast"])
    assert r.exit_code == 2 and "imu-notch" in r.output
    assert not (tmp_path / "x.mcap").exists()


def test_tune_passes_its_imu_and_uncertainty_options_and_notches_by_default(monkeypatch, tmp_path):
    import tuning.cli

    seen = {}
    monkeypatch.setattr(tuning.cli, "tune_command",
                        lambda logs, out, options: seen.update(options._asdict()) or 0)
    r = runner.invoke(app, ["tune", "a.mcap", "-o", str(tmp_path / "t.json")])
    assert r.exit_code == 0, r.output
    # unset options keep the estimator's own settings (robust: notches, force states, hold)
    assert seen["estimator"] == "robust"
    assert seen["imu_notch"] is None and seen["imu_mode"] is None
    assert seen["external_force"] is None and seen["ft_stance"] is None
    r = runner.invoke(app, ["tune", "a.mcap", "-o", str(tmp_path / "t.json"),
                            "--imu-notch", "off", "--imu-mode", "mask", "--external-force",
                            "--estimator", "thesis", "--no-ft-stance"])
    assert r.exit_code == 0 and seen["imu_notch"] == "off" and seen["imu_mode"] == "mask"
    assert seen["external_force"] is True and seen["estimator"] == "thesis"
    assert seen["ft_stance"] is False
    assert seen["model_uncertainty"] == {}
    r = runner.invoke(app, ["tune", "a.mcap", "-o", str(tmp_path / "t.json"),
                            "--model-uncertainty", "theta_S=2", "--model-uncertainty", "m=1.2"])
    assert r.exit_code == 0 and seen["model_uncertainty"] == {"theta_S": 2.0, "m": 1.2}
    r = runner.invoke(app, ["tune", "a.mcap", "-o", str(tmp_path / "t.json"),
                            "--model-uncertainty", "theta_S"])
    assert r.exit_code == 2 and "NAME=FACTOR" in r.output


def test_the_solver_option_changes_only_the_solver():
    from jaxest.biped import estimator as E
    from jaxest.cli.common import SolverChoice, _estimator_config
    from jaxest.pipeline import estimator_config

    for config in (_estimator_config(None, None, solver=SolverChoice.linear),
                   estimator_config(solver="linear")):
        assert config.theta.solver == "linear"
        assert config == E.EstimatorConfig(theta=E.EstimatorConfig().theta._replace(
            solver="linear"))
    thesis = _estimator_config(None, {"config": {"estimator": "thesis"}}, theta=0.5,
                               solver=SolverChoice.linear)
    assert thesis.theta.theta == 0.5 and thesis.theta.solver == "linear" and thesis.meas == "FULL"
    assert E.config_from_dict(E.config_to_dict(thesis)) == thesis  # a tuned file keeps it


def test_every_command_builds_its_estimator_with_one_function():
    """pipeline.estimator_config is what filter, evaluate, tune and the study use: errors name
    the option, and fitted_differences lists what a run changes of a tuned file's estimator."""
    from jaxest import pipeline
    from jaxest.biped import estimator as E

    assert pipeline.estimator_config() == E.EstimatorConfig()
    assert pipeline.estimator_config("thesis", meas="acc").meas == "ACC"
    assert pipeline.estimator_config(ft_stance=False).ft_stance is None
    assert pipeline.estimator_config(ft_stance=True) == E.EstimatorConfig()
    assert pipeline.estimator_config("thesis", ft_stance=True).ft_stance == 0.015
    for args, kwargs, option in [(("nope",), {}, "estimator"),
                                 ((None, {"config": {"estimator": "bogus"}}), {}, "params"),
                                 ((), {"imu_notch": "fast"}, "imu_notch"),
                                 ((), {"model": "KMS"}, None)]:  # terrain needs KON
        with pytest.raises(pipeline.SettingError) as info:
            pipeline.estimator_config(*args, **kwargs)
        assert info.value.option == option, (args, kwargs, str(info.value))
    tuned = {"config": E.config_to_dict(E.EstimatorConfig.thesis())}
    config = pipeline.estimator_config(None, tuned, meas="ACC", reset=True)
    assert config == E.EstimatorConfig.thesis(meas="ACC", reset=True)
    assert pipeline.fitted_differences(config, tuned) == [("meas", "FULL", "ACC")]
    assert pipeline.fitted_differences(config, None) == []
