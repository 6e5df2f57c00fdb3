"""Inertia family: inertia_error, the true inertia a per-axis rescaling of the nominal one."""

from __future__ import annotations

import numpy as np

__all__ = ["gyroscopic_basis_b", "scaled_inertia"]


def scaled_inertia(inertia_kg_m2: np.ndarray, scale) -> np.ndarray:
    """S^(1/2) I S^(1/2), S = diag(scale): elementwise for a diagonal I, symmetric always (as the simulator).

    Returns
    -------
    (3, 3) kg m^2
    """
    s = np.sqrt(np.broadcast_to(np.asarray(scale, dtype=float), (3,)))
    return s[:, None] * np.asarray(inertia_kg_m2, dtype=float) * s[None, :]


def gyroscopic_basis_b(rate_b_rad_s: np.ndarray) -> np.ndarray:
    """G[a, b] = w x (e_a w_b), so that w x I w = sum_ab I_ab G[a, b] for any inertia I.

    Parameters
    ----------
    rate_b_rad_s : (N, 3)

    Returns
    -------
    (3, 3, N, 3) rad^2/s^2
    """
    w = np.asarray(rate_b_rad_s, dtype=float)
    out = np.zeros((3, 3) + w.shape)
    for a in range(3):
        e = np.zeros(3)
        e[a] = 1.0
        ex = np.cross(w, e)  # w x e_a
        for b in range(3):
            out[a, b] = ex * w[:, b:b + 1]
    return out
