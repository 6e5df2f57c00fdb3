"""Bayesian linear regression, sufficient statistics and input features."""

from __future__ import annotations

import numpy as np
import pytest

from qlog import rotations
from qlog.errors import MissingDataError
from qlog.models import (
    BayesianLinearRegression,
    FeatureSpec,
    NotFittedError,
    SufficientStats,
    accumulate_stats,
    build_inputs,
)


def _data(n=500, d=3, k=2, noise=0.1, seed=0):
    rng = np.random.default_rng(seed)
    X = rng.uniform(-5, 5, (n, d))
    w = rng.normal(size=(k, d))
    b = rng.normal(size=k)
    return X, X @ w.T + b + noise * rng.standard_normal((n, k)), w, b


def test_recovers_a_linear_function_exactly():
    X, y, w, b = _data(noise=0.0)
    m = BayesianLinearRegression(alpha=0.0).fit(X, y)
    np.testing.assert_allclose(m.coef_, w, rtol=0, atol=1e-10)
    np.testing.assert_allclose(m.intercept_, b, rtol=0, atol=1e-10)
    np.testing.assert_allclose(m.predict(X), y, atol=1e-9)
    # RSS from the statistics cancels to ~sqrt(eps) y: zero to that precision
    assert m.sigma_n_.shape == (2,) and np.all(m.sigma_n_ < 1e-6 * y.std())


def test_map_estimate_and_posterior_match_closed_form():
    X, y, _, _ = _data()
    alpha, sn = 3.0, 0.2
    m = BayesianLinearRegression(alpha=alpha, sigma_n=sn).fit(X, y)
    Phi = np.column_stack([X, np.ones(len(X))])
    A = Phi.T @ Phi + alpha * np.diag([1, 1, 1, 0])
    W = np.linalg.solve(A, Phi.T @ y)  # thesis (2.93), intercept unpenalised
    np.testing.assert_allclose(m.coef_, W[:3].T, rtol=1e-12)
    np.testing.assert_allclose(m.intercept_, W[3], rtol=1e-12)
    cov = sn ** 2 * np.linalg.inv(A)
    np.testing.assert_allclose(m.coef_stderr_, np.tile(np.sqrt(np.diag(cov))[:3], (2, 1)), rtol=1e-10)
    Xq = np.random.default_rng(5).uniform(-8, 8, (7, 3))
    Pq = np.column_stack([Xq, np.ones(7)])
    _, std = m.predict(Xq, return_std=True)
    want = np.sqrt(sn ** 2 + np.einsum("ij,jk,ik->i", Pq, cov, Pq))
    np.testing.assert_allclose(std, np.column_stack([want, want]), rtol=1e-10)
    _, latent = m.predict(Xq, return_std=True, include_noise=False)
    assert np.all(latent < std)


def test_estimated_noise_and_stderr_are_calibrated():
    rng = np.random.default_rng(1)
    w_true = np.array([0.5, -1.0])
    est, se = [], []
    for _ in range(300):
        X = rng.uniform(-1, 1, (40, 2))
        y = X @ w_true + 0.3 * rng.standard_normal(40)
        m = BayesianLinearRegression(alpha=1e-9).fit(X, y)
        est.append(m.coef_)
        se.append(m.coef_stderr_)
    spread = np.std(est, axis=0)
    np.testing.assert_allclose(np.mean(se, axis=0), spread, rtol=0.15)
    X = rng.uniform(-1, 1, (20000, 2))
    m = BayesianLinearRegression().fit(X, X @ w_true + 0.3 * rng.standard_normal(20000))
    assert abs(m.sigma_n_ - 0.3) < 0.01
    assert np.ndim(m.coef_) == 1 and isinstance(m.intercept_, float)


def test_chunked_statistics_equal_one_shot():
    X, y, _, _ = _data(n=1234)
    m = BayesianLinearRegression()
    one = SufficientStats.from_features(m.transform(X), y)
    chunked = accumulate_stats(m.transform, X, y, chunk_rows=100)
    assert chunked.n == one.n == 1234
    for name in ("phi_t_phi", "phi_t_y", "y_t_y"):
        np.testing.assert_allclose(getattr(chunked, name), getattr(one, name), rtol=1e-10)
    np.testing.assert_allclose(m.stats(X, y, chunk_rows=7).phi_t_phi, one.phi_t_phi, rtol=1e-10)


