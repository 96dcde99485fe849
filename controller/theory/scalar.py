"""Bounded scalar minimisation for the inner problems of the theorem searches (pure numerics).

``fminbound`` is Brent's bounded method (golden section with parabolic interpolation), step for
step the algorithm of ``scipy.optimize.minimize_scalar(method="bounded")``, written on Python
floats: the same iterates and the same result, bit for bit (IEEE arithmetic on floats and on numpy
scalars is the same), without numpy scalar calls in the loop and the result object around it.
The Theorem 1 search solves one such problem per objective evaluation (thousands per run), where
scipy's per-iteration overhead was most of the cost.
"""

from __future__ import annotations

import math
from typing import Callable

_SQRT_EPS = math.sqrt(2.2e-16)
_GOLDEN = 0.5 * (3.0 - math.sqrt(5.0))


def fminbound(func: Callable[[float], float], lo: float, hi: float, xatol: float = 1e-5,
              maxiter: int = 500) -> tuple[float, float]:
    """(x, f(x)) minimising ``func`` on [lo, hi] to ``xatol`` (at most ``maxiter`` evaluations)."""
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise ValueError(f"bounds ({lo!r}, {hi!r}): must be finite")
    if lo > hi:
        raise ValueError(f"bounds ({lo!r}, {hi!r}): the lower bound exceeds the upper bound")
    a, b = lo, hi
    fulc = a + _GOLDEN * (b - a)
    nfc = xf = fulc
    rat = e = 0.0
    fx = func(xf)
    num = 1
    ffulc = fnfc = fx
    xm = 0.5 * (a + b)
    tol1 = _SQRT_EPS * abs(xf) + xatol / 3.0
    tol2 = 2.0 * tol1
    while abs(xf - xm) > (tol2 - 0.5 * (b - a)):
        golden = True
        if abs(e) > tol1:  # try a parabolic fit
            golden = False
            r = (xf - nfc) * (fx - ffulc)
            q = (xf - fulc) * (fx - fnfc)
            p = (xf - fulc) * q - (xf - nfc) * r
            q = 2.0 * (q - r)
            if q > 0.0:
                p = -p
            q = abs(q)
            r = e
            e = rat
            if abs(p) < abs(0.5 * q * r) and p > q * (a - xf) and p < q * (b - xf):
                rat = (p + 0.0) / q
                x = xf + rat
                if (x - a) < tol2 or (b - x) < tol2:
                    rat = tol1 * (1.0 if xm - xf >= 0.0 else -1.0)
            else:
                golden = True
        if golden:
            e = (a - xf) if xf >= xm else (b - xf)
            rat = _GOLDEN * e
        x = xf + (1.0 if rat >= 0.0 else -1.0) * max(abs(rat), tol1)
        fu = func(x)
        num += 1
        if fu <= fx:
            if x >= xf:
                a = xf
            else:
                b = xf
            fulc, ffulc = nfc, fnfc
            nfc, fnfc = xf, fx
            xf, fx = x, fu
        else:
            if x < xf:
                a = x
            else:
                b = x
            if fu <= fnfc or nfc == xf:
                fulc, ffulc = nfc, fnfc
                nfc, fnfc = x, fu
            elif fu <= ffulc or fulc == xf or fulc == nfc:
                fulc, ffulc = x, fu
        xm = 0.5 * (a + b)
        tol1 = _SQRT_EPS * abs(xf) + xatol / 3.0
        tol2 = 2.0 * tol1
        if num >= maxiter:
            break
    return xf, fx
