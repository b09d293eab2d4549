"""IMU resonance notches (jaxest.core.notch): detection on synthetic spectra, removal, what
passes unchanged, gaps, the step-grid alignment, and the estimator's measurements on a
simulated vibrating log against its truth."""

from pathlib import Path

import numpy as np
import pytest
from scipy import signal

from jaxest import io, pipeline
from jaxest.biped import estimator as E
from jaxest.core import notch as N

FS = 200.0
DATA = Path(__file__).resolve().parents[2] / "data"


def tones(t, freqs, amp, rng):
    return sum(amp * np.sin(2 * np.pi * f * t + rng.uniform(0, 2 * np.pi)) for f in freqs)


@pytest.mark.parametrize("seed", range(4))
def test_finds_the_tones_of_a_noisy_signal_and_nothing_in_white_noise(seed):
    rng = np.random.default_rng(seed)
    t = np.arange(800) / FS  # 4 s
    gait = 0.3 * np.sin(2 * np.pi * 1.1 * t) + 0.1 * np.sin(2 * np.pi * 3.3 * t)
    noise = 0.005 * rng.normal(size=t.size)
    found = N.find_resonances(gait + noise + tones(t, (18.3, 41.7), 0.01, rng), FS)
    assert sorted(round(n.frequency, 1) for n in found) == [18.3, 41.7]
    for n in found:
        assert n.prominence > 10.0 and 0.5 < n.bandwidth < 3.0
    assert N.find_resonances(gait + noise, FS) == ()  # the gait is below fmin, noise is flat
    assert N.find_resonances(noise[:50], FS) == ()  # too short to resolve anything


def test_a_mode_aliased_next_to_nyquist_is_found_and_removed():
    """A 100 Hz IMU sees a 52 Hz structural mode at 48 Hz, 0.48 of its rate (the search
    stopped at 0.45 and missed it); the notch there removes it and passes the gait."""
    rng = np.random.default_rng(3)
    fs = 100.0
    t = np.arange(2000) / fs  # 20 s
    gait = 0.3 * np.sin(2 * np.pi * 1.1 * t)
    x = gait + 0.005 * rng.normal(size=t.size) + tones(t, (18.0, 31.0, 48.0), 0.02, rng)
    found = N.find_resonances(x, fs)
    assert sorted(round(n.frequency) for n in found) == [18, 31, 48]
    late = t > 2.0
    y = N.notch_signal(x, t, found)
    assert np.sqrt(np.mean((y - gait)[late] ** 2)) < 0.01  # the noise's 0.005 and the delay


def test_a_notch_removes_its_tone_passes_a_constant_and_delays_the_gait_by_about_a_ms():
    rng = np.random.default_rng(0)
    t = np.arange(1600) / FS
    slow = 0.2 * np.sin(2 * np.pi * 1.0 * t)
    x = 0.7 + slow + tones(t, (18.0, 52.0), 0.05, rng)
    y = N.notch_signal(x, t, N.find_resonances(x, FS))
    late = t > 1.0  # after the notches' ~0.3 s settling
    assert np.sqrt(np.mean((y - 0.7 - slow)[late] ** 2)) < 0.05 * 0.05
    const = N.notch_signal(np.full(400, 9.81), t[:400], [N.Notch(18.0, 2.0)])
    np.testing.assert_allclose(const, 9.81, rtol=0, atol=1e-12)  # steady state from sample 0
    # the gait's delay: the phase of the cascade at 1 Hz
    sos = N._sos(N.find_resonances(x, FS), FS)
    w, h = signal.sosfreqz(sos, worN=[1.0], fs=FS)
    assert abs(abs(h[0]) - 1.0) < 1e-3 and 0 < -np.angle(h[0]) / (2 * np.pi) < 2e-3


def test_notches_restart_after_a_gap_and_fixed_frequencies_need_no_search():
    t = np.concatenate([np.arange(300), 400 + np.arange(300)]) / FS  # 0.5 s gap
    x = np.concatenate([np.full(300, 1.0), np.full(300, -2.0)])  # a step across the gap
    y = N.notch_signal(x, t, [N.Notch(31.0, 2.0)])
    np.testing.assert_allclose(y, x, atol=1e-12)  # no transient from the step
    assert N.notch_signal(x, t, []).tolist() == x.tolist()
    assert N.notch_signal(x, t, [N.Notch(150.0, 2.0)]).tolist() == x.tolist()  # above Nyquist


