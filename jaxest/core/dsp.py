"""The few signal-processing routines the IMU notches need, in plain numpy (host side).

Each one computes what its ``scipy.signal`` / ``scipy.ndimage`` namesake computes (the tests
check them against scipy to rounding); they live here because importing ``scipy.signal``
(with ``scipy.stats`` behind it) took 1.3-2 s of every command's start, more than the
filter itself on a short log (``docs/performance.md``).

- :func:`welch` -- averaged modified periodogram (Hann window, half overlap, linear detrend
  per segment), a one-sided power spectral density.
- :func:`running_median` -- centred running median, the edges extended by their values.
- :func:`local_maxima`, :func:`half_prominence_widths` -- the peaks of a sequence and their
  widths at half their topographic prominence.
- :func:`notch_section` -- the second-order IIR notch (bilinear transform, -3 dB bandwidth
  ``f0 / Q``).
- :func:`sos_filter` -- a cascade of second-order sections run from its steady state for a
  constant input, evaluated in blocks: matrix products instead of a Python loop over samples.
"""

from __future__ import annotations

import numpy as np


def welch(x: np.ndarray, fs: float, nperseg: int) -> tuple[np.ndarray, np.ndarray]:
    """One-sided power spectral density of ``x`` (N,), N >= ``nperseg``, sampled at ``fs``
    [Hz]: the mean of the periodograms of segments of ``nperseg`` samples overlapping by half,
    each detrended by its least-squares line and weighted by a periodic Hann window.

    Returns ``(f, p)``: frequencies (nperseg // 2 + 1,) [Hz] and density [units² / Hz].
    """
    x = np.asarray(x, float)
    step = nperseg - nperseg // 2
    n_seg = (x.size - nperseg // 2) // step
    segs = np.lib.stride_tricks.sliding_window_view(x, nperseg)[::step][:n_seg]
    k = np.arange(nperseg, dtype=float)
    kc = k - k.mean()
    centred = segs - segs.mean(axis=1, keepdims=True)
    slope = centred @ kc / (kc @ kc)
    resid = centred - slope[:, None] * kc[None, :]
    window = 0.5 - 0.5 * np.cos(2.0 * np.pi * k / nperseg)
    spec = np.abs(np.fft.rfft(resid * window, axis=1)) ** 2 / (fs * np.sum(window ** 2))
    last = None if nperseg % 2 else -1  # the Nyquist bin of an even length is not doubled
    spec[:, 1:last] *= 2.0
    return np.fft.rfftfreq(nperseg, 1.0 / fs), spec.mean(axis=0)


def running_median(v: np.ndarray, size: int) -> np.ndarray:
    """Median of each window of ``size`` (odd) samples centred on each element of ``v`` (N,);
    beyond the ends, the first and last values repeat."""
    half = size // 2
    padded = np.pad(np.asarray(v, float), half, mode="edge")
    return np.median(np.lib.stride_tricks.sliding_window_view(padded, size), axis=1)


def local_maxima(x: np.ndarray) -> np.ndarray:
    """Indices (int) of the local maxima of ``x`` (N,): samples above both neighbours, and of
    a flat top above both of its neighbours its middle sample (the left one of two middles).
    The first and last samples are never maxima."""
    x = np.asarray(x, float)
    peaks = []
    i, n = 1, x.size
    while i < n - 1:
        if x[i - 1] < x[i]:
            j = i + 1
            while j < n - 1 and x[j] == x[i]:
                j += 1
            if x[j] < x[i]:
                peaks.append((i + j - 1) // 2)
            i = j
        else:
            i += 1
    return np.asarray(peaks, dtype=int)


def _prominence(x: np.ndarray, peak: int) -> tuple[float, int, int]:
    """Topographic prominence of ``x[peak]`` and its bases: on each side the lowest sample
    before the sequence first rises above the peak (or ends); the prominence is the peak's
    height above the higher of the two."""
    top = x[peak]
    bases = []
    for direction in (-1, 1):
        i = base = peak
        low = top
        while 0 <= i < x.size and x[i] <= top:
            if x[i] < low:
                low, base = x[i], i
            i += direction
        bases.append((low, base))
    (left_min, left), (right_min, right) = bases
    return top - max(left_min, right_min), left, right


def half_prominence_widths(x: np.ndarray, peaks: np.ndarray) -> np.ndarray:
    """Widths, in samples, of the peaks ``peaks`` of ``x`` at half their prominence: the
    distance between the two crossings of that height (linearly interpolated between
    samples), each searched no further than the peak's base on its side."""
    x = np.asarray(x, float)
    widths = np.empty(len(peaks))
    for n, peak in enumerate(peaks):
        prominence, left, right = _prominence(x, int(peak))
        height = x[peak] - 0.5 * prominence
        i = peak
        while left < i and height < x[i]:
            i -= 1
        left_cross = i + ((height - x[i]) / (x[i + 1] - x[i]) if x[i] < height else 0.0)
        i = peak
        while i < right and height < x[i]:
            i += 1
        right_cross = i - ((height - x[i]) / (x[i - 1] - x[i]) if x[i] < height else 0.0)
        widths[n] = right_cross - left_cross
    return widths


def notch_section(f0: float, q: float, fs: float) -> np.ndarray:
    """Second-order IIR notch at ``f0`` [Hz] with quality ``q`` (-3 dB bandwidth f0 / q) for
    the sample rate ``fs`` [Hz]: one section ``[b0, b1, b2, 1, a1, a2]`` (unit gain at 0 Hz
    and Nyquist, zero at f0)."""
    w0 = 2.0 * np.pi * f0 / fs
    beta = np.tan(0.5 * w0 / q)
    gain = 1.0 / (1.0 + beta)
    c = -2.0 * np.cos(w0)
    return np.array([gain, gain * c, gain, 1.0, gain * c, 2.0 * gain - 1.0])


def _state_space(sos: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """The cascade of sections ``sos`` (K, 6) (each normalised to a0 = 1, transposed direct
    form II) as one state-space system ``s' = A s + B u``, ``y = C s + D u`` of order 2K."""
    k = sos.shape[0]
    A = np.zeros((2 * k, 2 * k))
    B = np.zeros(2 * k)
    cu, du = np.zeros(2 * k), 1.0  # the current section's input, from the state and u
    for i, (b0, b1, b2, _, a1, a2) in enumerate(sos):
        r = slice(2 * i, 2 * i + 2)
        # section i, input v: y = s1 + b0 v,
        # s1' = -a1 s1 + s2 + (b1 - a1 b0) v, s2' = -a2 s1 + (b2 - a2 b0) v
        g = np.array([b1 - a1 * b0, b2 - a2 * b0])
        A[r, :] += np.outer(g, cu)
        A[r, r] += np.array([[-a1, 1.0], [-a2, 0.0]])
        B[r] = g * du
        out = np.zeros(2 * k)
        out[2 * i] = 1.0
        cu, du = out + b0 * cu, b0 * du
    return A, B, cu, du


def sos_filter(sos: np.ndarray, x: np.ndarray, block: int = 256) -> np.ndarray:
    """``x`` (N,) through the cascade of second-order sections ``sos`` (K, 6), started in the
    cascade's steady state for a constant input ``x[0]`` (so a constant passes unchanged).

    Runs in blocks of ``block`` samples: within a block the output is the initial state's
    free response plus the input convolved with the impulse response (a matrix product); only
    the state at each block's end is carried from block to block.
    """
    x = np.asarray(x, float)
    A, B, C, D = _state_space(np.asarray(sos, float))
    n = A.shape[0]
    length = min(block, x.size)
    powers = np.empty((length + 1, n, n))  # A^0 .. A^L
    powers[0] = np.eye(n)
    for k in range(length):
        powers[k + 1] = A @ powers[k]
    free = C @ powers[:length]  # (L, n): row k is C A^k
    impulse = np.concatenate([[D], free[:-1] @ B])  # h_0 = D, h_k = C A^(k-1) B
    lag = np.arange(length)[:, None] - np.arange(length)[None, :]
    toeplitz = np.where(lag >= 0, impulse[np.clip(lag, 0, None)], 0.0)  # (L, L)
    to_end = (powers[length - 1::-1] @ B).T  # (n, L): column j is A^(L-1-j) B
    n_blocks = -(-x.size // length)
    u = np.zeros((n_blocks, length))
    u.reshape(-1)[: x.size] = x
    driven = u @ to_end.T  # (blocks, n): each block's end state from its own input
    states = np.empty((n_blocks, n))
    states[0] = np.linalg.solve(np.eye(n) - A, B) * x[0]
    for b in range(1, n_blocks):
        states[b] = powers[length] @ states[b - 1] + driven[b - 1]
    y = u @ toeplitz.T + states @ free.T
    return y.reshape(-1)[: x.size]
