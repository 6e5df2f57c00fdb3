"""Drag family: linear_drag and quadratic_drag, body-frame accelerations from the body velocity.

a_drag_b = -d * v_b - c * |v_b| * v_b (componentwise, m/s^2 body), the world acceleration is
R a_drag_b; the accelerometer sees a_drag_b directly (it is a non-gravitational force).
"""

from __future__ import annotations

import numpy as np

__all__ = ["drag_accel_b", "linear_drag_basis_b", "quadratic_drag_basis_b"]


def drag_accel_b(v_b_m_s: np.ndarray, d_1_s=None, c_1_m=None) -> np.ndarray:
    """Drag acceleration, body frame.

    Parameters
    ----------
    v_b_m_s : (N, 3) velocity in the body frame, m/s
    d_1_s : (3,) linear coefficients 1/s, or None
    c_1_m : (3,) quadratic coefficients 1/m, or None

    Returns
    -------
    (N, 3) m/s^2, body FLU
    """
    v = np.asarray(v_b_m_s, dtype=float)
    out = np.zeros_like(v)
    if d_1_s is not None:
        out -= np.asarray(d_1_s, dtype=float) * v
    if c_1_m is not None:
        out -= np.asarray(c_1_m, dtype=float) * np.abs(v) * v
    return out


def linear_drag_basis_b(v_b_m_s: np.ndarray) -> np.ndarray:
    """Regressors of d: column j is the body acceleration per unit d_j, -e_j v_bj.

    Returns
    -------
    (3, N, 3) m/s^2 per (1/s)
    """
    v = np.asarray(v_b_m_s, dtype=float)
    out = np.zeros((3,) + v.shape)
    for j in range(3):
        out[j, :, j] = -v[:, j]
    return out


def quadratic_drag_basis_b(v_b_m_s: np.ndarray) -> np.ndarray:
    """Regressors of c: column j is -e_j |v_bj| v_bj.

    Returns
    -------
    (3, N, 3) m/s^2 per (1/m)
    """
    v = np.asarray(v_b_m_s, dtype=float)
    out = np.zeros((3,) + v.shape)
    for j in range(3):
        out[j, :, j] = -np.abs(v[:, j]) * v[:, j]
    return out
