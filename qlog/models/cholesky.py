"""Modifications of a lower Cholesky factor: rank-one updates/downdates and block modifications.

Rank-one: with ``L p = phi`` (one triangular solve),
``A +- phi phi^T = L (I +- p p^T) L^T`` and ``I +- p p^T = M M^T`` in closed form,
``t_0 = 1``, ``t_j = t_(j-1) +- p_j^2``, ``M_jj = sqrt(t_j / t_(j-1))``,
``M_ij = +- p_i p_j / sqrt(t_j t_(j-1))`` (i > j) (Gill, Golub, Murray & Saunders 1974),
so ``L' = L M`` is O(p^2) vectorised work and one GEMM, not a Python loop
over Givens rotations. :meth:`IncrementalLeastSquares.update_features_many`
applies a block of B samples (and the downdate of those leaving the window) as
one rank-B modification ``L chol(I + P P^T - Q Q^T)``; at block boundaries the
state equals the sample-by-sample replay.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg.blas import dtrsv
from scipy.linalg.lapack import dtrtri

_STRICT_LOWER: dict[int, np.ndarray] = {}


def _strict_lower(n: int) -> np.ndarray:
    mask = _STRICT_LOWER.get(n)
    if mask is None:
        mask = _STRICT_LOWER[n] = np.tril(np.ones((n, n)), -1)
    return mask


def rank_one(L: np.ndarray, x: np.ndarray, sign: float) -> np.ndarray:
    """``chol(L L^T + sign x x^T)``.

    Parameters
    ----------
    L : ndarray, shape (p, p)
        Lower Cholesky factor, C-contiguous.
    x : ndarray, shape (p,)
    sign : float
        +1 for an update, -1 for a downdate.

    Raises
    ------
    ValueError
        A downdate would make the matrix indefinite.
    """
    # C-ordered L is the Fortran-ordered upper L^T: BLAS trsv without a copy or scipy's checks
    p = dtrsv(L.T, x, lower=0, trans=1)
    pp = p * p if sign > 0 else -(p * p)
    t = np.cumsum(pp)
    t += 1.0
    if t[-1] <= 0.0:
        raise ValueError("downdate would make A indefinite: the sample is not in the window")
    t_prev = t - pp
    M = np.multiply.outer(p, (sign * p) / np.sqrt(t * t_prev))
    M *= _strict_lower(M.shape[0])
    M.flat[:: M.shape[0] + 1] = np.sqrt(t / t_prev)
    return L @ M


def block_modify(L: np.ndarray, add: np.ndarray, remove: np.ndarray | None = None) -> np.ndarray:
    """``chol(L L^T + add^T add - remove^T remove)`` for rows ``add`` (B, p), ``remove`` (r, p).

    ``A' = L (I + P_a P_a^T - P_r P_r^T) L^T`` with ``P = L^-1 rows^T``: one triangular
    inverse, two GEMMs, a p x p Cholesky and a triangular product; a few BLAS calls
    per block keeps the threading overhead of small matrices out of long replays.
    """
    rows = add if remove is None else np.vstack([add, remove])
    Linv, info = dtrtri(L, lower=1)
    if info != 0:
        raise ValueError("the Cholesky factor is singular")
    P = Linv @ rows.T
    Ps = P.copy()
    Ps[:, add.shape[0]:] *= -1.0
    C = Ps @ P.T
    C.flat[:: C.shape[0] + 1] += 1.0
    try:
        M = np.linalg.cholesky(C)
    except np.linalg.LinAlgError as e:
        raise ValueError("downdate would make A indefinite: the samples are not in the window") from e
    return L @ M
