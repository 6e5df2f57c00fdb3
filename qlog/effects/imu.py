"""IMU family: imu_offset, the accelerometer at r from the CG.

f_imu = f_cg + dw/dt x r + w x (w x r) (rigid-body kinematics); only the accelerometer sees it.
"""

from __future__ import annotations

import numpy as np

__all__ = ["lever_arm_accel_b", "lever_arm_basis_b"]


def lever_arm_basis_b(ang_accel_b_rad_s2: np.ndarray, rate_b_rad_s: np.ndarray) -> np.ndarray:
    """Regressors of r: column j is dw/dt x e_j + w x (w x e_j).

    Parameters
    ----------
    ang_accel_b_rad_s2, rate_b_rad_s : (N, 3)

    Returns
    -------
    (3, N, 3) m/s^2 per m
    """
    al = np.asarray(ang_accel_b_rad_s2, dtype=float)
    w = np.asarray(rate_b_rad_s, dtype=float)
    out = np.zeros((3,) + w.shape)
    for j in range(3):
        e = np.zeros(3)
        e[j] = 1.0
        out[j] = np.cross(al, e) + np.cross(w, np.cross(w, e))
    return out


def lever_arm_accel_b(ang_accel_b_rad_s2: np.ndarray, rate_b_rad_s: np.ndarray, position_b_m) -> np.ndarray:
    """dw/dt x r + w x (w x r), (N, 3) m/s^2 body."""
    r = np.asarray(position_b_m, dtype=float)
    w = np.asarray(rate_b_rad_s, dtype=float)
    return np.cross(ang_accel_b_rad_s2, r) + np.cross(w, np.cross(w, r))
