"""Incremental replay of the onboard learner (ISSGPR), thesis 2.5.3, 6.4 and 7.2.1.

The learner keeps the lower Cholesky factor ``L`` of ``A = sigma_n^2 I + sum phi phi^T``
and ``b = sum phi y`` (2.99). A sample is a rank-one update of ``L``; forgetting
over a sliding window of ``window`` samples is an update followed by the
rank-one *downdate* of the oldest sample (7.2.1). The weights are
``A^-1 b`` by two triangular solves, O(p^2) per output.
The Cholesky modifications are in :mod:`qlog.models.cholesky`.
"""

from __future__ import annotations

import math
from typing import Self

import numpy as np
from scipy.linalg import cho_solve, solve_triangular

from qlog.models import spectral
from qlog.models._base import check_X, single_threaded_blas
from qlog.models.cholesky import block_modify, rank_one

BLOCK_ROWS = 1024
"""Samples per block in :meth:`IncrementalLeastSquares.update_features_many`."""


class IncrementalLeastSquares:
    """Recursive Bayesian least squares on a fixed basis, by Cholesky updates.

    Parameters
    ----------
    L : ndarray, shape (p, p)
        Initial lower Cholesky factor of ``A`` (``sigma_n I`` for the prior alone).
    phi_t_y : ndarray, shape (p,) or (p, k)
        Initial ``b = Phi^T y``; 1-D for a single output.
    window : int, optional
        Keep only the last ``window`` updated samples (the initial ``L``, ``b`` are a
        prior that is never forgotten).

    Attributes
    ----------
    L_ : ndarray, shape (p, p)
    phi_t_y_ : ndarray, shape (p,) or (p, k)
    n_updates_ : int
        Samples added so far (including those forgotten since).
    """

    def __init__(self, L: np.ndarray, phi_t_y: np.ndarray, window: int | None = None) -> None:
        L = np.array(L, dtype=np.float64)
        b = np.array(phi_t_y, dtype=np.float64)
        p = L.shape[0]
        if L.shape != (p, p) or b.shape[:1] != (p,) or b.ndim not in (1, 2):
            raise ValueError(f"L must be (p, p) and phi_t_y (p,) or (p, k); got {L.shape} and {b.shape}")
        if window is not None and window < 1:
            raise ValueError(f"window must be >= 1 or None, got {window}")
        self.window = window
        self.L_ = L
        self.n_updates_ = 0
        self._single = b.ndim == 1
        self._b = b.reshape(p, -1)
        self._coef: np.ndarray | None = None
        if window is not None:
            self._buf_phi = np.empty((window, p))
            self._buf_y = np.empty((window, self._b.shape[1]))
            self._head = 0
            self._count = 0

    @classmethod
    def prior(cls, n_basis: int, sigma_n: float, n_outputs: int | None = None,
              window: int | None = None) -> IncrementalLeastSquares:
        """Start from the prior alone: ``A = sigma_n^2 I`` (thesis 6.4's Tikhonov factor), ``b = 0``."""
        k = () if n_outputs is None else (n_outputs,)
        return cls(sigma_n * np.eye(n_basis), np.zeros((n_basis,) + k), window)

    @property
    def n_window_(self) -> int:
        """Samples currently in the window (all updates when there is no window)."""
        return self.n_updates_ if self.window is None else self._count

    def _y2(self, y: np.ndarray, n: int) -> np.ndarray:
        y = np.asarray(y, dtype=np.float64).reshape(n, -1)
        if y.shape[1] != self._b.shape[1]:
            raise ValueError(f"y has {y.shape[1]} outputs; the learner has {self._b.shape[1]}")
        return y

    @property
    def phi_t_y_(self) -> np.ndarray:
        """``b = Phi^T y`` of the prior plus the samples in the window: (p,) or (p, k)."""
        return self._b[:, 0].copy() if self._single else self._b.copy()

    def _sync(self) -> None:
        self._coef = None

    def update_features(self, phi: np.ndarray, y) -> Self:
        """Add one sample: basis values ``phi`` (p,), target ``y`` (k,) or scalar. Returns ``self``."""
        phi = np.asarray(phi, dtype=np.float64)
        yy = self._y2(y, 1)[0]
        self.L_ = rank_one(self.L_, phi, 1.0)
        self._b += np.outer(phi, yy)
        self.n_updates_ += 1
        if self.window is not None:
            if self._count == self.window:
                self._remove_one(self._buf_phi[self._head].copy(), self._buf_y[self._head].copy())
            else:
                self._count += 1
            self._buf_phi[self._head], self._buf_y[self._head] = phi, yy
            self._head = (self._head + 1) % self.window
        self._sync()
        return self

    def _remove_one(self, phi: np.ndarray, y: np.ndarray) -> None:
        self.L_ = rank_one(self.L_, phi, -1.0)
        self._b -= np.outer(phi, y)

    def downdate_features(self, phi: np.ndarray, y) -> Self:
        """Remove a sample added earlier (outside the window bookkeeping). Returns ``self``."""
        self._remove_one(np.asarray(phi, dtype=np.float64), self._y2(y, 1)[0])
        self._sync()
        return self

    def update_features_many(self, Phi: np.ndarray, Y: np.ndarray, block_rows: int = BLOCK_ROWS) -> Self:
        """Add samples in order, rows ``Phi`` (N, p) and ``Y`` (N,) or (N, k), in blocks.

        Equivalent to ``update_features`` per row (with the same window); about
        100x faster for long replays.
        """
        Phi = np.asarray(Phi, dtype=np.float64)
        Y = self._y2(Y, Phi.shape[0])
        B = block_rows if self.window is None else min(block_rows, self.window)
        with single_threaded_blas(Phi.shape[0] > B):
            for s in range(0, Phi.shape[0], B):
                P, Yb = Phi[s:s + B], Y[s:s + B]
                old = self._push_block(P, Yb, self.window) if self.window is not None else None
                self.L_ = block_modify(self.L_, P, None if old is None else old[0])
                self._b += P.T @ Yb
                if old is not None:
                    self._b -= old[0].T @ old[1]
                self.n_updates_ += P.shape[0]
        self._sync()
        return self

    def _push_block(self, P: np.ndarray, Yb: np.ndarray, W: int) -> tuple[np.ndarray, np.ndarray] | None:
        """Store a block in the ring buffer of ``W`` rows; return the rows it pushes out of the window."""
        nb = P.shape[0]
        drop = max(0, self._count + nb - W)
        out = None
        if drop:
            old = (self._head - self._count + np.arange(drop)) % W
            out = (self._buf_phi[old], self._buf_y[old])
        pos = (self._head + np.arange(nb)) % W
        self._buf_phi[pos], self._buf_y[pos] = P, Yb
        self._head = (self._head + nb) % W
        self._count = min(W, self._count + nb)
        return out

    @property
    def coef_(self) -> np.ndarray:
        """Weights ``A^-1 b`` by two triangular solves: (k, p), or (p,) for one output."""
        coef = self._coef
        if coef is None:
            a = cho_solve((self.L_, True), self._b, check_finite=False).T
            coef = self._coef = a[0] if self._single else a
        return coef


