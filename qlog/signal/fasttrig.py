"""Polynomial sine/cosine/tangent approximations used by Betaflight's filters (thesis Table A.1).

The polynomial and the range reduction are those of Betaflight ``src/main/common/maths.c``
(``sin_approx`` / ``cos_approx``, the ``FAST_MATH`` branch, i.e. not ``VERY_FAST_MATH``):
wrap to [-pi, pi] by repeated subtraction of 2 pi, fold to [-pi/2, pi/2], then an odd degree-9
polynomial. Betaflight has no ``tan_approx``; the thesis's "poly. approx. trig" also needs tan
for the PX4 form (A.2), so ``tan_approx(x) = sin_approx(x) / cos_approx(x)``.

Two flavours of each function:

- ``sin_approx`` / ``cos_approx`` / ``tan_approx``: vectorised numpy; the arithmetic runs in the
  dtype of the input (float32 in, float32 arithmetic as in the C; anything else as float64).
- ``sin_approx_core(x, c)`` (and ``cos_``, ``tan_``): numba scalar versions whose arithmetic
  stays in the dtype of the constant table ``c`` (``_CONSTS32`` / ``_CONSTS64``), for kernels
  generic in float width; ``sin_approx_f64`` / ``sin_approx_f32`` etc. are jitted wrappers.

The coefficients are module constants so the C emitter prints the same numbers.
"""

from __future__ import annotations

import numpy as np

from qlog._numba_cache import njit

__all__ = [
    "PI_F32",
    "SIN_APPROX_COEFFS",
    "SIN_APPROX_INPUT_LIMIT",
    "SIN_APPROX_MAX_ABS_ERROR",
    "SIN_APPROX_MAX_ABS_ERROR_F32",
    "TAN_APPROX_MAX_REL_ERROR",
    "cos_approx",
    "cos_approx_core",
    "cos_approx_f32",
    "cos_approx_f64",
    "sin_approx",
    "sin_approx_core",
    "sin_approx_f32",
    "sin_approx_f64",
    "tan_approx",
    "tan_approx_core",
    "tan_approx_f32",
    "tan_approx_f64",
]

SIN_APPROX_COEFFS: tuple[float, ...] = (
    -1.666665710e-1,
    8.333017292e-3,
    -1.980661520e-4,
    2.600054768e-6,
)
"""Coefficients of x^3, x^5, x^7, x^9: sin(x) ~ x + x^3 (c3 + x^2 (c5 + x^2 (c7 + x^2 c9)))."""

SIN_APPROX_MAX_ABS_ERROR: float = 5e-9
"""Bound on |sin_approx(x) - sin(x)| and |cos_approx(x) - cos(x)| in float64 arithmetic for
|x| <= 30 rad (the polynomial's own error; measured 4.7e-9)."""

SIN_APPROX_MAX_ABS_ERROR_F32: float = 3e-7
"""The same bound in float32 arithmetic for |x| <= pi (the notch range w0 in (0, pi); measured
1.8e-7, float32 rounding). Up to |x| = 30 the argument reduction in float32 raises it to 3e-6."""

TAN_APPROX_MAX_REL_ERROR: float = 2e-8
"""Bound on |tan_approx(x) / tan(x) - 1| in float64 for 0 < |x| <= 1.3 rad (float32: 1e-6)."""

SIN_APPROX_INPUT_LIMIT: int = 32
"""``sin_approx`` (and so ``cos_approx`` for x > 32 - pi/2) returns 0 when int(x) (truncated towards zero) is outside [-32, 32] (firmware guard)."""

PI_F32 = np.float32(np.pi)
_C3, _C5, _C7, _C9 = SIN_APPROX_COEFFS
_C3_32, _C5_32, _C7_32, _C9_32 = (np.float32(c) for c in SIN_APPROX_COEFFS)
_TWO_PI_32 = np.float32(2.0) * PI_F32
_HALF_PI_32 = np.float32(0.5) * PI_F32
_TWO_PI = 2.0 * np.pi
_HALF_PI = 0.5 * np.pi


def _work_dtype(x: np.ndarray) -> np.dtype:
    return np.dtype(np.float32) if x.dtype == np.float32 else np.dtype(np.float64)


