"""Sufficient statistics of linear-in-parameters regression, accumulated in chunks.

For a model ``y = w^T phi(x)`` every fit needs only ``Phi^T Phi``, ``Phi^T y``,
``y^T y`` and ``n`` (thesis 2.5.3, (2.99)): their sizes do not depend on the
number of samples, they are sums over samples, so a fit streams over any
number of flights and the statistics of separate flights add.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from qlog.models._base import single_threaded_blas

CHUNK_ROWS = 50_000
"""Rows per chunk: large enough for BLAS efficiency, small enough for ~40 MB of features."""


@dataclass(frozen=True, eq=False)
class SufficientStats:
    """``Phi^T Phi``, ``Phi^T y``, ``y^T y`` and ``n`` of one feature map.

    Attributes
    ----------
    phi_t_phi : ndarray, shape (p, p)
        Sum over samples of ``phi phi^T``.
    phi_t_y : ndarray, shape (p,) or (p, k)
        Sum of ``phi y^T``; 1-D for a single-output target given as (N,).
    y_t_y : ndarray, shape () or (k,)
        Per-output sum of ``y^2``.
    n : int
        Number of samples.

    Statistics are only meaningful for one feature map: add and fit only
    statistics made by the same fitted model's :meth:`stats` (same frequencies).
    """

    phi_t_phi: np.ndarray
    phi_t_y: np.ndarray
    y_t_y: np.ndarray
    n: int

    def __post_init__(self) -> None:
        g = np.asarray(self.phi_t_phi, dtype=np.float64)
        b = np.asarray(self.phi_t_y, dtype=np.float64)
        c = np.asarray(self.y_t_y, dtype=np.float64)
        p = g.shape[0]
        if g.shape != (p, p) or b.shape[:1] != (p,) or b.ndim not in (1, 2) or c.shape != b.shape[1:]:
            raise ValueError(f"inconsistent statistics shapes: phi_t_phi {g.shape}, phi_t_y {b.shape}, "
                             f"y_t_y {c.shape}")
        for name, v in (("phi_t_phi", g), ("phi_t_y", b), ("y_t_y", c)):
            object.__setattr__(self, name, v)
        object.__setattr__(self, "n", int(self.n))

    @classmethod
    def zeros(cls, n_basis: int, n_outputs: int | None = None) -> SufficientStats:
        """Empty statistics: ``n_outputs=None`` for a 1-D target."""
        k = () if n_outputs is None else (n_outputs,)
        return cls(np.zeros((n_basis, n_basis)), np.zeros((n_basis,) + k), np.zeros(k), 0)

    @classmethod
    def from_features(cls, phi: np.ndarray, y: np.ndarray) -> SufficientStats:
        """Statistics of one block: features ``phi`` (N, p), targets ``y`` (N,) or (N, k)."""
        phi = np.asarray(phi, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        if phi.ndim != 2 or y.shape[:1] != phi.shape[:1] or y.ndim not in (1, 2):
            raise ValueError(f"phi (N, p) and y (N,) or (N, k) must share N; got {phi.shape} and {y.shape}")
        return cls(phi.T @ phi, phi.T @ y, np.einsum("i...,i...->...", y, y), phi.shape[0])

    @classmethod
    def from_transposed(cls, phi_t: np.ndarray, y: np.ndarray) -> SufficientStats:
        """As :meth:`from_features` from ``phi_t`` = Phi^T (p, N) C-contiguous (the fast layout)."""
        return cls(phi_t @ phi_t.T, phi_t @ y, np.einsum("i...,i...->...", y, y), phi_t.shape[1])

    @property
    def n_basis(self) -> int:
        """Number of basis functions p."""
        return self.phi_t_phi.shape[0]

    def __add__(self, other: Any) -> SufficientStats:
        if isinstance(other, int) and other == 0:
            return self
        if not isinstance(other, SufficientStats):
            return NotImplemented
        if other.phi_t_y.shape != self.phi_t_y.shape:
            raise ValueError(f"cannot add statistics of shapes {self.phi_t_y.shape} and "
                             f"{other.phi_t_y.shape}")
        return SufficientStats(self.phi_t_phi + other.phi_t_phi, self.phi_t_y + other.phi_t_y,
                               self.y_t_y + other.y_t_y, self.n + other.n)

    __radd__ = __add__


def accumulate_stats(transform: Callable[[np.ndarray], np.ndarray], X: np.ndarray, y: np.ndarray,
                     chunk_rows: int = CHUNK_ROWS) -> SufficientStats:
    """Statistics of ``transform(X)`` and ``y``, chunk by chunk.

    Parameters
    ----------
    transform : callable
        Feature map, (n, d) -> (n, p); e.g. a fitted model's ``transform``.
    X : ndarray, shape (N, d)
    y : ndarray, shape (N,) or (N, k)
    chunk_rows : int
        Rows per chunk; memory is O(chunk_rows * p).
    """
    if chunk_rows < 1:
        raise ValueError(f"chunk_rows must be >= 1, got {chunk_rows}")
    X = np.asarray(X, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    if X.shape[0] != y.shape[0]:
        raise ValueError(f"X and y have different lengths: {X.shape[0]} and {y.shape[0]}")
    total: SufficientStats | None = None
    with single_threaded_blas(X.shape[0] > chunk_rows):
        for s in range(0, X.shape[0], chunk_rows):
            part = SufficientStats.from_features(transform(X[s:s + chunk_rows]), y[s:s + chunk_rows])
            total = part if total is None else total + part
    if total is None:
        raise ValueError("X is empty")
    return total
