"""A root on a bracket: the Illinois variant of the secant (regula falsi) method, shared by
the multiplier search of the projected step and the area correction of a level set."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np


def illinois(
    f: Callable[[float], float],
    lo: float,
    f_lo: float,
    hi: float,
    f_hi: float,
    tol: float,
    max_iter: int = 40,
) -> float:
    """A point of ``[lo, hi]`` (``f_lo``, ``f_hi`` of opposite signs) where ``|f| <= tol``.

    Stops at the first such point, when the bracket is 1e-12 (relative) narrow or after
    ``max_iter`` evaluations; returns the last point evaluated (``hi`` when an end is
    already within ``tol``: ``lo`` is taken as the one outside it).
    """
    x, side = hi, 0
    if abs(f_hi) <= tol:
        return hi
    if abs(f_lo) <= tol:
        return lo
    for _ in range(max_iter):
        if abs(hi - lo) <= 1e-12 * max(1.0, abs(lo)):
            break
        x = (lo * f_hi - hi * f_lo) / (f_hi - f_lo)
        fx = f(x)
        if abs(fx) <= tol:
            break
        if np.sign(fx) == np.sign(f_hi):
            hi, f_hi = x, fx
            if side == -1:
                f_lo *= 0.5
            side = -1
        else:
            lo, f_lo = x, fx
            if side == 1:
                f_hi *= 0.5
            side = 1
    return x
