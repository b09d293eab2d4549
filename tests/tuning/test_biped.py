"""The biped estimator: a smoke fit through ``tune_command`` on a tiny standing log written to
MCAP (reduces the NLL, writes a file that ``jaxest.pipeline`` accepts), and, where the
simulator is available, the truth objective on a simulated log."""

import io as _io
import json

import jax
import numpy as np
import pytest

from jaxest import examples as ex
from jaxest import io as jio
from jaxest.biped import estimator as E
from tuning.cli import TuneOptions, tune_command

T0 = 1_700_000_000_000_000_000
STEP = 2_000_000  # 500 Hz


def standing_log_arrays(T: int, seed: int = 0) -> dict:
    """A robot standing still in double support, IMU at 200 Hz in the 500 Hz loop; truth: all
    offsets and rates zero."""
    x_mid = (-0.235 + 0.045) / 2
    z3 = np.zeros((T, 3))
    rng = np.random.default_rng(seed)
    d = {
        "t_ns": T0 + np.arange(T, dtype=np.int64) * STEP,
        "com_position": np.tile([x_mid, 0.0, 0.9], (T, 1)), "com_velocity": z3,
        "com_acceleration": z3, "right_foot_position": np.tile([0, -0.1, 0.0], (T, 1)),
        "right_foot_velocity": z3, "left_foot_position": np.tile([0, 0.1, 0.0], (T, 1)),
        "left_foot_velocity": z3, "torso_tilt": np.zeros((T, 2)),
        "torso_tilt_rate": np.zeros((T, 2)), "torso_tilt_acceleration": np.zeros((T, 2)),
        "torso_yaw": np.zeros(T), "foot_tilt_correction": np.zeros((T, 4)),
        "foot_tilt_correction_rate": np.zeros((T, 4)), "foot_height_correction": np.zeros((T, 2)),
        "switch": np.zeros(T, bool), "switch_shift": np.zeros((T, 2)), "switch_yaw": np.zeros(T),
        "imu_orientation": np.tile([0, 0, 0, 1.0], (T, 1)),
        "imu_angular_velocity": 0.01 * rng.normal(size=(T, 3)),
        "imu_linear_acceleration": np.tile([0, 0, 9.81], (T, 1)) + 0.05 * rng.normal(size=(T, 3)),
        "imu_mask": np.asarray(ex.rate_mask(T)),
    }
    return d


def test_tune_command_refuses_bad_input_with_exit_2_and_writes_nothing(tmp_path, capsys):
    """Bad input is refused before anything compiles. (A whole ``jaxest tune`` run, its file
    and ``jaxest filter --params`` with it are in tests/test_cli_as_typed_tune.py.)"""
    paths = []
    for seed, T in ((0, 200), (1, 170)):
        p = tmp_path / f"stand{seed}.mcap"
        jio.write_log(p, standing_log_arrays(T, seed), source="sim", scenario="stand")
        paths.append(str(p))
    assert tune_command(paths, str(tmp_path / "x.json"), objective="bogus") == 2
    assert tune_command(paths, str(tmp_path / "x.json"), model_params=("no_such",)) == 2
    assert tune_command(paths, str(tmp_path / "x.json"), imu_notch="fast") == 2
    assert tune_command(paths, str(tmp_path / "x.json"), gradient="approximate") == 2
    assert tune_command(paths, str(tmp_path / "x.json"), estimator="nope") == 2
    assert tune_command([str(tmp_path / "missing.mcap")], str(tmp_path / "x.json")) == 2
    # one options object; keyword changes replace its fields, unknown names are refused
    capsys.readouterr()
    bad = TuneOptions(objective="bogus", steps=3)
    assert tune_command(paths, str(tmp_path / "x.json"), bad) == 2
    assert "unknown objective 'bogus'" in capsys.readouterr().err
    assert tune_command(paths, str(tmp_path / "x.json"), bad, objective="nll",
                        estimator="nope") == 2
    err = capsys.readouterr().err
    assert "objective" not in err and "nope" in err
    with pytest.raises(TypeError, match="no_such_option"):
        tune_command(paths, str(tmp_path / "x.json"), no_such_option=1)
    assert not (tmp_path / "x.json").exists()


