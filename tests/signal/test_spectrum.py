"""STFT spectrogram and Welch PSD: levels, times, gaps."""

from __future__ import annotations

import numpy as np
import pytest

from qlog.signal.spectrum import stamped_spectrogram, stft_spectrogram, welch_psd
from qlog.timebase import contiguous_runs

FS = 1000.0


def test_white_noise_reads_its_density_squared():
    density = 3e-3  # unit / sqrt(Hz)
    x = np.random.default_rng(0).standard_normal(60_000) * density * np.sqrt(FS / 2)
    s = stft_spectrogram(x, FS, window_s=0.5, overlap=0.75)
    inner = s.psd[:, 1:-1]
    assert np.mean(inner) == pytest.approx(density**2, rel=0.02)
    assert s.df_hz == 2.0 and s.f_hz[-1] == FS / 2
    f, p = welch_psd(x, FS, window_s=0.5)
    assert f[-1] == FS / 2
    assert np.mean(p[1:-1]) == pytest.approx(density**2, rel=0.02)


def test_sinusoid_power_is_half_amplitude_squared():
    t = np.arange(20_000) / FS
    amp = 0.7
    x = amp * np.sin(2 * np.pi * 123.4 * t) + 5.0  # the offset is removed per frame
    s = stft_spectrogram(x, FS, window_s=0.5)
    power = s.psd.sum(axis=1) * s.df_hz
    assert power == pytest.approx(np.full(power.size, amp**2 / 2), rel=1e-3)
    assert np.all(np.abs(s.f_hz[np.argmax(s.psd, axis=1)] - 123.4) <= s.df_hz / 2)


def test_frames_lie_inside_the_signal_and_times_are_their_centres():
    n = 4000
    s = stft_spectrogram(np.zeros(n), FS, window_s=0.5, overlap=0.75, t0_s=10.0)
    assert s.nperseg == 500 and s.hop == 125
    assert s.t_span_s[0, 0] == pytest.approx(10.0)
    assert s.t_span_s[-1, 1] <= 10.0 + (n - 1) / FS + 1e-12
    assert s.t_s.size == (n - 500) // 125 + 1
    assert s.t_s == pytest.approx(s.t_span_s.mean(axis=1))
    assert s.psd.shape == (s.t_s.size, 251)


def test_axis_argument_and_leading_dimensions():
    x = np.random.default_rng(1).standard_normal((3000, 2))
    a = stft_spectrogram(x, FS, axis=0)
    b = stft_spectrogram(x[:, 1], FS)
    assert a.psd.shape[0] == 2
    assert a.psd[1] == pytest.approx(b.psd)


def test_short_signal_gives_no_frames():
    s = stft_spectrogram(np.zeros(100), FS, window_s=0.5)
    assert s.t_s.size == 0 and s.psd.shape == (0, 251)


def test_bad_arguments():
    with pytest.raises(ValueError, match="overlap"):
        stft_spectrogram(np.zeros(1000), FS, overlap=1.0)
    with pytest.raises(ValueError, match="samples"):
        stft_spectrogram(np.zeros(1000), FS, window_s=0.001)
    with pytest.raises(ValueError, match="fs_hz"):
        stft_spectrogram(np.zeros(1000), 0.0)


def test_stamped_spectrogram_splits_at_gaps_and_follows_the_stamps():
    t = np.arange(6000) / FS
    t = np.concatenate([t[:2500], t[3000:] + 0.2])  # a 0.7 s hole
    x = np.sin(2 * np.pi * 50 * t)
    runs = contiguous_runs(t, max_gap_s=2.0 / FS)  # the spectrogram's default: 2 periods
    assert [(r.start, r.stop) for r in runs] == [(0, 2500), (2500, 5500)]
    s = stamped_spectrogram(t, x, window_s=0.5)
    assert s.fs_hz == pytest.approx(FS)
    hole = (t[2499], t[2500])
    assert not np.any((s.t_span_s[:, 0] < hole[0]) & (s.t_span_s[:, 1] > hole[1]))
    assert s.t_span_s[0, 0] == 0.0 and s.t_span_s[-1, 1] == pytest.approx(t[-1])
    assert np.all(np.diff(s.t_s) > 0)
    uniform = stft_spectrogram(x[:2500], FS, window_s=0.5)
    assert s.psd[: uniform.t_s.size] == pytest.approx(uniform.psd)


def test_stamped_spectrogram_checks_lengths():
    with pytest.raises(ValueError, match="samples"):
        stamped_spectrogram(np.arange(10.0), np.zeros(11))