def test_flight_statistics_add_up_to_the_pooled_fit():
    flights = [_data(n=n, seed=s)[:2] for n, s in ((300, 1), (50, 2), (800, 3))]
    m = BayesianLinearRegression(alpha=0.5)
    total = sum(m.stats(X, y) for X, y in flights)
    pooled = BayesianLinearRegression(alpha=0.5).fit(np.vstack([f[0] for f in flights]),
                                                      np.vstack([f[1] for f in flights]))
    m.fit_stats(total)
    np.testing.assert_allclose(m.coef_, pooled.coef_, rtol=1e-10)
    np.testing.assert_allclose(m.sigma_n_, pooled.sigma_n_, rtol=1e-10)
    assert m.n_samples_ == 1150
    with pytest.raises(ValueError, match="cannot add"):
        total + m.stats(flights[0][0], flights[0][1][:, 0])


def test_not_fitted_and_bad_arguments():
    m = BayesianLinearRegression()
    with pytest.raises(NotFittedError):
        m.predict(np.zeros((2, 3)))
    assert issubclass(NotFittedError, ValueError) and issubclass(NotFittedError, AttributeError)
    X, y, _, _ = _data()
    with pytest.raises(ValueError, match="alpha"):
        BayesianLinearRegression(alpha=-1).fit(X, y)
    m.fit(X, y)
    with pytest.raises(ValueError, match="3"):
        m.predict(np.zeros((2, 4)))
    with pytest.raises(ValueError, match="non-finite"):
        m.fit(np.full((5, 3), np.nan), np.zeros(5))
    assert m.predict_hessian(X[:4]).shape == (4, 2, 3, 3) and not m.predict_hessian(X[:4]).any()
    np.testing.assert_allclose(m.predict_jacobian(X[:4])[2], m.coef_)


def test_estimator_contract():
    m = BayesianLinearRegression(alpha=2.0, fit_intercept=False)
    assert m.get_params() == {"alpha": 2.0, "fit_intercept": False, "sigma_n": None}
    assert m.set_params(alpha=3.0) is m and m.alpha == 3.0
    with pytest.raises(ValueError, match="no parameter"):
        m.set_params(beta=1)
    X, y, _, _ = _data()
    assert m.fit(X, y) is m
    sklearn_base = pytest.importorskip("sklearn.base")
    c = sklearn_base.clone(m)
    assert c.alpha == 3.0 and not hasattr(c, "coef_")


def test_feature_spec_columns_and_normalisation():
    spec = FeatureSpec.parse("v, yaw, rpm, const", n_rotors=6)
    assert spec.names[:5] == ["vel_w_x_m_s", "vel_w_y_m_s", "vel_w_z_m_s", "yaw_sin", "yaw_cos"]
    assert spec.names[5:] == [f"rpm_{i}" for i in range(1, 7)] + ["const"]
    assert [c.unit for c in spec.columns][:3] == ["m/s"] * 3 and spec.n_inputs == 12
    assert FeatureSpec().quantities == ("v",)
    with pytest.raises(ValueError, match="unknown input quantity"):
        FeatureSpec(("speed",))
    X = np.random.default_rng(0).normal(3.0, 2.0, (1000, 3))
    X[:, 2] = 5.0
    s = FeatureSpec().with_normalization(X)
    Z = s.normalize(X)
    np.testing.assert_allclose(Z.mean(0), 0, atol=1e-12)
    np.testing.assert_allclose(Z.std(0), [1, 1, 0], atol=1e-12)
    assert FeatureSpec.from_dict(s.to_dict()) == s


def test_build_inputs_from_plain_arrays():
    rng = np.random.default_rng(2)
    n = 50
    yaw = rng.uniform(-3, 3, n)
    q = rotations.from_euler_zyx(yaw, rng.uniform(-0.3, 0.3, n), rng.uniform(-0.3, 0.3, n))
    v_w = rng.normal(size=(n, 3))
    X, names = build_inputs(FeatureSpec(("v_b", "yaw", "uz", "const")), vel_w_m_s=v_w, q_wb=q,
                            thrust_accel_m_s2=np.full(n, 9.81))
    assert X.shape == (n, 3 + 2 + 3 + 1) and names[0] == "vel_b_x_m_s"
    np.testing.assert_allclose(rotations.rotate(q, X[:, :3]), v_w, atol=1e-12)
    np.testing.assert_allclose(np.arctan2(X[:, 3], X[:, 4]), yaw, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(X[:, 5:8], axis=1), 9.81, rtol=1e-12)
    np.testing.assert_allclose(X[:, 8], 1.0)
    with pytest.raises(MissingDataError, match="'w' needs rate_b_rad_s"):
        build_inputs(FeatureSpec(("w",)), vel_w_m_s=v_w)
    with pytest.raises(ValueError, match="different lengths"):
        build_inputs(FeatureSpec(("v", "p")), vel_w_m_s=v_w, pos_w_m=v_w[:10])
    with pytest.raises(ValueError, match="n_rotors"):
        build_inputs(FeatureSpec(("rpm",)), rpm=np.ones((n, 6)))
