"""The numba notch cascade against the python reference, scipy and known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import signal

from qlog.signal.notch import design_notch
from qlog.signal.notch_kernel import notch_cascade, notch_cascade_reference, rpm_to_notch_freqs, smooth_rpm

FS = 2000.0


def _case(n=2500, seed=0):
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(n, 6)) + np.array([0, 0, 0, 0, 0, 9.81])
    t = np.arange(n) / FS
    rpm = 6800 + 1200 * np.sin(2 * np.pi * 0.9 * t)[:, None] + rng.normal(0, 40, (n, 4))
    f0 = rpm_to_notch_freqs(rpm, FS, 6, 0.02)
    f0[200:300, 2] = np.nan  # pass-through rules: NaN, <= 0 and >= fs/2
    f0[400:450, 7] = -5.0
    f0[600:700, 11] = FS / 2
    return x, f0


@pytest.mark.parametrize("form,trig", [("px4", "exact"), ("px4", "fast"), ("betaflight", "exact"),
                                       ("betaflight", "fast"), ("ardupilot", "exact")])
def test_kernel_matches_reference(form, trig):
    x, f0 = _case()
    ref = notch_cascade_reference(x, f0, FS, 5.0, form, trig)
    y64 = notch_cascade(x, f0, FS, 5.0, form, trig, np.float64)
    assert y64.dtype == np.float64 and y64.shape == x.shape
    np.testing.assert_allclose(y64, ref, rtol=0, atol=1e-12 * np.abs(ref).max())
    y32 = notch_cascade(x, f0, FS, 5.0, form, trig, np.float32)
    assert y32.dtype == np.float32
    # float32 through 24 cascaded biquads: relative to the signal scale
    assert np.max(np.abs(y32 - ref)) < 2e-5 * np.abs(ref).max()


def test_fast_trig_kernel_close_to_exact():
    x, f0 = _case(seed=1)
    exact = notch_cascade(x, f0, FS, 5.0, "px4", "exact")
    fast = notch_cascade(x, f0, FS, 5.0, "px4", "fast")
    assert 0 < np.max(np.abs(fast - exact)) < 1e-4 * np.abs(exact).max()


def test_constant_notches_equal_scipy_sosfilt():
    rng = np.random.default_rng(3)
    x = rng.normal(size=(4000, 3))
    freqs = np.array([110.0, 220.0, 330.0, 615.0])
    y = notch_cascade(x, np.broadcast_to(freqs, (len(x), 4)), FS, 4.0)
    ref = signal.sosfilt(design_notch(freqs, FS, 4.0), x, axis=0)
    np.testing.assert_allclose(y, ref, rtol=0, atol=1e-11)


def test_tracking_notch_removes_a_swept_tone():
    # a tone whose frequency sweeps 100 -> 300 Hz: a notch that follows it removes it, a fixed one cannot
    t = np.arange(int(4 * FS)) / FS
    f = 100 + 50 * t
    phase = 2 * np.pi * np.cumsum(f) / FS
    x = np.sin(phase)[:, None]
    y = notch_cascade(x, f[:, None], FS, 5.0)
    fixed = notch_cascade(x, np.full((len(t), 1), 200.0), FS, 5.0)
    tail = slice(int(0.5 * FS), None)
    assert np.std(y[tail]) < 0.01 * np.std(x[tail])
    assert np.std(fixed[tail]) > 0.5 * np.std(x[tail])


def test_pass_through_keeps_state():
    x, _ = _case(n=800)
    f0 = np.full((800, 1), 150.0)
    f0[300:500] = np.nan
    y = notch_cascade(x, f0, FS, 5.0)
    np.testing.assert_array_equal(y[300:500], x[300:500])
    # after the gap the notch resumes from the state it had at sample 299
    cont = notch_cascade(np.concatenate([x[:300], x[500:]]), np.full((600, 1), 150.0), FS, 5.0)
    np.testing.assert_allclose(y[500:], cont[300:], atol=1e-12)


def test_1d_input_and_errors():
    x = np.sin(np.arange(1000) * 0.3)
    y = notch_cascade(x, np.full((1000, 1), 95.0), FS, 5.0)
    assert y.shape == x.shape
    with pytest.raises(ValueError):
        notch_cascade(x, np.full((999, 1), 95.0), FS, 5.0)
    with pytest.raises(ValueError):
        notch_cascade(x, np.full((1000, 1), 95.0), FS, 5.0, form="cheby")
    with pytest.raises(ValueError):
        notch_cascade(x, np.full((1000, 1), 95.0), FS, 5.0, dtype=np.int32)
    with pytest.raises(ValueError):
        notch_cascade(x, np.full((1000, 1), 95.0), FS, 0.0)


def test_rpm_to_notch_freqs_order_and_smoothing():
    rpm = np.array([[6000.0, 7200.0]] * 3)
    f = rpm_to_notch_freqs(rpm, FS, harmonics=3)
    np.testing.assert_allclose(f[0], [100, 200, 300, 120, 240, 360])  # motor-major
    step = np.concatenate([np.full((1, 1), 6000.0), np.full((4000, 1), 9000.0)])
    tau = 0.05
    s = smooth_rpm(step, FS, tau)
    a = 1 - math.exp(-1 / (FS * tau))
    assert s[0, 0] == 6000.0 and s[1, 0] == pytest.approx(6000 + a * 3000)
    # one time constant after the step: 1 - 1/e of the way
    assert s[int(tau * FS), 0] == pytest.approx(6000 + 3000 * (1 - math.exp(-1)), rel=1e-3)
    f_s = rpm_to_notch_freqs(step, FS, 2, tau)
    np.testing.assert_allclose(f_s[:, 1], 2 * s[:, 0] / 60)
    with pytest.raises(ValueError):
        rpm_to_notch_freqs(rpm, FS, harmonics=0)
