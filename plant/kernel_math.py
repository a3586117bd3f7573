"""Numeric helpers of the kernel: table interpolation, sign, and the mid-step speed estimate."""
from __future__ import annotations

from numba import njit

from .kernel_layout import JIT


@njit(inline="always", **JIT)
def _lerp(x, xs, ys, lo):
    """Between xs[lo] <= x < xs[lo + 1]."""
    hi = lo + 1
    f = (x - xs[lo]) / (xs[hi] - xs[lo])
    return ys[lo] + f * (ys[hi] - ys[lo])


@njit(**JIT)
def interp(x, xs, ys):
    """Linear interpolation with constant extrapolation (np.interp semantics); xs increasing."""
    n = xs.shape[0]
    if x <= xs[0]:
        return ys[0]
    if x >= xs[n - 1]:
        return ys[n - 1]
    lo = 0
    hi = n - 1
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if xs[mid] <= x:
            lo = mid
        else:
            hi = mid
    return _lerp(x, xs, ys, lo)


@njit(inline="always", **JIT)
def interp_walk(x, xs, ys, j, j_slope, slope):
    """:func:`interp` (to rounding) with the search started at interval ``j`` (the one found
    last time: the engine speed moves a fraction of an interval per step, so this is one or two
    comparisons instead of a bisection), and the slope of interval ``j_slope`` kept while the
    value stays in it (a multiply instead of interp's division, every step; the division would sit
    on the engine speed's step-to-step dependency chain). Start with ``j_slope = -1``.
    Returns (value, the interval found, j_slope, slope)."""
    n = xs.shape[0]
    if x <= xs[0]:
        return ys[0], 0, j_slope, slope
    if x >= xs[n - 1]:
        return ys[n - 1], n - 2, j_slope, slope
    while j > 0 and xs[j] > x:
        j -= 1
    while j < n - 2 and xs[j + 1] <= x:
        j += 1
    if j != j_slope:
        slope = (ys[j + 1] - ys[j]) / (xs[j + 1] - xs[j])
        j_slope = j
    return ys[j] + (x - xs[j]) * slope, j, j_slope, slope


@njit(inline="always", **JIT)
def _sign(v):
    if v > 0.0:
        return 1.0
    if v < 0.0:
        return -1.0
    return 0.0


@njit(inline="always", **JIT)
def _mid_step(w, a, a_before, dt):
    """The speed at the middle of the coming step, from the speed now and its mean accelerations
    over the last two steps (a at t - dt/2, a_before at t - 3 dt/2): w + dt/2 w' + dt^2/8 w''
    with w' = a + dt/2 w'' and w'' = (a - a_before) / dt, exact for a speed quadratic in time."""
    return w + dt * (0.875 * a - 0.375 * a_before)
