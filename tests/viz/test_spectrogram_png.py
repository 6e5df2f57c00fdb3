"""write_spectrogram_png: a real PNG with the spectrogram and each motor's harmonic lines."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from qlog.flight import Flight, FlightMeta, Imu, Motors
from qlog.vibration.spectrogram import compute_spectrogram
from qlog.viz.spectrogram_png import MOTOR_COLOURS, write_spectrogram_png

FS = 500.0


def two_motor_flight(with_motors: bool = True) -> Flight:
    """Gyro/accel with 1x and 2x tones of two rotors ramping 4000 -> 9000 RPM (2x folds above 250 Hz)."""
    t = np.arange(int(6 * FS)) / FS
    rpm = np.stack([4000 + 5000 * t / t[-1], 4500 + 4000 * t / t[-1]], axis=1)
    phi = 2 * np.pi * np.cumsum(rpm / 60, axis=0) / FS
    rng = np.random.default_rng(0)
    x = rng.standard_normal((t.size, 3)) * 0.01 + (0.2 * np.sin(phi) + 0.1 * np.sin(2 * phi)).sum(1)[:, None]
    streams = {"imu": Imu(t, gyro_b_rad_s=x, accel_b_m_s2=10 * x)}
    if with_motors:
        streams["motors"] = Motors(t[::10], rpm=rpm[::10], attrs={"rpm_source": "measured"})
    return Flight(FlightMeta(name="png"), streams)


def colour_pixels(path, hex_colour: str, tol: int = 40) -> int:
    img = np.asarray(Image.open(path).convert("RGB")).astype(int)
    rgb = np.array([int(hex_colour[i:i + 2], 16) for i in (1, 3, 5)])
    return int((np.abs(img - rgb).max(axis=-1) <= tol).sum())


def test_png_has_one_panel_per_axis_and_the_motor_lines(tmp_path):
    res = compute_spectrogram(two_motor_flight())
    assert res.lines.aliased[:, :, 1].any()  # the 2x lines fold during the ramp
    out = write_spectrogram_png(res, tmp_path / "spec.png", axes=("gyro_x", "accel_z"), dpi=100)
    assert out == tmp_path / "spec.png"
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert out.stat().st_size > 30_000
    with Image.open(out) as img:
        assert img.size == (1100, 640)  # 11 in x (1 + 2.7 x 2 panels) in at 100 dpi
        pixels = np.asarray(img.convert("L"))
    assert pixels.std() > 20  # an image, not a blank canvas
    for colour in MOTOR_COLOURS[:2]:
        assert colour_pixels(out, colour) > 300
    assert colour_pixels(out, MOTOR_COLOURS[2]) < 50  # only two motors
    assert [p.name for p in tmp_path.iterdir()] == ["spec.png"]  # no temporary file left


def test_png_without_motor_data_says_why_and_draws_no_lines(tmp_path):
    res = compute_spectrogram(two_motor_flight(with_motors=False))
    out = write_spectrogram_png(res, tmp_path / "sub" / "spec.png", axes=("gyro_x",), dpi=80)
    with Image.open(out) as img:
        assert img.size == (880, 296)
    assert colour_pixels(out, MOTOR_COLOURS[0]) < 50
    assert out.stat().st_size > 10_000


def test_png_overwrites_atomically_and_checks_axes(tmp_path):
    res = compute_spectrogram(two_motor_flight(), axes=["gyro_x"])
    target = tmp_path / "spec.png"
    target.write_bytes(b"old")
    write_spectrogram_png(res, target, f_max_hz=120.0, dpi=60)
    assert target.read_bytes()[:4] == b"\x89PNG"
    with pytest.raises(ValueError, match="accel_z"):
        write_spectrogram_png(res, tmp_path / "x.png", axes=("accel_z",))
    assert not (tmp_path / "x.png").exists()
