"""ISSGPR replay: rank-one Cholesky updates and window downdates equal the batch fit."""

from __future__ import annotations

import numpy as np
import pytest

from qlog.models import IncrementalLeastSquares, IncrementalSSGPR, SparseSpectrumGP


def _stream(n, d=2, seed=0):
    rng = np.random.default_rng(seed)
    X = rng.uniform(-2, 2, (n, d))
    Y = np.column_stack([np.sin(X[:, 0]), X[:, 1] ** 2]) + 0.1 * rng.standard_normal((n, 2))
    return X, Y


def _batch(omega, X, Y, sigma_f=1.0, sigma_n=0.1):
    """The batch SSGPR with the same frequencies, from sufficient statistics."""
    gp = SparseSpectrumGP(n_features=omega.shape[0], optimize=False, sigma_f=sigma_f, sigma_n=sigma_n)
    gp.init_features(X)
    gp.omega_, gp.x_mean_ = omega, np.zeros(omega.shape[1])
    return gp.fit_stats(gp.stats(X, Y))


def _close(inc, ref, Xq, tol):
    fi, fr = inc.predict(Xq), ref.predict(Xq)
    assert np.abs(fi - fr).max() <= tol * np.abs(fr).max()
    assert np.abs(inc.L_ - ref.L_).max() <= tol * np.abs(ref.L_).max()


OMEGA = np.random.default_rng(42).standard_normal((20, 2))
XQ = np.random.default_rng(43).uniform(-2, 2, (500, 2))


def test_rank_one_updates_equal_the_batch_fit():
    X, Y = _stream(3000)
    inc = IncrementalSSGPR(OMEGA, 1.0, 0.1, n_outputs=2)
    for x, y in zip(X, Y):
        inc.update(x, y)
    ref = _batch(OMEGA, X, Y)
    _close(inc, ref, XQ, 1e-10)
    np.testing.assert_allclose(inc.coef_, ref.coef_, rtol=0, atol=1e-8 * np.abs(ref.coef_).max())
    assert inc.n_updates_ == inc.n_window_ == 3000
    _, std = inc.predict(XQ[:5], return_std=True)
    np.testing.assert_allclose(std, ref.predict(XQ[:5], return_std=True)[1], rtol=1e-10)


def test_continuing_a_batch_fit_equals_the_fit_on_all_data():
    X, Y = _stream(2000, d=3)
    gp = SparseSpectrumGP(n_features=15, optimize=False, length_scales=1.5).fit(X[:1200], Y[:1200])
    inc = IncrementalSSGPR.from_model(gp)
    for x, y in zip(X[1200:], Y[1200:]):
        inc.update(x, y)
    ref = SparseSpectrumGP(n_features=15, optimize=False, length_scales=1.5).init_features(X[:1200])
    ref.fit_stats(ref.stats(X, Y))
    _close(inc, ref, np.random.default_rng(1).uniform(-2, 2, (100, 3)), 1e-10)
    np.testing.assert_allclose(inc.to_model().predict(X[:7]), inc.predict(X[:7]), rtol=1e-14)
    np.testing.assert_allclose(inc.to_model().length_scales_, gp.length_scales_)


def test_sliding_window_downdates_equal_the_batch_fit_on_the_window():
    X, Y = _stream(4000)
    W = 300
    inc = IncrementalSSGPR(OMEGA, 1.0, 0.1, n_outputs=2, window=W)
    for x, y in zip(X, Y):
        inc.update(x, y)
    assert inc.n_window_ == W and inc.n_updates_ == 4000
    _close(inc, _batch(OMEGA, X[-W:], Y[-W:]), XQ, 1e-10)


def test_downdate_undoes_an_update_and_refuses_foreign_samples():
    X, Y = _stream(500)
    inc = IncrementalSSGPR(OMEGA, 1.0, 0.1, n_outputs=2)
    for x, y in zip(X, Y):
        inc.update(x, y)
    L0, c0 = inc.L_.copy(), inc.coef_.copy()
    inc.update([0.3, -0.2], [1.0, 2.0]).downdate([0.3, -0.2], [1.0, 2.0])
    np.testing.assert_allclose(inc.L_, L0, rtol=0, atol=1e-12 * np.abs(L0).max())
    np.testing.assert_allclose(inc.coef_, c0, rtol=0, atol=1e-9 * np.abs(c0).max())
    prior = IncrementalLeastSquares.prior(4, sigma_n=0.1)
    with pytest.raises(ValueError, match="indefinite"):
        prior.downdate_features(np.ones(4), 1.0)
    with pytest.raises(ValueError, match="outputs"):
        inc.update([0.0, 0.0], [1.0, 2.0, 3.0])


@pytest.mark.parametrize("window", [None, 250])
def test_blocked_replay_equals_sample_by_sample(window):
    X, Y = _stream(2000, seed=3)
    one = IncrementalSSGPR(OMEGA, 1.0, 0.1, n_outputs=2, window=window)
    for x, y in zip(X, Y):
        one.update(x, y)
    many = IncrementalSSGPR(OMEGA, 1.0, 0.1, n_outputs=2, window=window).update_many(X, Y, block_rows=64)
    np.testing.assert_allclose(many.L_, one.L_, rtol=0, atol=1e-11 * np.abs(one.L_).max())
    np.testing.assert_allclose(many.predict(XQ), one.predict(XQ), rtol=0, atol=1e-10)
    assert many.n_updates_ == one.n_updates_ and many.n_window_ == one.n_window_


def test_stable_over_a_million_updates():
    X, Y = _stream(1_000_000, seed=5)
    inc = IncrementalSSGPR(OMEGA, 1.0, 0.1, n_outputs=2).update_many(X, Y)
    _close(inc, _batch(OMEGA, X, Y), XQ, 1e-8)
    W = 5000
    win = IncrementalSSGPR(OMEGA, 1.0, 0.1, n_outputs=2, window=W).update_many(X, Y)
    _close(win, _batch(OMEGA, X[-W:], Y[-W:]), XQ, 1e-8)
    # the sample-by-sample kernel: 3e4 rank-one updates and 2.5e4 downdates
    one = IncrementalSSGPR(OMEGA, 1.0, 0.1, n_outputs=2, window=W)
    n = 30_000
    for x, y in zip(X[:n], Y[:n]):
        one.update(x, y)
    _close(one, _batch(OMEGA, X[n - W:n], Y[n - W:n]), XQ, 1e-8)