def test_remat_is_automatic_where_the_tape_would_not_fit(tmp_path, monkeypatch, capsys):
    """``remat_chunk="auto"`` (the default, ``jaxest tune`` without ``--remat-chunk``)
    rematerialises in chunks of REMAT_CHUNK steps where one minibatch's plain tape would need
    more than a quarter of the memory; a number is used as given, 0 means never, anything
    else is refused."""
    import tuning.cli as TC

    GB = 1e9
    assert TC.auto_remat_chunk(1, 3000, 24 * GB) is None  # 1 GB of 24
    assert TC.auto_remat_chunk(8, 3000, 24 * GB) == TC.REMAT_CHUNK  # 7.9 GB of 24
    assert TC.auto_remat_chunk(8, 3000, 64 * GB) is None
    assert TC.physical_memory() > 1 << 30

    paths = []
    for seed in (0, 1):
        p = tmp_path / f"stand{seed}.mcap"
        jio.write_log(p, standing_log_arrays(200, seed), source="sim", scenario="stand")
        paths.append(str(p))
    seen = []

    class Stop(Exception):
        pass

    def log_batch(logs, steps, params, remat_chunk, *a):
        seen.append(remat_chunk)
        raise Stop

    monkeypatch.setattr(TC, "log_batch", log_batch)
    # the exact gradient: 2 logs x 200 steps x 330 kB = 132 MB, over a quarter of 0.4 GB; one
    # log (66 MB) is not; the stand-in (auto's choice here) 2 x 200 x 60 kB = 24 MB is not
    monkeypatch.setattr(TC, "physical_memory", lambda: 0.4 * GB)
    exact = {"gradient": "exact"}
    for options, chunk in ((exact, TC.REMAT_CHUNK), ({**exact, "batch_size": 1}, None),
                           ({}, None), ({"gradient": "frozen"}, TC.REMAT_CHUNK),
                           ({"remat_chunk": 0}, None), ({"remat_chunk": None}, None),
                           ({"remat_chunk": 50}, 50)):
        with pytest.raises(Stop):
            tune_command(paths, str(tmp_path / "x.json"), **options)
        assert seen.pop() == chunk, options
    monkeypatch.setattr(TC, "physical_memory", lambda: 0.08 * GB)  # 24 MB over 20 MB
    with pytest.raises(Stop):
        tune_command(paths, str(tmp_path / "x.json"))
    assert seen.pop() == TC.REMAT_CHUNK
    for bad in (-1, "many", 2.5, True):
        assert tune_command(paths, str(tmp_path / "x.json"), remat_chunk=bad) == 2
        assert "--remat-chunk must be" in capsys.readouterr().err
    assert not seen and not (tmp_path / "x.json").exists()


def test_which_entries_of_r_the_fit_keeps():
    from tuning.cli import SENSOR_COMPONENTS, frozen_r_mask

    assert frozen_r_mask(12, None, True) is None
    assert frozen_r_mask(12, None, False).all() and frozen_r_mask(8, (0, 3), False).all()
    fr = frozen_r_mask(12, SENSOR_COMPONENTS["FULL"], True)
    assert fr.sum() == 8 and not fr[[0, 3, 6, 9]].any()


def test_r_is_fitted_by_default_only_for_a_likelihood_of_the_thesis_measurements():
    """``jaxest tune`` without ``--fit-r``/``--no-fit-r``: the default estimator's R (the
    IMU's level) stays; the thesis's hand-set R of z_full and z_acc is fitted by the
    likelihoods; the truth objective keeps R under either."""
    from tuning.cli import default_fit_r

    robust, thesis = E.EstimatorConfig(), E.EstimatorConfig.thesis()
    assert not default_fit_r("nll", robust) and not default_fit_r("nll_all", robust)
    assert default_fit_r("nll", thesis)
    assert default_fit_r("nll", E.EstimatorConfig.thesis(meas="ACC"))
    assert not default_fit_r("truth", thesis) and not default_fit_r("truth", robust)


