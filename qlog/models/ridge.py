"""Bayesian linear regression (ridge), thesis (2.91)-(2.93), from sufficient statistics."""

from __future__ import annotations

import numpy as np
from scipy.linalg import cho_solve, solve_triangular

from qlog.models._base import Model, check_is_fitted, check_X, check_Xy, cholesky_lower
from qlog.models.stats import CHUNK_ROWS, SufficientStats, accumulate_stats


class BayesianLinearRegression(Model):
    """Ridge regression with its Bayesian posterior, thesis (2.93).

    The model is ``y = coef_ x + intercept_ + e`` with ``e ~ N(0, sigma_n^2)``
    per output and the prior ``w ~ N(0, (sigma_n^2 / alpha) I)`` on the
    coefficients (none on the intercept), so the MAP estimate is
    ``w = (X^T X + alpha I)^-1 X^T y``: ``alpha`` is the Tikhonov factor
    ``sigma_n^2 Sigma_p^-1`` of (2.93); thesis 6.4 flew ``alpha = sigma_n^2``.
    Inputs are used as given (no scaling), so ``alpha`` is in the inputs' units squared.

    Parameters
    ----------
    alpha : float
        Tikhonov factor, >= 0 (0 is ordinary least squares (2.90)).
    sigma_n : float, optional
        Noise standard deviation in the target's unit; ``None`` estimates it per
        output from the residuals, ``RSS / (n - dof)`` with ``dof`` the
        effective number of parameters ``tr(X^T X (X^T X + alpha I)^-1)``.
    fit_intercept : bool
        Add an unpenalised constant column.

    Attributes
    ----------
    coef_ : ndarray, shape (k, d) or (d,)
    intercept_ : ndarray, shape (k,), or float
    sigma_n_ : ndarray, shape (k,), or float
    coef_stderr_ : ndarray, shape like ``coef_``
        Posterior standard deviation of each coefficient, ``sigma_n sqrt(diag(A^-1))``.
    intercept_stderr_ : ndarray or float
    L_ : ndarray, shape (p, p)
        Lower Cholesky factor of ``A = Phi^T Phi + alpha D`` with ``Phi = [X, 1]``
        (``D`` the identity without the intercept's entry).
    phi_t_y_ : ndarray, shape (p, k) or (p,)
        ``Phi^T y`` (the running sum (2.99) an incremental learner continues).
    dof_ : float
        Effective number of parameters.
    n_samples_, n_features_in_ : int
    """

    def __init__(self, alpha: float = 1.0, sigma_n: float | None = None, fit_intercept: bool = True) -> None:
        self.alpha = alpha
        self.sigma_n = sigma_n
        self.fit_intercept = fit_intercept

    def transform(self, X: np.ndarray) -> np.ndarray:
        """Basis functions ``Phi = [X, 1]`` (or ``X``). (N, d) -> (N, p)."""
        return self._basis(check_X(X, getattr(self, "n_features_in_", None)))

    def _basis(self, X: np.ndarray) -> np.ndarray:
        """:meth:`transform` of an already validated ``X`` (N, d), whatever the fitted d."""
        return np.column_stack([X, np.ones(X.shape[0])]) if self.fit_intercept else X

    def stats(self, X: np.ndarray, y: np.ndarray, chunk_rows: int = CHUNK_ROWS) -> SufficientStats:
        """Sufficient statistics of ``(X, y)`` for this model's basis, in chunks."""
        X, y = check_Xy(X, y)
        return accumulate_stats(self.transform, X, y, chunk_rows)

    def fit(self, X: np.ndarray, y: np.ndarray) -> BayesianLinearRegression:
        """Fit on inputs ``X`` (N, d) and targets ``y`` (N,) or (N, k). Returns ``self``."""
        X, y = check_Xy(X, y)
        # _basis, not transform: a refit may change the number of inputs
        return self.fit_stats(accumulate_stats(self._basis, X, y, CHUNK_ROWS))

    def fit_stats(self, stats: SufficientStats) -> BayesianLinearRegression:
        """Fit from :class:`SufficientStats` of this model's basis (any number of flights summed)."""
        if self.alpha < 0:
            raise ValueError(f"alpha must be >= 0, got {self.alpha}")
        if self.sigma_n is not None and not self.sigma_n > 0:
            raise ValueError(f"sigma_n must be > 0 or None, got {self.sigma_n}")
        p = stats.n_basis
        d = p - int(self.fit_intercept)
        if d < 1:
            raise ValueError(f"statistics of {p} basis functions do not fit a model with fit_intercept="
                             f"{self.fit_intercept}")
        single = stats.phi_t_y.ndim == 1
        G = stats.phi_t_phi
        B = stats.phi_t_y.reshape(p, -1)
        reg = np.full(p, float(self.alpha))
        if self.fit_intercept:
            reg[-1] = 0.0
        A = G + np.diag(reg)
        L = cholesky_lower(A, "X^T X + alpha I")
        W = cho_solve((L, True), B)
        Linv = solve_triangular(L, np.eye(p), lower=True)
        A_inv_diag = np.einsum("ij,ij->j", Linv, Linv)
        dof = float(p - np.sum(reg * A_inv_diag))
        if self.sigma_n is None:
            if stats.n <= dof + 1e-9:
                raise ValueError(f"{stats.n} samples cannot estimate sigma_n with {dof:.3g} effective "
                                 "parameters; pass sigma_n")
            rss = (stats.y_t_y.reshape(-1) - 2 * np.einsum("pk,pk->k", W, B)
                   + np.einsum("pk,pq,qk->k", W, G, W))
            sigma = np.sqrt(np.maximum(rss, 0.0) / (stats.n - dof))
        else:
            sigma = np.full(B.shape[1], float(self.sigma_n))
        stderr = sigma[:, None] * np.sqrt(A_inv_diag)[None, :]
        coef, se = W.T[:, :d], stderr[:, :d]
        icpt = W.T[:, d] if self.fit_intercept else np.zeros(B.shape[1])
        icpt_se = stderr[:, d] if self.fit_intercept else np.zeros(B.shape[1])
        if single:
            coef, se, sigma = coef[0], se[0], float(sigma[0])
            icpt, icpt_se = float(icpt[0]), float(icpt_se[0])
        self.coef_, self.coef_stderr_, self.intercept_, self.intercept_stderr_ = coef, se, icpt, icpt_se
        self.sigma_n_ = sigma
        self.L_ = L
        self.phi_t_y_ = stats.phi_t_y.copy()
        self.dof_ = dof
        self.n_samples_ = stats.n
        self.n_features_in_ = d
        return self

    @property
    def n_outputs_(self) -> int:
        """Number of outputs k."""
        check_is_fitted(self, "coef_", "n_outputs_")
        return 1 if np.ndim(self.coef_) == 1 else self.coef_.shape[0]

    def predict(self, X: np.ndarray, return_std: bool = False, include_noise: bool = True):
        """Posterior predictive mean and optionally standard deviation.

        Parameters
        ----------
        X : ndarray, shape (N, d)
        return_std : bool
            Also return the predictive standard deviation.
        include_noise : bool
            The std of a new observation (``sigma_n^2 (1 + phi^T A^-1 phi)``) if True,
            of the latent function (``sigma_n^2 phi^T A^-1 phi``) if False.

        Returns
        -------
        mean : ndarray, shape (N,) or (N, k)
        std : ndarray, same shape, only if ``return_std``
        """
        check_is_fitted(self, "coef_", "predict")
        X = check_X(X, self.n_features_in_)
        mean = X @ np.asarray(self.coef_).T + self.intercept_
        if not return_std:
            return mean
        v = solve_triangular(self.L_, self.transform(X).T, lower=True)
        q = np.einsum("ij,ij->j", v, v) + (1.0 if include_noise else 0.0)
        std = np.sqrt(q)[:, None] * np.atleast_1d(self.sigma_n_)[None, :]
        return mean, (std[:, 0] if mean.ndim == 1 else std)

    def predict_jacobian(self, X: np.ndarray) -> np.ndarray:
        """Jacobian of the mean w.r.t. the inputs, (N, k, d): ``coef_`` at every sample."""
        check_is_fitted(self, "coef_", "predict_jacobian")
        X = check_X(X, self.n_features_in_)
        c = np.atleast_2d(self.coef_)
        return np.broadcast_to(c, (X.shape[0],) + c.shape).copy()

    def predict_hessian(self, X: np.ndarray) -> np.ndarray:
        """Hessian of the mean w.r.t. the inputs, (N, k, d, d): zero for a linear model."""
        check_is_fitted(self, "coef_", "predict_hessian")
        X = check_X(X, self.n_features_in_)
        k = self.n_outputs_
        return np.zeros((X.shape[0], k, X.shape[1], X.shape[1]))
