"""Structural-vibration notches for IMU signals: find narrow spectral peaks, remove them.

The thesis names the problem (sec. 1.2, 2): the structure's vibrations make the IMU signals
"strongly oscillating". The EKF assumes white measurement noise; a resonance is coloured
noise, which a likelihood fit of R can only explain by trusting (or distrusting) the sensor
at every frequency at once. Narrowband resonances are removed here, ahead of the filter, by a
cascade of causal second-order IIR notches (what flight controllers do with gyro resonances):

1. :func:`find_resonances` -- Welch power spectrum of one channel; a peak above ``fmin``
   whose power exceeds the local spectral floor (running median) by ``prominence`` is a
   resonance. Its frequency is refined by a parabola through the log-spectrum's three top
   bins; its notch bandwidth is the peak's measured half-power width, at least
   ``min_bandwidth_bins`` spectral bins.
2. :func:`notch_signal` -- the notches applied to a sample sequence, restarted after gaps, each
   segment started in the filters' steady state for its first sample (no start transient).
3. :func:`notch_imu` -- both on the IMU's angular velocity and linear acceleration as the
   estimator receives them (aligned to the filter steps with a sample mask); every axis of a
   sensor gets the resonances found on any of its axes (:func:`merge_notches`).

The notches are causal, so an estimate never uses future samples (as on the robot). A notch
of bandwidth ``b`` at ``f0`` delays a component at ``f << f0`` by about
``b / (2 pi f0^2)`` s (0.6 ms for 1.2 Hz at 18 Hz). The orientation quaternion is left alone:
it is the IMU's own fused estimate, not a raw sensor channel. Plain numpy (not traced; the
spectral routines are :mod:`jaxest.core.dsp`'s): this runs once per log when its steps are
prepared.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple, Sequence

import numpy as np

from jaxest.core import dsp


class Notch(NamedTuple):
    """One notch: centre ``frequency`` and -3 dB ``bandwidth`` [Hz]; ``prominence``: the
    peak's power over the local spectral floor (``inf`` for a notch given by the user)."""

    frequency: float
    bandwidth: float
    prominence: float = float("inf")


@dataclasses.dataclass(frozen=True)
class NotchConfig:
    """How IMU resonances are found (static, hashable: part of the estimator's config).

    frequencies: fixed notch centres [Hz]; empty: found per log and channel
                 (:func:`find_resonances`).
    bandwidth:   [Hz] of fixed notches.
    fmin:        [Hz] lowest frequency searched; below it is the gait's own motion
                 (steps at 1-2 Hz and their first harmonics).
    prominence:  peak power over the running-median floor needed to call it a resonance.
    max_peaks:   most notches per axis (the most prominent are kept).
    per_axis:    notch each axis at its own resonances only; by default every axis of a
                 sensor is notched at all the resonances found on any of its axes (a
                 structural mode shakes the IMU in several directions, and on one axis it
                 may hide under the gait's impacts).
    resolution:  [Hz] target spectral resolution of the search (Welch segments of
                 fs/resolution samples, shortened to a quarter of the log).
    min_bandwidth_bins: narrowest notch, in spectral bins (a tone's Hann-window peak is 1.44
                 bins wide at half power).
    """

    frequencies: tuple[float, ...] = ()
    bandwidth: float = 2.0
    fmin: float = 8.0
    prominence: float = 10.0
    max_peaks: int = 4
    resolution: float = 0.5
    min_bandwidth_bins: float = 1.5
    per_axis: bool = False

    def describe(self) -> str:
        """``"auto"`` or the fixed frequencies, comma-separated (the CLI's spelling)."""
        if not self.frequencies:
            return "auto"
        return ",".join(f"{f:g}" for f in self.frequencies)