class IncrementalSSGPR(IncrementalLeastSquares):
    """ISSGPR (thesis 2.5.3, 6.4): SSGPR features with an incrementally updated posterior.

    Parameters
    ----------
    omega : ndarray, shape (m, d)
        Frequencies in rad per input unit (exported with the model, never regenerated).
    sigma_f, sigma_n : float
        Signal and noise standard deviations.
    x_mean : ndarray, shape (d,), optional
        Phase centre (zeros by default).
    n_outputs : int, optional
        ``None`` for a scalar target.
    window : int, optional
        Sliding window length in samples (7.2.1).
    L, phi_t_y : ndarray, optional
        Prior state, e.g. a batch fit's ``L_`` and ``phi_t_y_``; default the prior alone.
    length_scales : ndarray, shape (d,), optional
        Recorded for export only (the features use ``omega``).
    """

    def __init__(self, omega: np.ndarray, sigma_f: float, sigma_n: float, x_mean: np.ndarray | None = None,
                 n_outputs: int | None = None, window: int | None = None, L: np.ndarray | None = None,
                 phi_t_y: np.ndarray | None = None, length_scales: np.ndarray | None = None) -> None:
        self.omega = np.asarray(omega, dtype=np.float64)
        if self.omega.ndim != 2:
            raise ValueError(f"omega must be (m, d), got {self.omega.shape}")
        m, d = self.omega.shape
        self.sigma_f, self.sigma_n = float(sigma_f), float(sigma_n)
        self.x_mean = np.zeros(d) if x_mean is None else np.asarray(x_mean, dtype=np.float64)
        self.length_scales = None if length_scales is None else np.asarray(length_scales, dtype=np.float64)
        k = () if n_outputs is None else (n_outputs,)
        super().__init__(self.sigma_n * np.eye(2 * m) if L is None else L,
                         np.zeros((2 * m,) + k) if phi_t_y is None else phi_t_y, window)

    @classmethod
    def from_model(cls, model, window: int | None = None) -> IncrementalSSGPR:
        """Continue from a fitted :class:`~qlog.models.SparseSpectrumGP` (its posterior is the prior)."""
        from qlog.models._base import check_is_fitted
        check_is_fitted(model, "coef_", "IncrementalSSGPR.from_model")
        k = None if model.phi_t_y_.ndim == 1 else model.phi_t_y_.shape[1]
        return cls(model.omega_, model.sigma_f_, model.sigma_n_, model.x_mean_, k, window, model.L_,
                   model.phi_t_y_, model.length_scales_)

    def transform(self, X: np.ndarray) -> np.ndarray:
        """Basis functions (N, d) -> (N, 2m), as :meth:`SparseSpectrumGP.transform`."""
        X = check_X(X, self.omega.shape[1])
        scale = self.sigma_f / math.sqrt(self.omega.shape[0])
        return (scale * spectral.cos_sin_t(self.omega, X, self.x_mean)).T

    def _phi(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64)
        if x.shape != self.x_mean.shape:
            raise ValueError(f"x must have shape {self.x_mean.shape}, got {x.shape}")
        u = self.omega @ (x - self.x_mean)
        return (self.sigma_f / math.sqrt(u.size)) * np.concatenate([np.cos(u), np.sin(u)])

    def update(self, x: np.ndarray, y) -> IncrementalSSGPR:
        """Add one sample ``x`` (d,), ``y`` (k,) or scalar (then forget the oldest if windowed)."""
        return self.update_features(self._phi(x), y)

    def downdate(self, x: np.ndarray, y) -> IncrementalSSGPR:
        """Remove one earlier sample ``x`` (d,), ``y``."""
        return self.downdate_features(self._phi(x), y)

    def update_many(self, X: np.ndarray, Y: np.ndarray, block_rows: int = BLOCK_ROWS) -> IncrementalSSGPR:
        """Add samples ``X`` (N, d), ``Y`` (N,) or (N, k) in order, in blocks."""
        X = check_X(X, self.omega.shape[1])
        Y = np.asarray(Y)
        for s in range(0, X.shape[0], 50_000):
            self.update_features_many(self.transform(X[s:s + 50_000]), Y[s:s + 50_000], block_rows)
        return self

    def predict(self, X: np.ndarray, return_std: bool = False, include_noise: bool = True):
        """Predictive mean (N,) or (N, k) and optionally std, as :meth:`SparseSpectrumGP.predict`."""
        Phi = self.transform(X)
        mean = Phi @ self.coef_.T
        if not return_std:
            return mean
        v = solve_triangular(self.L_, Phi.T, lower=True)
        std = self.sigma_n * np.sqrt(np.einsum("ij,ij->j", v, v) + (1.0 if include_noise else 0.0))
        return mean, (std if mean.ndim == 1 else np.repeat(std[:, None], mean.shape[1], axis=1))

    def to_model(self):
        """A fitted :class:`~qlog.models.SparseSpectrumGP` holding the current state (for export)."""
        from qlog.models.ssgpr import SparseSpectrumGP
        m, d = self.omega.shape
        gp = SparseSpectrumGP(n_features=m, optimize=False)
        if self.length_scales is not None:
            gp.length_scales_ = self.length_scales.copy()
        else:  # omega = W / l with W ~ N(0, I): 1 / rms(omega) estimates l
            rms = np.sqrt(np.mean(self.omega ** 2, axis=0))
            gp.length_scales_ = 1.0 / np.where(rms > 0, rms, 1.0)
        gp.omega_, gp.sigma_f_, gp.sigma_n_ = self.omega.copy(), self.sigma_f, self.sigma_n
        gp.x_mean_, gp.x_scale_ = self.x_mean.copy(), np.ones(d)
        gp.L_, gp.phi_t_y_, gp.coef_ = self.L_.copy(), self.phi_t_y_.copy(), np.array(self.coef_)
        gp.n_samples_, gp.n_features_in_ = self.n_updates_, d
        gp.log_marginal_likelihood_ = float("nan")
        return gp