def _simulated_log(path, name: str, seed: int, duration: float) -> None:
    """Simulate a scenario with :mod:`jaxest.sim.simulate` and write it as a log with truth."""
    from jaxest.sim import simulate as S

    sim = jax.device_get(S.simulate_scenario(name, seed=seed, duration=duration))
    t = np.asarray(sim.t_plan)
    T = t.shape[0]
    k = np.searchsorted(t, np.asarray(sim.t_imu) + 1e-9, side="right") - 1
    ok = k >= 0
    d = {"t": t}
    d.update({key: np.asarray(v) for key, v in sim.plan.items()})
    mask = np.zeros(T, bool)
    mask[k[ok]] = True
    for name_, width in (("orientation", 4), ("angular_velocity", 3),
                         ("linear_acceleration", 3)):
        a = np.full((T, width), np.nan)
        a[k[ok]] = np.asarray(sim.imu[name_])[ok]
        d["imu_" + name_] = np.where(mask[:, None], a, 0.0)
    d["imu_mask"] = mask
    tr = sim.truth
    d["truth"] = jio.Truth(np.asarray(tr["x_V"]), np.asarray(tr["x_S"]),
                           np.asarray(tr["com_position"]), np.asarray(tr["com_velocity"]),
                           np.asarray(tr["external_force"]), mask=np.ones(T, bool))
    jio.write_log(path, d, robot={k_: float(v) for k_, v in sim.robot.items()}
                  if isinstance(sim.robot, dict) else None, source="sim", scenario=name)


@pytest.mark.skipif(
    not __import__("os").environ.get("JAXEST_SLOW_TESTS"),
    reason="~60 s of compilation (simulator + truth objective); set JAXEST_SLOW_TESTS=1")
def test_truth_objective_smoke_fit_on_a_simulated_walk(tmp_path):
    S = pytest.importorskip("jaxest.sim.simulate")
    if not hasattr(S, "simulate_scenario"):
        pytest.skip("the simulator has no simulate_scenario yet")
    p = tmp_path / "walk.mcap"
    _simulated_log(p, "walk", 0, 0.4)
    out = tmp_path / "tuned.json"
    text = _io.StringIO()
    rc = tune_command([str(p)], str(out), estimator="thesis", objective="truth", steps=3,
                      lr=0.05, theta=0.0, warmup=0, progress=False, stream=text)
    assert rc == 0, text.getvalue()
    fo = json.loads(out.read_text())["fitted_on"]
    assert fo["objective"] == "truth"
    assert np.isfinite(fo["initial_train_loss"])
    assert fo["final_train_loss"] < fo["initial_train_loss"]


def test_model_uncertainty_adds_each_log_with_the_parameter_scaled_both_ways():
    from tuning.cli import parse_uncertainty, with_model_uncertainty

    p = E.default_params()
    logs, steps, params = with_model_uncertainty(["a", "b"], ["sa", "sb"], [p, p],
                                                 {"theta_S": 2.0, "m": 1.5})
    assert logs == ["a", "b"] + ["a", "a", "b", "b"] * 2
    assert steps == ["sa", "sb"] + ["sa", "sa", "sb", "sb"] * 2
    th = [float(q.biped.robot.theta_S) / float(p.biped.robot.theta_S) for q in params]
    m = [float(q.biped.robot.m) / float(p.biped.robot.m) for q in params]
    np.testing.assert_allclose(th, [1, 1, 2, 0.5, 2, 0.5, 1, 1, 1, 1])
    np.testing.assert_allclose(m, [1, 1, 1, 1, 1, 1, 1.5, 1 / 1.5, 1.5, 1 / 1.5])
    assert parse_uncertainty(["theta_S=2", " m = 1.5"]) == {"theta_S": 2.0, "m": 1.5}
    for bad in ("theta_S", "=2", "theta_S=x"):
        with pytest.raises(ValueError, match="NAME=FACTOR"):
            parse_uncertainty([bad])
    with pytest.raises(ValueError, match="above 1"):
        with_model_uncertainty(["a"], ["s"], [p], {"m": 0.5})
    with pytest.raises(ValueError, match="unknown model parameter"):
        with_model_uncertainty(["a"], ["s"], [p], {"inertia": 2.0})
