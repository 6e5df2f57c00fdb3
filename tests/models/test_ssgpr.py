"""Sparse Spectrum GP: marginal likelihood and its gradient, fit quality, derivatives, streaming."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import multivariate_normal

from qlog.models import NotFittedError, SparseSpectrumGP, spectral


def _f(X):
    return np.column_stack([np.sin(X[:, 0]) * np.cos(0.5 * X[:, 1]), 0.2 * X[:, 0] ** 2 - 0.5 * X[:, 1]])


def _data(n=600, noise=0.1, seed=0):
    rng = np.random.default_rng(seed)
    X = rng.uniform(-3, 3, (n, 2))
    return X, _f(X) + noise * rng.standard_normal((n, 2))


def test_features_equal_cos_and_sin():
    rng = np.random.default_rng(0)
    omega, X, mu = rng.normal(size=(7, 3)), rng.normal(scale=30, size=(500, 3)), rng.normal(size=3)
    P = spectral.cos_sin_t(omega, X, mu)
    u = (X - mu) @ omega.T
    np.testing.assert_allclose(P, np.vstack([np.cos(u).T, np.sin(u).T]), rtol=0, atol=1e-15)


def test_marginal_likelihood_equals_the_gaussian_density_of_the_feature_kernel():
    X, y = _data(n=60)
    gp = SparseSpectrumGP(n_features=10, sigma_f=1.3, sigma_n=0.2, optimize=False).fit(X, y)
    Phi = gp.transform(X)
    K = Phi @ Phi.T + 0.2 ** 2 * np.eye(60)
    want = sum(multivariate_normal(np.zeros(60), K).logpdf(y[:, j]) for j in range(2))
    assert gp.log_marginal_likelihood_ == pytest.approx(want, rel=1e-10)
    assert gp.log_marginal_likelihood(X, y) == pytest.approx(want, rel=1e-10)


@pytest.mark.parametrize("k", [1, 2])
def test_gradient_matches_finite_differences(k):
    X, y = _data(n=300)
    y = y[:, :k]
    rng = np.random.default_rng(3)
    W = rng.standard_normal((15, 2))
    Z = (X - X.mean(0)) / X.std(0)
    theta = np.array([0.2, -0.4, 0.3, -1.7])
    _, g = spectral.neg_log_marginal_likelihood(theta, W, Z, y)
    h = 1e-6
    nlml = spectral.neg_log_marginal_likelihood
    fd = [(nlml(theta + h * e, W, Z, y, False)[0] - nlml(theta - h * e, W, Z, y, False)[0]) / (2 * h)
          for e in np.eye(4)]
    np.testing.assert_allclose(g, fd, rtol=1e-5)


def test_smooth_function_reaches_the_noise_floor_on_hold_out():
    X, y = _data(n=1500, noise=0.1)
    gp = SparseSpectrumGP(n_features=50, n_restarts=1).fit(X, y)
    Xh, yh = _data(n=2000, noise=0.1, seed=9)
    rms = np.sqrt(np.mean((gp.predict(Xh) - yh) ** 2, axis=0))
    assert np.all(rms < 0.11)  # noise 0.1
    assert np.all(np.sqrt(np.mean((gp.predict(Xh) - _f(Xh)) ** 2, axis=0)) < 0.04)
    assert gp.sigma_n_ == pytest.approx(0.1, rel=0.1)
    mean, std = gp.predict(Xh, return_std=True)
    z = (yh - mean) / std
    assert 0.9 < z.std() < 1.1  # calibrated predictive std


def test_optimisation_increases_likelihood_and_recovers_scales():
    rng = np.random.default_rng(4)
    X = rng.uniform(-4, 4, (800, 2))
    y = np.sin(X[:, 0]) + 0.05 * rng.standard_normal(800)  # depends on x_0 only
    start = {"n_features": 40, "length_scales": [5.0, 0.5], "sigma_f": 3.0, "sigma_n": 1.0, "random_state": 1}
    fixed = SparseSpectrumGP(optimize=False, **start).fit(X, y)
    opt = SparseSpectrumGP(optimize=True, n_restarts=2, **start).fit(X, y)
    assert opt.log_marginal_likelihood_ > fixed.log_marginal_likelihood_ + 500
    assert opt.sigma_n_ == pytest.approx(0.05, rel=0.15)
    assert 0.7 < opt.length_scales_[0] < 4.0  # sin(x) (period 2 pi): a length scale of order one
    assert opt.length_scales_[1] > 5 * opt.length_scales_[0]  # the irrelevant input is switched off
    assert len(opt.optimizer_results_) == 3
    assert opt.coef_.shape == (80,) and opt.predict(X[:3]).shape == (3,)


def test_deterministic_for_a_seed():
    X, y = _data(n=300)
    a = SparseSpectrumGP(n_features=20, n_restarts=1, random_state=7, max_iter=30).fit(X, y)
    b = SparseSpectrumGP(n_features=20, n_restarts=1, random_state=7, max_iter=30).fit(X, y)
    c = SparseSpectrumGP(n_features=20, n_restarts=1, random_state=8, max_iter=30).fit(X, y)
    np.testing.assert_array_equal(a.coef_, b.coef_)
    np.testing.assert_array_equal(a.omega_, b.omega_)
    assert not np.allclose(a.omega_ * a.length_scales_, c.omega_ * c.length_scales_)


def test_derivatives_match_finite_differences():
    X, y = _data(n=400)
    gp = SparseSpectrumGP(n_features=30, length_scales=[1.5, 2.0], sigma_f=1.0, sigma_n=0.1, optimize=False)
    gp.fit(X, y)
    Xq = np.random.default_rng(5).uniform(-3, 3, (6, 2))
    J, H = gp.predict_jacobian(Xq), gp.predict_hessian(Xq)
    assert J.shape == (6, 2, 2) and H.shape == (6, 2, 2, 2)
    h = 1e-5
    for j, e in enumerate(np.eye(2) * h):
        fd_J = (gp.predict(Xq + e) - gp.predict(Xq - e)) / (2 * h)
        np.testing.assert_allclose(J[:, :, j], fd_J, rtol=1e-7, atol=1e-9)
        fd_H = (gp.predict_jacobian(Xq + e) - gp.predict_jacobian(Xq - e)) / (2 * h)
        np.testing.assert_allclose(H[:, :, :, j], fd_H, rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(H, np.swapaxes(H, 2, 3), atol=1e-12)
    V = np.random.default_rng(6).normal(size=(6, 2))
    np.testing.assert_allclose(gp.predict_hvp(Xq, V), np.einsum("nkij,nj->nki", H, V), rtol=1e-12, atol=1e-12)


def test_predictive_std_matches_the_posterior():
    X, y = _data(n=200)
    gp = SparseSpectrumGP(n_features=12, optimize=False, sigma_n=0.15).fit(X, y)
    Xq = np.random.default_rng(1).uniform(-6, 6, (5, 2))
    Phi, P = gp.transform(X), gp.transform(Xq)
    A = Phi.T @ Phi + 0.15 ** 2 * np.eye(24)
    var = 0.15 ** 2 * (1 + np.einsum("ij,jk,ik->i", P, np.linalg.inv(A), P))
    mean, std = gp.predict(Xq, return_std=True)
    np.testing.assert_allclose(std, np.column_stack([np.sqrt(var)] * 2), rtol=1e-10)
    np.testing.assert_allclose(mean, P @ np.linalg.solve(A, Phi.T @ y), rtol=1e-9)
    np.testing.assert_allclose(gp.L_ @ gp.L_.T, A, rtol=1e-12)


def test_streamed_fit_from_statistics_equals_fit():
    X, y = _data(n=2000)
    ref = SparseSpectrumGP(n_features=25, optimize=False, length_scales=1.2).fit(X, y)
    gp = SparseSpectrumGP(n_features=25, optimize=False, length_scales=1.2).init_features(X)
    stats = gp.stats(X[:700], y[:700], chunk_rows=128) + gp.stats(X[700:], y[700:], chunk_rows=999)
    gp.fit_stats(stats)
    np.testing.assert_allclose(gp.coef_, ref.coef_, rtol=0, atol=1e-10 * np.abs(ref.coef_).max())
    assert gp.log_marginal_likelihood_ == pytest.approx(ref.log_marginal_likelihood_, rel=1e-10)
    assert gp.n_samples_ == 2000


def test_not_fitted_and_bad_arguments():
    gp = SparseSpectrumGP()
    for call in (lambda: gp.predict(np.zeros((1, 2))), lambda: gp.transform(np.zeros((1, 2))),
                 lambda: gp.fit_stats(None)):
        with pytest.raises(NotFittedError):
            call()
    X, y = _data(n=50)
    with pytest.raises(ValueError, match="length_scales"):
        SparseSpectrumGP(length_scales=[-1, 1], optimize=False).fit(X, y)
    with pytest.raises(ValueError, match="y must have shape"):
        SparseSpectrumGP(optimize=False).fit(X, y[:10])
    gp = SparseSpectrumGP(n_features=5, optimize=False).fit(X, y)
    with pytest.raises(ValueError, match="basis functions"):
        SparseSpectrumGP(n_features=6, optimize=False).init_features(X).fit_stats(gp.stats(X, y))