def sin_approx(x: np.ndarray | float) -> np.ndarray:
    """Betaflight's polynomial sine, vectorised.

    Parameters
    ----------
    x : array_like
        Angle in rad; float32 input is computed in float32 (as the firmware does).

    Returns
    -------
    ndarray
        Same shape as ``x``; 0 where int(x) is outside [-32, 32].
    """
    xa = np.asarray(x)
    dt = _work_dtype(xa)
    v = xa.astype(dt, copy=True)
    # float32 constants for float32 input, so that the arithmetic stays in the input's precision
    pi: float | np.float32
    two_pi: float | np.float32
    half_pi: float | np.float32
    c3: float | np.float32
    c5: float | np.float32
    c7: float | np.float32
    c9: float | np.float32
    if dt == np.float32:
        pi, two_pi, half_pi = PI_F32, _TWO_PI_32, _HALF_PI_32
        c3, c5, c7, c9 = _C3_32, _C5_32, _C7_32, _C9_32
    else:
        pi, two_pi, half_pi = np.pi, _TWO_PI, _HALF_PI
        c3, c5, c7, c9 = _C3, _C5, _C7, _C9
    with np.errstate(invalid="ignore"):
        bad = ~(np.abs(np.trunc(v)) <= SIN_APPROX_INPUT_LIMIT)
    v = np.where(bad, dt.type(0), v)
    # repeated subtraction (not fmod) so float32 rounding matches the C loop exactly
    for _ in range(6):
        v = np.where(v > pi, v - two_pi, v)
        v = np.where(v < -pi, v + two_pi, v)
    v = np.where(v > half_pi, half_pi - (v - half_pi), v)
    v = np.where(v < -half_pi, -half_pi - (half_pi + v), v)
    x2 = v * v
    out = v + v * x2 * (c3 + x2 * (c5 + x2 * (c7 + x2 * c9)))
    out = np.where(bad, dt.type(0), out)
    return out if out.ndim else out[()]


def cos_approx(x: np.ndarray | float) -> np.ndarray:
    """Betaflight's polynomial cosine: ``sin_approx(x + pi/2)``; see :func:`sin_approx`."""
    xa = np.asarray(x)
    half = _HALF_PI_32 if xa.dtype == np.float32 else _HALF_PI
    return sin_approx(xa + half)


def tan_approx(x: np.ndarray | float) -> np.ndarray:
    """Polynomial tangent ``sin_approx(x) / cos_approx(x)`` (x in rad, |x| < pi/2 intended)."""
    xa = np.asarray(x)
    return sin_approx(xa) / cos_approx(xa)


_CONSTS64 = np.array([np.pi, _TWO_PI, _HALF_PI, _C3, _C5, _C7, _C9, SIN_APPROX_INPUT_LIMIT + 1.0])
_CONSTS32 = _CONSTS64.astype(np.float32)
_CONSTS32[:3] = (PI_F32, _TWO_PI_32, _HALF_PI_32)


@njit(cache=True)
def sin_approx_core(x, c):
    """Scalar ``sin_approx`` whose arithmetic stays in the dtype of ``c``.

    ``c`` is ``_CONSTS32`` or ``_CONSTS64`` ([pi, 2 pi, pi/2, c3, c5, c7, c9, 33]) and ``x`` a
    scalar of the same dtype; kernels generic in the float width call this directly.
    """
    # int(x) outside [-32, 32] <=> |x| >= 33; written so NaN also returns 0
    if not abs(x) < c[7]:
        return c[7] - c[7]
    while x > c[0]:
        x = x - c[1]
    while x < -c[0]:
        x = x + c[1]
    if x > c[2]:
        x = c[2] - (x - c[2])
    elif x < -c[2]:
        x = -c[2] - (c[2] + x)
    x2 = x * x
    return x + x * x2 * (c[3] + x2 * (c[4] + x2 * (c[5] + x2 * c[6])))


@njit(cache=True)
def cos_approx_core(x, c):
    """Scalar ``cos_approx`` in the dtype of ``c`` (see :func:`sin_approx_core`)."""
    return sin_approx_core(x + c[2], c)


@njit(cache=True)
def tan_approx_core(x, c):
    """Scalar ``tan_approx`` in the dtype of ``c`` (see :func:`sin_approx_core`)."""
    return sin_approx_core(x, c) / cos_approx_core(x, c)


@njit(cache=True)
def sin_approx_f64(x: float) -> float:
    """Scalar float64 :func:`sin_approx`."""
    return sin_approx_core(np.float64(x), _CONSTS64)


@njit(cache=True)
def cos_approx_f64(x: float) -> float:
    """Scalar float64 :func:`cos_approx`."""
    return cos_approx_core(np.float64(x), _CONSTS64)


@njit(cache=True)
def tan_approx_f64(x: float) -> float:
    """Scalar float64 :func:`tan_approx`."""
    return tan_approx_core(np.float64(x), _CONSTS64)


@njit(cache=True)
def sin_approx_f32(x: float) -> np.float32:
    """Scalar :func:`sin_approx` with every operation in float32 (as the C)."""
    return sin_approx_core(np.float32(x), _CONSTS32)


@njit(cache=True)
def cos_approx_f32(x: float) -> np.float32:
    """Scalar float32 :func:`cos_approx`."""
    return cos_approx_core(np.float32(x), _CONSTS32)


@njit(cache=True)
def tan_approx_f32(x: float) -> np.float32:
    """Scalar float32 :func:`tan_approx`."""
    return tan_approx_core(np.float32(x), _CONSTS32)
