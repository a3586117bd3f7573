"""The zero-phase low-pass of the jerk metrics: a 2nd-order Butterworth run forward and back, as
``scipy.signal.sosfiltfilt`` runs it, in numpy alone (scipy is a test dependency only; the tests
hold this filter to scipy's).
"""
from __future__ import annotations

import math

import numpy as np


def butter2_lowpass(fc_hz: float, fs_hz: float) -> tuple[tuple[float, float, float], tuple[float, float]]:
    """2nd-order Butterworth low-pass by the bilinear transform, pre-warped at ``fc_hz``:
    ``(b0, b1, b2), (a1, a2)`` (a0 = 1), the coefficients of ``scipy.signal.butter(2, fc, fs=fs)``."""
    k = math.tan(math.pi * fc_hz / fs_hz)
    norm = 1.0 / (1.0 + math.sqrt(2.0) * k + k * k)
    b0 = k * k * norm
    return (b0, 2.0 * b0, b0), (2.0 * (k * k - 1.0) * norm, (1.0 - math.sqrt(2.0) * k + k * k) * norm)


#: samples of odd extension at each end of :func:`filtfilt_lowpass` (scipy's padlen for one section)
FILTFILT_EDGE = 9


def filtfilt_lowpass(x: np.ndarray, fc_hz: float, fs_hz: float) -> np.ndarray:
    """``x`` low-passed forward and back (zero phase) by :func:`butter2_lowpass`, as
    ``scipy.signal.sosfiltfilt`` does it: odd extension by 9 samples at each end, each pass started
    in the steady state of its first sample (direct form II transposed). Needs 10 samples or more."""
    (b0, b1, b2), (a1, a2) = butter2_lowpass(fc_hz, fs_hz)
    edge = FILTFILT_EDGE
    x = np.asarray(x, dtype=float)
    if len(x) <= edge:
        raise ValueError(f"filtfilt_lowpass needs more than {edge} samples, got {len(x)}")
    ext = np.concatenate((2.0 * x[0] - x[edge:0:-1], x, 2.0 * x[-1] - x[-2:-edge - 2:-1]))
    zi0 = (b1 - a1 * b0 + b2 - a2 * b0) / (1.0 + a1 + a2)      # the steady state of a unit step
    zi1 = b2 - a2 * b0 - a2 * zi0

    def one_pass(u: list[float]) -> list[float]:
        z0, z1 = zi0 * u[0], zi1 * u[0]
        out = []
        for v in u:
            y = b0 * v + z0
            z0 = b1 * v - a1 * y + z1
            z1 = b2 * v - a2 * y
            out.append(y)
        return out

    y = one_pass(ext.tolist())
    y = one_pass(y[::-1])[::-1]
    return np.asarray(y[edge:-edge])
