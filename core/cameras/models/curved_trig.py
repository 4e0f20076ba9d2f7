"""sin and asin on a curvature-signed scale, with derivatives stable through zero curvature.

With a signed curvature s (s = b |b| for the eq. 15/17 "asin" models):

    sin_s(t)  = sin(k t) / k   (s = k^2 > 0),  t  (s = 0),  sinh(k t) / k   (s = -k^2 < 0)
    asin_s(y) = asin(k y) / k  (s > 0),        y  (s = 0),  asinh(k y) / k  (s < 0)

asin_s is the inverse of sin_s. Both are analytic in s; near s y^2 = 0 the closed forms of d/ds
cancel catastrophically, so power series are used there (|s y^2| < SERIES_LIMIT).
"""

from __future__ import annotations

import math

import numpy as np

SERIES_LIMIT = 1e-3
_N_TERMS = 8
# asin(x)/x = sum c_n x^(2n),  c_n = (2n)! / (4^n (n!)^2 (2n+1))
_ASIN_C = np.array([math.factorial(2 * n) / (4 ** n * math.factorial(n) ** 2 * (2 * n + 1))
                    for n in range(_N_TERMS)])
# sin(x)/x = sum (-1)^n x^(2n) / (2n+1)!,  cos(x) = sum (-1)^n x^(2n) / (2n)!
_SIN_C = np.array([(-1) ** n / math.factorial(2 * n + 1) for n in range(_N_TERMS)])
_COS_C = np.array([(-1) ** n / math.factorial(2 * n) for n in range(_N_TERMS)])


def _poly(coef: np.ndarray, x: np.ndarray) -> np.ndarray:
    out = np.zeros_like(x)
    for c in coef[::-1]:
        out = out * x + c
    return out


def asin_s(s, y):
    """asin_s(y) with derivatives: (G, dG/dy, dG/ds), arrays broadcast from s and y.

    Requires s y^2 < 1 (callers clamp); dG/dy = 1 / sqrt(1 - s y^2).
    """
    s, y = np.broadcast_arrays(np.asarray(s, float), np.asarray(y, float))
    x2 = s * y * y
    g_y = 1.0 / np.sqrt(np.maximum(1.0 - x2, 1e-300))
    series = np.abs(x2) < SERIES_LIMIT
    n = np.arange(_N_TERMS)
    g_ser = y * _poly(_ASIN_C, x2)
    gs_ser = y ** 3 * _poly((n * _ASIN_C)[1:], x2)
    k = np.sqrt(np.abs(np.where(series, 1.0, s)))
    ky = k * y
    ang = np.where(s > 0, np.arcsin(np.clip(ky, -1.0, 1.0)), np.arcsinh(ky))
    g_cl = ang / k
    gs_cl = np.sign(s) * (ky * g_y - ang) / (2.0 * k ** 3)
    return (np.where(series, g_ser, g_cl), g_y, np.where(series, gs_ser, gs_cl))


def sin_s(s, t):
    """sin_s(t) with derivatives: (S, dS/dt, dS/ds), arrays broadcast from s and t."""
    s, t = np.broadcast_arrays(np.asarray(s, float), np.asarray(t, float))
    x2 = s * t * t
    series = np.abs(x2) < SERIES_LIMIT
    n = np.arange(_N_TERMS)
    s_ser = t * _poly(_SIN_C, x2)
    st_ser = _poly(_COS_C, x2)
    ss_ser = t ** 3 * _poly((n * _SIN_C)[1:], x2)
    k = np.sqrt(np.abs(np.where(series, 1.0, s)))
    kt = k * t
    pos = s > 0
    sn = np.where(pos, np.sin(kt), np.sinh(kt))
    cs = np.where(pos, np.cos(kt), np.cosh(kt))
    ss_cl = np.sign(s) * (kt * cs - sn) / (2.0 * k ** 3)
    return (np.where(series, s_ser, sn / k), np.where(series, st_ser, cs),
            np.where(series, ss_ser, ss_cl))