def test_samples_snapped_to_the_step_grid_keep_their_rate_and_only_samples_change():
    T = 2000  # 4 s at 500 Hz, IMU at 200 Hz snapped to the 2 ms grid (4/6 ms intervals)
    t = np.arange(T) * 0.002
    mask = np.zeros(T, bool)
    mask[np.round(np.arange(0, 4.0, 0.005) / 0.002).astype(int)] = True
    assert abs(N.sample_rate(t[mask]) - 200.0) < 0.1
    rng = np.random.default_rng(1)
    ts = t[mask]
    gyro = np.full((T, 3), np.nan)
    gyro[mask] = 0.005 * rng.normal(size=(mask.sum(), 3))
    gyro[mask, 1] += tones(ts, (31.0,), 0.01, rng)
    acc = np.full((T, 3), np.nan)
    acc[mask] = [0, 0, 9.81]
    imu = {"angular_velocity": gyro, "linear_acceleration": acc, "orientation": "passed"}
    out, used = N.notch_imu(imu, mask, t, N.NotchConfig(per_axis=True))
    assert [len(a) for a in used["angular_velocity"]] == [0, 1, 0]
    assert abs(used["angular_velocity"][1][0].frequency - 31.0) < 0.1
    assert used["linear_acceleration"] == ((), (), ())
    assert out["orientation"] == "passed"
    assert np.all(np.isnan(out["angular_velocity"][~mask]))
    np.testing.assert_array_equal(out["angular_velocity"][mask, 0], gyro[mask, 0])
    np.testing.assert_allclose(out["linear_acceleration"][mask], acc[mask], atol=1e-12)
    assert "31 Hz" in N.describe(used) and "linear_acceleration none" in N.describe(used)
    shared, used = N.notch_imu(imu, mask, t, N.NotchConfig())  # default: the sensor's modes
    assert used["angular_velocity"] == (used["angular_velocity"][1],) * 3
    # the same notch (the merge's weighted mean may move its frequency by an ulp)
    np.testing.assert_allclose(shared["angular_velocity"][mask, 1],
                               out["angular_velocity"][mask, 1], rtol=1e-9, atol=1e-15)
    assert not np.allclose(shared["angular_velocity"][mask, 0], gyro[mask, 0])
    fixed, used = N.notch_imu(imu, mask, t, N.NotchConfig(frequencies=(31.0, 120.0)))
    assert used["angular_velocity"][0] == (N.Notch(31.0, 2.0),)  # 120 Hz > Nyquist: dropped


def test_merging_the_axes_modes_keeps_one_notch_per_resonance():
    a, b = N.Notch(18.0, 1.0, 100.0), N.Notch(18.2, 1.5, 300.0)
    (m,) = N.merge_notches([a, b])
    assert m.frequency == pytest.approx(18.15) and m.bandwidth == 1.5 and m.prominence == 300.0
    assert len(N.merge_notches([a, N.Notch(31.0, 1.0, 50.0), b])) == 2
    assert N.merge_notches([]) == ()


def test_parse_notch_spellings():
    assert N.parse_notch(None) is None and N.parse_notch("off") is None
    assert N.parse_notch("auto") == N.NotchConfig()
    cfg = N.parse_notch("18, 31.5,52")
    assert cfg.frequencies == (18.0, 31.5, 52.0) and cfg.describe() == "18,31.5,52"
    assert N.parse_notch(cfg.describe()) == cfg and N.NotchConfig().describe() == "auto"
    for bad in ("fast", "18,-3", "18,,31", "nan"):
        with pytest.raises(ValueError, match="notch|expected"):
            N.parse_notch(bad)


def test_on_a_vibrating_simulated_log_the_measured_rates_come_closer_to_the_truth():
    """walk.mcap was simulated with the structure's 18/31/52 Hz vibration: with the notches,
    the gyro-derived rate measurements (eq. E.3/E.4) are nearer the true rates."""
    log = io.read_log(DATA / "walk.mcap", require_truth=True)
    raw = pipeline.steps_from_log(log, E.EstimatorConfig.thesis(imu_mode="mask"))
    cfg = E.EstimatorConfig.thesis(imu_mode="mask", imu_notch=N.NotchConfig())
    notched = pipeline.steps_from_log(log, cfg)
    truth = np.stack([log.truth.x_V[:, 3], log.truth.x_S[:, 3]], -1)
    late = np.asarray(log.imu_mask) & (log.t - log.t[0] > 0.5)
    err = {k: np.sqrt(np.mean((np.asarray(s.u.imu.dphi)[late] - truth[late]) ** 2, 0))
           for k, s in (("raw", raw), ("notched", notched))}
    assert np.all(err["notched"] < 0.5 * err["raw"]), err
    text = pipeline.imu_notches(log, cfg)
    for f in ("18", "31", "52"):
        assert f in text
    assert pipeline.imu_notches(log, E.EstimatorConfig.thesis()) is None
