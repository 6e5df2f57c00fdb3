"""Bias family: force_bias (constant world acceleration) and torque_bias (constant body torque).

The accelerometer sees a world force bias rotated into the body, R^T accel; a torque bias
adds to the rotor torques before the inertia is inverted.
"""

from __future__ import annotations

import numpy as np

from qlog import rotations as rot

__all__ = ["force_bias_basis_b"]


def force_bias_basis_b(q_wb: np.ndarray) -> np.ndarray:
    """Regressors of a world force bias seen in the body: column j is R^T e_j.

    Parameters
    ----------
    q_wb : (N, 4) attitude

    Returns
    -------
    (3, N, 3) m/s^2 body per m/s^2 world
    """
    q = np.asarray(q_wb, dtype=float)
    return np.stack([rot.rotate_inverse(q, np.broadcast_to(np.eye(3)[j], (len(q), 3))) for j in range(3)])
