"""jaxest.core.dsp against its references in scipy.signal / scipy.ndimage, on random inputs:
the spectra, medians, peaks, widths, notch designs and filtered sequences the IMU notches
use, equal to rounding; and the command line's modules no longer import scipy.signal."""

import subprocess
import sys

import numpy as np
import pytest
from scipy import ndimage, signal

from jaxest.core import dsp

FS = 200.0


@pytest.mark.parametrize("seed", range(6))
def test_welch_matches_scipy(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(64, 4000))
    nperseg = int(rng.integers(32, min(600, n) + 1))  # odd and even lengths
    x = 0.01 * rng.normal(size=n).cumsum() + rng.normal(size=n) + 0.1 * np.arange(n) / n
    f_ref, p_ref = signal.welch(x, fs=FS, nperseg=nperseg, detrend="linear")
    f, p = dsp.welch(x, FS, nperseg)
    np.testing.assert_allclose(f, f_ref, rtol=1e-14)
    np.testing.assert_allclose(p, p_ref, rtol=0, atol=1e-12 * p_ref.max())


@pytest.mark.parametrize("seed", range(6))
def test_median_peaks_and_widths_match_scipy(seed):
    rng = np.random.default_rng(seed)
    v = np.round(rng.normal(size=int(rng.integers(5, 400))), 1)  # rounded: flat tops and ties
    for size in (1, 3, 9, 31, 101):
        np.testing.assert_array_equal(dsp.running_median(v, size),
                                      ndimage.median_filter(v, size=size, mode="nearest"))
    peaks, _ = signal.find_peaks(v)
    np.testing.assert_array_equal(dsp.local_maxima(v), peaks)
    assert len(peaks) > 0
    p = np.exp(v)
    np.testing.assert_allclose(dsp.half_prominence_widths(p, peaks),
                               signal.peak_widths(p, peaks, rel_height=0.5)[0], rtol=1e-12)


def test_local_maxima_edges_and_plateaus():
    assert dsp.local_maxima(np.array([3.0, 1, 2, 2, 2, 1, 4])).tolist() == [3]
    assert dsp.local_maxima(np.array([0.0, 1, 1, 0])).tolist() == [1]  # left of two middles
    assert dsp.local_maxima(np.array([0.0, 1, 1, 1])).tolist() == []  # a top at the end
    assert dsp.local_maxima(np.array([1.0, 2.0])).tolist() == []


@pytest.mark.parametrize("seed", range(4))
def test_notch_design_and_the_blocked_cascade_match_scipy(seed):
    rng = np.random.default_rng(seed)
    sections = []
    for _ in range(int(rng.integers(1, 6))):
        f0, q = rng.uniform(0.5, 99.0), rng.uniform(0.5, 40.0)
        b, a = signal.iirnotch(f0, q, fs=FS)
        section = dsp.notch_section(f0, q, FS)
        np.testing.assert_allclose(section, np.concatenate([b, a]), rtol=0, atol=1e-15)
        sections.append(section)
    sos = np.array(sections)
    x = 3.0 + rng.normal(size=int(rng.integers(1, 3000)))
    ref, _ = signal.sosfilt(sos, x, zi=signal.sosfilt_zi(sos) * x[0])
    for block in (1, 7, 256, 5000):  # block length changes only the rounding
        np.testing.assert_allclose(dsp.sos_filter(sos, x, block=block), ref, rtol=0,
                                   atol=1e-12 * np.abs(x).max())


def test_a_constant_passes_the_cascade_unchanged():
    sos = np.array([dsp.notch_section(f, f / 2.0, FS) for f in (18.0, 31.0, 52.0)])
    np.testing.assert_allclose(dsp.sos_filter(sos, np.full(1000, 9.81)), 9.81, rtol=0,
                               atol=1e-12)


def test_the_command_line_does_not_import_scipy_signal():
    code = ("import sys, jaxest.cli, jaxest.pipeline, jaxest.core.notch; "
            "print(sorted(m for m in sys.modules if m.startswith(('scipy.signal', "
            "'scipy.ndimage', 'scipy.stats'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout
    assert out.strip() == "[]"
