"""Sparse Spectrum Gaussian Process regression (SSGPR), thesis (2.98), (4.65)-(4.67).

Decisions (documented for the exported model and the onboard learner):

- Frequencies: ``W ~ N(0, I)`` (m, d) is drawn once from ``random_state`` and kept
  fixed; the optimiser moves only the log length scales, ``log sigma_f`` and
  ``log sigma_n`` (d + 2 numbers), and ``omega_ = W / length_scales_``. Optimising
  the m d frequencies too (the original SSGPR) overfits with few samples and makes
  restarts incomparable; the thesis fixes them as well.
- Outputs: the k outputs share the frequencies and hyperparameters (thesis 4.3.4
  learns the three acceleration components with one ``W`` (2N x 3)); their log
  likelihoods add, so a single Cholesky factor serves all outputs, as onboard.
- Inputs are centred by ``x_mean_`` inside the phase (fewer float32 phase digits
  onboard) and scaled by ``x_scale_`` only to condition the optimiser; length
  scales are reported in the inputs' own units (m/s for velocity, as in Table 6.3).
- Hyperparameters are optimised on a seeded random subset of at most
  ``n_optimize_samples`` rows; the weights then use every row.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import cho_solve, solve_triangular
from scipy.optimize import minimize

from qlog.models import spectral
from qlog.models._base import Model, check_is_fitted, check_X, check_Xy, cholesky_lower, single_threaded_blas
from qlog.models.stats import CHUNK_ROWS, SufficientStats


class SparseSpectrumGP(Model):
    """SSGPR with ``n_features`` random frequencies (2 n_features basis functions).

    Parameters
    ----------
    n_features : int
        Number of random frequencies m (thesis N; Table 6.3 uses 50).
    length_scales : float or array of shape (d,), optional
        Per-input length scales in the inputs' units; the initial value when
        optimising. ``None``: one standard deviation of each training input.
    sigma_f : float
        Signal standard deviation (target unit); initial value when optimising.
    sigma_n : float
        Noise standard deviation (target unit); initial value when optimising.
    optimize : bool
        Maximise the log marginal likelihood over the hyperparameters.
    n_restarts : int
        Extra optimiser starts drawn from ``random_state`` besides the given values.
    random_state : int
        Seed of the frequency draws, the optimisation subset and the restarts.
    max_iter : int
        L-BFGS-B iterations per start.
    n_optimize_samples : int
        Largest number of rows the optimiser sees.

    Attributes
    ----------
    omega_ : ndarray, shape (m, d)
        Frequencies in rad per input unit: ``u = omega_ (x - x_mean_)``.
    coef_ : ndarray, shape (k, 2m) or (2m,)
        Weights of ``phi = sigma_f_/sqrt(m) [cos u; sin u]`` (thesis ``W^T``).
    length_scales_ : ndarray, shape (d,)
    sigma_f_, sigma_n_ : float
    x_mean_, x_scale_ : ndarray, shape (d,)
    L_ : ndarray, shape (2m, 2m)
        Lower Cholesky factor of ``A = Phi^T Phi + sigma_n_^2 I``; the posterior
        covariance of the weights is ``sigma_n_^2 A^-1``.
    phi_t_y_ : ndarray, shape (2m, k) or (2m,)
        ``Phi^T y``, with ``L_`` the state an incremental learner continues.
    log_marginal_likelihood_ : float
        On all training rows, with the final hyperparameters.
    n_samples_, n_features_in_ : int
    optimizer_results_ : list of (nlml per sample, theta) per start, or None
    """

    def __init__(self, n_features: int = 50, length_scales=None, sigma_f: float = 1.0, sigma_n: float = 0.1,
                 optimize: bool = True, n_restarts: int = 3, random_state: int = 0, max_iter: int = 200,
                 n_optimize_samples: int = 5000) -> None:
        self.n_features = n_features
        self.length_scales = length_scales
        self.sigma_f = sigma_f
        self.sigma_n = sigma_n
        self.optimize = optimize
        self.n_restarts = n_restarts
        self.random_state = random_state
        self.max_iter = max_iter
        self.n_optimize_samples = n_optimize_samples

    # -- features -----------------------------------------------------------------------------
    def init_features(self, X: np.ndarray) -> SparseSpectrumGP:
        """Draw the frequencies and set the input normalisation from ``X`` without fitting weights.

        Uses the hyperparameters as given (no optimisation). Call before :meth:`stats` /
        :meth:`fit_stats` to stream a fit with fixed hyperparameters; ``X`` is any
        representative sample (N, d). Returns ``self``.
        """
        X = check_X(X)
        if int(self.n_features) < 1:
            raise ValueError(f"n_features must be >= 1, got {self.n_features}")
        if not (self.sigma_f > 0 and self.sigma_n > 0):
            raise ValueError(f"sigma_f and sigma_n must be > 0, got {self.sigma_f} and {self.sigma_n}")
        d = X.shape[1]
        self.x_mean_ = X.mean(axis=0)
        std = X.std(axis=0)
        self.x_scale_ = np.where(std > 0, std, 1.0)
        self._W = np.random.default_rng(self.random_state).standard_normal((int(self.n_features), d))
        self._set_hyper(self._initial_length_scales(d), float(self.sigma_f), float(self.sigma_n))
        self.n_features_in_ = d
        return self

    def _initial_length_scales(self, d: int) -> np.ndarray:
        if self.length_scales is None:
            return self.x_scale_.copy()
        ls = np.broadcast_to(np.asarray(self.length_scales, dtype=float), (d,)).copy()
        if not np.all(ls > 0):
            raise ValueError(f"length_scales must be > 0, got {self.length_scales}")
        return ls

    def _set_hyper(self, length_scales: np.ndarray, sigma_f: float, sigma_n: float) -> None:
        self.length_scales_ = np.asarray(length_scales, dtype=float)
        self.sigma_f_, self.sigma_n_ = float(sigma_f), float(sigma_n)
        self.omega_ = self._W / self.length_scales_

    @property
    def _scale(self) -> float:
        return self.sigma_f_ / math.sqrt(self.omega_.shape[0])

    def transform(self, X: np.ndarray) -> np.ndarray:
        """Basis functions ``phi(x)`` (thesis (2.98) times ``sigma_f``). (N, d) -> (N, 2m)."""
        check_is_fitted(self, "omega_", "transform")
        X = check_X(X, self.n_features_in_)
        return (self._scale * spectral.cos_sin_t(self.omega_, X, self.x_mean_)).T

    def stats(self, X: np.ndarray, y: np.ndarray, chunk_rows: int = CHUNK_ROWS) -> SufficientStats:
        """Sufficient statistics of ``(X, y)`` for the current frequencies, in chunks of ``chunk_rows``."""
        check_is_fitted(self, "omega_", "stats (call init_features or fit first)")
        X, y = check_Xy(X, y)
        check_X(X, self.n_features_in_)
        sc = self._scale
        total: SufficientStats | None = None
        with single_threaded_blas(X.shape[0] > chunk_rows):
            for s in range(0, X.shape[0], chunk_rows):
                Pt = spectral.cos_sin_t(self.omega_, X[s:s + chunk_rows], self.x_mean_)
                Pt *= sc
                part = SufficientStats.from_transposed(Pt, y[s:s + chunk_rows])
                total = part if total is None else total + part
        if total is None:  # unreachable: check_Xy rejects an empty X, so one chunk always runs
            raise ValueError("X is empty")
        return total

    # -- fitting ------------------------------------------------------------------------------
    def fit(self, X: np.ndarray, y: np.ndarray) -> SparseSpectrumGP:
        """Fit inputs ``X`` (N, d) and targets ``y`` (N,) or (N, k); returns ``self``."""
        X, y = check_Xy(X, y)
        self.init_features(X)
        self.optimizer_results_: list[tuple[float, np.ndarray]] | None = None
        if self.optimize:
            self._optimize(X, y)
        return self.fit_stats(self.stats(X, y))

    def fit_stats(self, stats: SufficientStats) -> SparseSpectrumGP:
        """Weights from :class:`SufficientStats` of this model's features (fixed hyperparameters)."""
        check_is_fitted(self, "omega_", "fit_stats (call init_features or fit first)")
        m2 = 2 * self.omega_.shape[0]
        if stats.n_basis != m2:
            raise ValueError(f"statistics have {stats.n_basis} basis functions; the model has {m2}")
        A = stats.phi_t_phi.copy()
        A.flat[:: m2 + 1] += self.sigma_n_ ** 2
        L = cholesky_lower(A, "Phi^T Phi + sigma_n^2 I")
        alpha = cho_solve((L, True), stats.phi_t_y.reshape(m2, -1))
        self.coef_ = alpha.T[0] if stats.phi_t_y.ndim == 1 else alpha.T
        self.L_ = L
        self.phi_t_y_ = stats.phi_t_y.copy()
        self.n_samples_ = stats.n
        self.log_marginal_likelihood_ = -spectral.neg_log_marginal_likelihood_stats(
            stats.phi_t_phi, stats.phi_t_y, stats.y_t_y, stats.n, L, self.sigma_n_)
        return self

    def _theta(self, length_scales: np.ndarray, sigma_f: float, sigma_n: float) -> np.ndarray:
        return np.concatenate([np.log(length_scales / self.x_scale_), [math.log(sigma_f), math.log(sigma_n)]])

    def _optimize(self, X: np.ndarray, y: np.ndarray) -> None:
        rng = np.random.default_rng([int(self.random_state), 1])
        n_opt = int(self.n_optimize_samples)
        idx = np.sort(rng.choice(X.shape[0], n_opt, replace=False)) if X.shape[0] > n_opt else slice(None)
        Z = (X[idx] - self.x_mean_) / self.x_scale_
        Y = y[idx].reshape(Z.shape[0], -1)
        d = X.shape[1]
        sy = float(np.sqrt(np.mean(Y * Y))) or 1.0
        bounds = [(math.log(1e-2), math.log(1e2))] * d + [(math.log(1e-3 * sy), math.log(1e2 * sy)),
                                                          (math.log(1e-4 * sy), math.log(10 * sy))]
        lo, hi = np.array(bounds).T
        starts = [np.clip(self._theta(self.length_scales_, self.sigma_f_, self.sigma_n_), lo, hi)]
        for _ in range(int(self.n_restarts)):
            starts.append(np.concatenate([rng.uniform(math.log(0.2), math.log(5.0), d),
                                          [math.log(sy) + rng.uniform(-1.0, 1.0),
                                           math.log(sy) + rng.uniform(-4.0, 0.0)]]))
        n = Z.shape[0]

        def objective(theta: np.ndarray) -> tuple[float, np.ndarray]:
            f, g = spectral.neg_log_marginal_likelihood(theta, self._W, Z, Y)
            return f / n, g / n

        results = []
        with single_threaded_blas():
            for theta0 in starts:
                res = minimize(objective, theta0, jac=True, method="L-BFGS-B", bounds=bounds,
                               options={"maxiter": int(self.max_iter)})
                results.append((float(res.fun), res.x))
        self.optimizer_results_ = results
        best = min(results, key=lambda r: r[0])[1]
        self._set_hyper(np.exp(best[:d]) * self.x_scale_, math.exp(best[d]), math.exp(best[d + 1]))

    def log_marginal_likelihood(self, X: np.ndarray, y: np.ndarray, length_scales=None, sigma_f=None,
                                sigma_n=None, eval_gradient: bool = False):
        """Log marginal likelihood of ``(X, y)`` with the fitted frequencies and normalisation.

        Hyperparameters default to the fitted ones. With ``eval_gradient`` also returns the
        gradient w.r.t. ``[log length_scales (d), log sigma_f, log sigma_n]``.
        """
        check_is_fitted(self, "omega_", "log_marginal_likelihood")
        X, y = check_Xy(X, y)
        check_X(X, self.n_features_in_)
        theta = self._theta(self.length_scales_ if length_scales is None else
                            np.broadcast_to(np.asarray(length_scales, float), (X.shape[1],)),
                            self.sigma_f_ if sigma_f is None else sigma_f,
                            self.sigma_n_ if sigma_n is None else sigma_n)
        Z = (X - self.x_mean_) / self.x_scale_
        W = self.omega_ * self.length_scales_
        f, g = spectral.neg_log_marginal_likelihood(theta, W, Z, y.reshape(X.shape[0], -1), eval_gradient)
        return (-f, -g) if eval_gradient else -f

    # -- prediction ---------------------------------------------------------------------------
    @property
    def n_outputs_(self) -> int:
        """Number of outputs k."""
        check_is_fitted(self, "coef_", "n_outputs_")
        return 1 if self.coef_.ndim == 1 else self.coef_.shape[0]

    def _coef2(self) -> np.ndarray:
        return np.atleast_2d(self.coef_)

    def predict(self, X: np.ndarray, return_std: bool = False, include_noise: bool = True):
        """Predictive mean, thesis (4.65), and optionally standard deviation.

        Parameters
        ----------
        X : ndarray, shape (N, d)
        return_std : bool
        include_noise : bool
            Std of a new observation, ``sigma_n sqrt(1 + phi^T A^-1 phi)``, if True;
            of the latent function if False.

        Returns
        -------
        mean : ndarray, shape (N,) or (N, k)
        std : ndarray, same shape (shared by the outputs), only if ``return_std``
        """
        check_is_fitted(self, "coef_", "predict")
        X = check_X(X, self.n_features_in_)
        Pt = spectral.cos_sin_t(self.omega_, X, self.x_mean_)
        Pt *= self._scale
        mean = Pt.T @ self.coef_.T
        if not return_std:
            return mean
        v = solve_triangular(self.L_, Pt, lower=True)
        std = self.sigma_n_ * np.sqrt(np.einsum("ij,ij->j", v, v) + (1.0 if include_noise else 0.0))
        return mean, (std if mean.ndim == 1 else np.repeat(std[:, None], mean.shape[1], axis=1))

    def predict_jacobian(self, X: np.ndarray) -> np.ndarray:
        """Jacobian of the mean w.r.t. the inputs, thesis (4.66). (N, d) -> (N, k, d)."""
        check_is_fitted(self, "coef_", "predict_jacobian")
        X = check_X(X, self.n_features_in_)
        return spectral.jacobian(self.omega_, self._coef2(), self._scale, X, self.x_mean_)

    def predict_hessian(self, X: np.ndarray) -> np.ndarray:
        """Hessian of the mean w.r.t. the inputs, thesis (4.67). (N, d) -> (N, k, d, d)."""
        check_is_fitted(self, "coef_", "predict_hessian")
        X = check_X(X, self.n_features_in_)
        return spectral.hessian(self.omega_, self._coef2(), self._scale, X, self.x_mean_)

    def predict_hvp(self, X: np.ndarray, V: np.ndarray) -> np.ndarray:
        """Hessian-vector products ``H(x_n) v_n`` per output. X, V (N, d) -> (N, k, d)."""
        check_is_fitted(self, "coef_", "predict_hvp")
        X = check_X(X, self.n_features_in_)
        V = check_X(V, self.n_features_in_, "V")
        if V.shape[0] != X.shape[0]:
            raise ValueError(f"V has {V.shape[0]} rows; X has {X.shape[0]}")
        return spectral.hessian_vector(self.omega_, self._coef2(), self._scale, X, self.x_mean_, V)
