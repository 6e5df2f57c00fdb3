import numpy as np
import pytest

from qlog.signal.smoothing import rts_smooth, savgol_derivative


def test_savgol_derivative_of_sine_even_and_uneven():
    t = np.arange(0, 5, 0.01)
    x = np.sin(2 * t)[:, None] * [1.0, 2.0]
    d = savgol_derivative(t, x, 0.1)
    assert np.abs(d - 2 * np.cos(2 * t)[:, None] * [1.0, 2.0]).max() < 1e-3
    tu = np.sort(np.concatenate([t, t[:-1] + 0.003]))
    du = savgol_derivative(tu, np.sin(2 * tu), 0.1)
    assert np.abs(du - 2 * np.cos(2 * tu)).max() < 1e-3
    d2 = savgol_derivative(t, np.sin(2 * t), 0.2, polyorder=3, deriv=2)
    assert np.abs(d2 + 4 * np.sin(2 * t))[20:-20].max() < 0.02


def test_savgol_derivative_suppresses_noise():
    rng = np.random.default_rng(1)
    t = np.arange(0, 10, 0.01)
    x = np.sin(t) + rng.normal(0, 0.01, t.size)
    naive = np.gradient(x, t) - np.cos(t)
    sg = savgol_derivative(t, x, 0.3) - np.cos(t)
    assert np.std(sg) < 0.2 * np.std(naive)


def test_savgol_arguments():
    t = np.arange(10) * 0.1
    with pytest.raises(ValueError):
        savgol_derivative(t, np.zeros(9), 0.3)
    with pytest.raises(ValueError):
        savgol_derivative(t, np.zeros(10), 0.3, polyorder=1, deriv=2)
    with pytest.raises(ValueError):
        savgol_derivative(t, np.zeros(10), -1.0)


def test_rts_recovers_velocity_and_acceleration():
    rng = np.random.default_rng(0)
    t = np.arange(0, 6, 0.01)
    p = np.column_stack([np.sin(2 * t), 0.5 * t**2])
    s = rts_smooth(t, p + rng.normal(0, 1e-3, p.shape), accel_psd=50.0, meas_std=1e-3)
    inner = slice(30, -30)
    assert np.abs(s.vel[inner, 0] - 2 * np.cos(2 * t[inner])).max() < 0.05
    quiet = rts_smooth(t, p[:, 1] + rng.normal(0, 1e-3, t.size), accel_psd=1.0, meas_std=1e-3)
    assert np.abs(quiet.acc[inner, 0] - 1.0).max() < 0.3
    assert s.pos.shape == (t.size, 2)
    with pytest.raises(ValueError):
        rts_smooth(t, p, accel_psd=0.0, meas_std=1.0)