def parse_notch(text: str | None) -> NotchConfig | None:
    """The CLI's ``--imu-notch``: ``off`` (None), ``auto``, or frequencies ``18,31,52`` [Hz].

    Raises:
        ValueError: anything else, or a frequency that is not a positive number.
    """
    if text is None or text.strip().lower() in ("", "off", "none"):
        return None
    if text.strip().lower() == "auto":
        return NotchConfig()
    try:
        freqs = tuple(float(f) for f in text.split(","))
    except ValueError:
        raise ValueError(f"{text!r}: expected 'off', 'auto' or frequencies in Hz such as "
                         "'18,31,52'") from None
    if not all(np.isfinite(f) and f > 0 for f in freqs):
        raise ValueError(f"{text!r}: notch frequencies must be positive numbers of Hz")
    return NotchConfig(frequencies=freqs)


def sample_rate(t: np.ndarray) -> float:
    """Mean sample rate [Hz] of sample times ``t`` (N,) [s]: robust to samples snapped to a
    step grid (alternating 4/6 ms intervals give 200 Hz). Gaps longer than three median
    intervals are left out."""
    d = np.diff(np.asarray(t, float))
    if d.size == 0:
        return float("nan")
    ok = d <= 3.0 * np.median(d)
    return float(np.sum(ok) / np.sum(d[ok]))


