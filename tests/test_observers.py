import numpy as np
import pytest

from qlog.fit.observers import (
    ACCEL_GAINS,
    estimate_lag_s,
    replay_accel_observer,
    replay_angular_observer,
    replay_observer,
)


def _velocity(t, a_d, a_nom):
    """Velocity of dv/dt = a_nom + a_d with each sample held over its period (as the observer assumes)."""
    acc = a_nom + a_d
    v = np.zeros_like(acc)
    v[1:] = np.cumsum(acc[:-1] * np.diff(t)[:, None], axis=0)
    return v


def test_accel_observer_converges_to_a_constant_disturbance():
    t = np.arange(0, 6, 0.01)
    a_nom = np.column_stack([np.sin(t), np.cos(2 * t), 0 * t])
    a_d = np.tile([0.4, -0.3, 0.8], (t.size, 1))
    r = replay_accel_observer(t, _velocity(t, a_d, a_nom), a_nom)
    assert np.allclose(r.estimate[t > 3], a_d[t > 3], atol=0.01)
    assert np.allclose(r.estimate[0], 0.0, atol=0.05)  # starts at zero: no anticipation
    assert r.gains["k_v"] == [ACCEL_GAINS["k_v"]] * 3


def test_accel_observer_lags_a_slow_disturbance_by_its_design_delay():
    t = np.arange(0, 60, 0.01)
    a_d = np.column_stack([np.sin(0.6 * t), np.cos(0.6 * t), 0.5 * np.sin(0.3 * t)])
    r = replay_accel_observer(t, _velocity(t, a_d, np.zeros_like(a_d)), np.zeros_like(a_d))
    expect = ACCEL_GAINS["k_v"] / ACCEL_GAINS["k_a"] + 1 / ACCEL_GAINS["gamma"]  # 0.29 s at low frequency
    keep = t > 10
    for ax in range(3):
        lag = estimate_lag_s(t[keep], a_d[keep, ax], r.estimate[keep, ax])
        assert lag == pytest.approx(expect, rel=0.15)


def test_angular_observer_converges():
    t = np.arange(0, 2, 0.005)
    alpha = np.column_stack([5 * np.sin(8 * t), 0 * t, -2 + 0 * t])
    d = np.tile([1.5, -0.7, 0.2], (t.size, 1))
    r = replay_angular_observer(t, _velocity(t, d, alpha), alpha)
    assert np.allclose(r.estimate[t > 1], d[t > 1], atol=0.02)
    assert np.array_equal(r.estimate, r.raw)


def test_slow_data_is_substepped_and_stays_stable():
    t = np.arange(0, 20, 0.2)  # GPS at 5 Hz: one Euler step of K_v dt = 3.2 would diverge
    a_d = np.tile([0.5, 0.0, -0.2], (t.size, 1))
    r = replay_observer("accel", t, _velocity(t, a_d, np.zeros_like(a_d)), np.zeros_like(a_d))
    assert r.substeps > 1
    assert np.all(np.isfinite(r.estimate)) and np.allclose(r.estimate[-1], a_d[-1], atol=0.05)


def test_lag_estimate_of_a_known_shift():
    t = np.arange(0, 30, 0.01)
    rng = np.random.default_rng(0)
    ref = np.sin(0.7 * t) * (1 + 0.5 * np.sin(0.13 * t))
    est = np.interp(t - 0.12, t, ref) + 0.05 * rng.standard_normal(t.size)
    assert estimate_lag_s(t, ref, est) == pytest.approx(0.12, abs=0.01)
    assert estimate_lag_s(t, est, ref) == pytest.approx(-0.12, abs=0.01)
    assert np.isnan(estimate_lag_s(t, np.ones_like(t), est))


def test_gain_validation():
    t = np.arange(0, 1, 0.01)
    z = np.zeros((t.size, 3))
    with pytest.raises(ValueError, match="unknown accel observer gains"):
        replay_observer("accel", t, z, z, {"k_w": 1.0})
    with pytest.raises(ValueError, match="must be > 0"):
        replay_observer("angular", t, z, z, {"k_w": -1.0})
    with pytest.raises(ValueError, match="kind"):
        replay_observer("yaw", t, z, z)
    with pytest.raises(ValueError, match="state and nominal"):
        replay_accel_observer(t, z[:, :2], z)
    r = replay_observer("accel", t, z, z, {"k_v": [10, 20, 30]})
    assert r.gains["k_v"] == [10.0, 20.0, 30.0]