def find_resonances(x: np.ndarray, fs: float, config: NotchConfig = NotchConfig()
                    ) -> tuple[Notch, ...]:
    """Narrow spectral peaks of one channel ``x`` (N,) sampled at ``fs`` [Hz].

    Returns the resonances, most prominent first (at most ``config.max_peaks``); none for a
    white or smooth signal, or one too short (fewer than 128 samples). The search runs from
    ``config.fmin`` up to 0.49 ``fs``: a mode above the Nyquist frequency shows aliased below
    it, up to next to it (a 52 Hz mode at 48 Hz in a 100 Hz IMU). The spectral resolution
    is ``config.resolution``, coarser for logs shorter than ``4 fs / resolution`` samples.
    """
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    # at least 4 segments (7 with the half overlap): an averaged spectrum, so that a noise
    # bin reaching ``prominence`` times the floor is practically impossible
    nperseg = int(min(fs / config.resolution, x.size // 4)) if np.isfinite(fs) else 0
    if nperseg < 32:
        return ()
    f, p = dsp.welch(x - x.mean(), fs, nperseg)
    df = f[1] - f[0]
    if not np.any(p > 0):
        return ()
    logp = np.log(np.maximum(p, np.max(p) * 1e-300))
    floor = dsp.running_median(logp, max(9, int(round(6.0 / df)) | 1))
    search = (f >= config.fmin) & (f <= 0.49 * fs)
    peaks = [k for k in dsp.local_maxima(logp)
             if search[k] and logp[k] - floor[k] > np.log(config.prominence)]
    if not peaks:
        return ()
    widths = dsp.half_prominence_widths(p, np.asarray(peaks)) * df
    found = []
    for k, w in zip(peaks, widths):
        a, b, c = logp[k - 1], logp[k], logp[k + 1]
        shift = 0.5 * (a - c) / (a - 2.0 * b + c) if a - 2.0 * b + c < 0 else 0.0
        found.append(Notch(float(f[k] + shift * df), float(max(w, config.min_bandwidth_bins * df)),
                           float(np.exp(logp[k] - floor[k]))))
    found.sort(key=lambda n: -n.prominence)
    return tuple(found[: config.max_peaks])


def _sos(notches: Sequence[Notch], fs: float) -> np.ndarray | None:
    """Second-order sections of the notch cascade (notches at or above Nyquist are dropped)."""
    rows = []
    for n in notches:
        if not 0.0 < n.frequency < 0.5 * fs:
            continue
        rows.append(dsp.notch_section(n.frequency, n.frequency / n.bandwidth, fs))
    return np.array(rows) if rows else None


def notch_signal(x: np.ndarray, t: np.ndarray, notches: Sequence[Notch]) -> np.ndarray:
    """``x`` (N,) sampled at times ``t`` (N,) [s] with the notches removed (causal).

    The cascade restarts after a gap longer than three median intervals, and every segment
    starts in the steady state of its first sample, so a constant passes unchanged.
    """
    x = np.asarray(x, float)
    t = np.asarray(t, float)
    fs = sample_rate(t)
    sos = _sos(notches, fs) if x.size > 1 else None
    if sos is None:
        return x.copy()
    d = np.diff(t)
    cuts = np.flatnonzero(d > 3.0 * np.median(d)) + 1
    out = np.empty_like(x)
    for seg in np.split(np.arange(x.size), cuts):
        out[seg] = dsp.sos_filter(sos, x[seg])
    return out


IMU_CHANNELS = ("angular_velocity", "linear_acceleration")
"""The IMU fields notched (per axis); the orientation quaternion is passed through."""


def find_imu_notches(imu: dict, mask: np.ndarray, t: np.ndarray, config: NotchConfig
                     ) -> dict[str, tuple[tuple[Notch, ...], ...]]:
    """The notches of each axis of each notched IMU field (below Nyquist), without applying
    them. Arguments as :func:`notch_imu`."""
    mask = np.asarray(mask, bool)
    fs = sample_rate(np.asarray(t, float)[mask])
    used = {}
    for name in IMU_CHANNELS:
        values = np.asarray(imu[name], float)
        n_axes = values.shape[1]
        if config.frequencies:
            found = [tuple(Notch(f, config.bandwidth) for f in config.frequencies)] * n_axes
        else:
            found = [find_resonances(values[mask, a], fs, config) for a in range(n_axes)]
            if not config.per_axis:
                found = [merge_notches([n for ax in found for n in ax])] * n_axes
        used[name] = tuple(tuple(n for n in ax if 0.0 < n.frequency < 0.5 * fs) for ax in found)
    return used


def notch_imu(imu: dict, mask: np.ndarray, t: np.ndarray, config: NotchConfig
              ) -> tuple[dict, dict[str, tuple[tuple[Notch, ...], ...]]]:
    """Remove resonances from IMU fields aligned to the filter's steps.

    imu: ``angular_velocity``, ``linear_acceleration`` (T, 3) (and any other fields, passed
    through); mask (T,) bool: True where a new finite sample arrived; t (T,) [s].
    Only the samples (mask True) are filtered, as the sequence the IMU produced; other rows
    are unchanged. Returns the new dict and, per notched field, the notches of each axis
    (:func:`find_imu_notches`).
    """
    mask = np.asarray(mask, bool)
    ts = np.asarray(t, float)[mask]
    used = find_imu_notches(imu, mask, t, config)
    out = dict(imu)
    for name, axes in used.items():
        values = np.array(imu[name], float)
        for a, notches in enumerate(axes):
            values[mask, a] = notch_signal(values[mask, a], ts, notches)
        out[name] = values
    return out, used


def merge_notches(notches: Sequence[Notch]) -> tuple[Notch, ...]:
    """One notch per resonance: notches whose centres lie within half their widths of each
    other (the same mode seen on several axes) become one, at the prominence-weighted mean
    frequency with the largest width and prominence."""
    merged: list[list[Notch]] = []
    for n in sorted(notches, key=lambda n: n.frequency):
        last = merged[-1] if merged else None
        if last and n.frequency - last[-1].frequency <= 0.5 * max(n.bandwidth, last[-1].bandwidth):
            last.append(n)
        else:
            merged.append([n])
    out = []
    for group in merged:
        w = np.array([min(n.prominence, 1e12) for n in group])
        f = float(np.sum(w * [n.frequency for n in group]) / np.sum(w))
        out.append(Notch(f, max(n.bandwidth for n in group), max(n.prominence for n in group)))
    return tuple(out)


def describe(used: dict[str, tuple[tuple[Notch, ...], ...]]) -> str:
    """One line naming the notched frequencies, e.g. ``angular_velocity 18.0, 31.0 Hz; ...``."""
    parts = []
    for name, axes in used.items():
        freqs = sorted(n.frequency for ax in axes for n in ax)
        groups: list[list[float]] = []
        for f in freqs:  # the same resonance seen on several axes: within 1 Hz
            if groups and f - groups[-1][-1] <= 1.0:
                groups[-1].append(f)
            else:
                groups.append([f])
        text = ", ".join(f"{np.mean(g):.0f}" for g in groups)
        parts.append(f"{name} " + (text + " Hz" if groups else "none"))
    return "; ".join(parts)
