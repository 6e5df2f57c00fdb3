"""Flights that are valid but say nothing: all zero, constant, rotors that never spin, a handful of samples.

Each command gives an honest result or one line saying what is missing; never a traceback.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from qlog.cli import main
from qlog.flight import Flight
from qlog.gap.stats import autocorrelation, integrated_time, ljung_box
from qlog.io import load
from qlog.io.store import save_flight
from qlog.signal.notch_bands import BandPower, complementary_table, complementary_variance

SAMPLES = Path(__file__).resolve().parents[1] / "sample_logs"
VEHICLE = SAMPLES / "figure8_drag" / "vehicle.toml"


def _arrays(s):
    return {f.name: getattr(s, f.name) for f in dataclasses.fields(s)
            if f.name not in ("t_s", "attrs") and isinstance(getattr(s, f.name), np.ndarray)}


def _flat(s, constant: bool = False):
    """The stream with every array zero (or held at its first value); attitudes the identity."""
    out = {}
    for name, v in _arrays(s).items():
        if name.startswith("q_"):
            out[name] = np.tile([1.0, 0.0, 0.0, 0.0], (len(v), 1))
        else:
            out[name] = np.broadcast_to(v[0], v.shape).copy() if constant else np.zeros_like(v)
    return dataclasses.replace(s, **out)


def _head(s, n: int):
    return dataclasses.replace(s, t_s=s.t_s[:n], **{k: v[:n] for k, v in _arrays(s).items()})


@pytest.fixture(scope="module")
def flights(tmp_path_factory) -> dict[str, Path]:
    base = load(SAMPLES / "figure8_drag" / "flight.qlog").window(0.0, 6.0)
    meta = dataclasses.replace(base.meta, segments=(), issues=())
    make = {
        "zero": lambda k, s: _flat(s),
        "constant": lambda k, s: _flat(s, constant=True),
        "still_rotors": lambda k, s: _flat(s) if s.kind == "motors" else s,
        "zero_imu": lambda k, s: _flat(s) if s.kind == "imu" else s,
        "one_sample": lambda k, s: _head(s, 1),
        "ten_samples": lambda k, s: _head(s, 10),
    }
    d = tmp_path_factory.mktemp("degenerate")
    out = {}
    for name, fn in make.items():
        out[name] = save_flight(Flight(meta, {k: fn(k, s) for k, s in base.streams.items()}), d / f"{name}.qlog")
    return out


def run(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def one_line(r, code: int) -> str:
    assert r.exit_code == code, (r.exit_code, r.output)
    assert "Traceback" not in r.output and "Warning" not in r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("qlog: error: "), r.stderr
    return lines[0]


@pytest.mark.parametrize("name,what", [("zero", "is zero throughout"), ("zero_imu", "is zero throughout"),
                                       ("constant", "is constant throughout")])
def test_notch_refuses_an_imu_that_never_moves(flights, tmp_path, name, what):
    line = one_line(run("notch", flights[name], "--vehicle", VEHICLE, "--export", "px4", "-o", tmp_path / "n"), 1)
    assert "gyro" in line and what in line and "no vibration to design a notch from" in line
    assert not (tmp_path / "n").exists()


def test_notch_with_still_rotors_reports_but_does_not_export(flights, tmp_path):
    r = run("notch", flights["still_rotors"], "--vehicle", VEHICLE)
    assert r.exit_code == 0, r.output
    assert "attenuation unavailable because there is no energy" in r.stderr and "nan" not in r.stderr
    assert "no motor spins in the window" in r.stderr
    line = one_line(run("notch", flights["still_rotors"], "--vehicle", VEHICLE, "--export", "px4",
                        "-o", tmp_path / "n.params"), 1)
    assert "no rotor spins" in line and not (tmp_path / "n.params").exists()


@pytest.mark.parametrize("name,what", [("zero", "the rotors never spin"), ("still_rotors", "the rotors never spin"),
                                       ("one_sample", "at most 1 samples per stream"),
                                       ("ten_samples", "at most 10 samples per stream")])
@pytest.mark.parametrize("target", ["accel", "angular"])
def test_fit_refuses_a_flight_with_nothing_to_fit(flights, name, what, target):
    line = one_line(run("fit", flights[name], "--vehicle", VEHICLE, "--model", "linear", "--target", target), 1)
    assert what in line


def test_gap_on_an_all_zero_flight_names_nothing(flights):
    r = run("gap", flights["zero"], "--vehicle", VEHICLE, "--json")
    assert r.exit_code == 0, r.output
    assert "Traceback" not in r.output and '"effects": []' in r.stdout


@pytest.mark.parametrize("name", ["one_sample", "ten_samples"])
def test_short_flights_are_one_line_for_every_analysis(flights, name):
    for cmd in ("spectrogram", "notch", "gap"):
        one_line(run(cmd, flights[name], "--vehicle", VEHICLE), 1)


def test_gap_on_one_sample_says_too_few_samples_not_no_rotor_speeds(flights):
    line = one_line(run("gap", flights["one_sample"], "--vehicle", VEHICLE), 1)
    assert "1 samples" in line and "needs rotor speeds" not in line, line


@pytest.mark.parametrize("name", sorted(["zero", "constant", "one_sample"]))
def test_info_and_view_read_any_valid_flight(flights, tmp_path, name):
    r = run("info", flights[name])
    assert r.exit_code == 0 and "Traceback" not in r.output, r.output
    r = run("view", flights[name], "-o", tmp_path / "v.rrd")
    assert r.exit_code == 0 and (tmp_path / "v.rrd").stat().st_size > 0, r.output


def test_spectrogram_of_a_zero_flight_says_why_lines_are_missing(flights):
    r = run("spectrogram", flights["zero"], "--vehicle", VEHICLE)
    assert r.exit_code == 0, r.output
    assert "rotor lines unavailable because no rotor spins" in r.stderr
    assert "because unavailable" not in r.stderr


def test_statistics_of_a_constant_series():
    rho = autocorrelation(np.zeros(50), 10)
    assert rho.tolist() == [1.0] + [0.0] * 10
    assert integrated_time(np.full(40, 3.0)) == 1.0
    assert ljung_box(np.zeros(100), 10) == (0.0, 1.0)
    assert ljung_box(np.zeros(3), 10) == (0.0, 1.0)


def test_complementary_filter_table_without_gravity_or_gyro_noise():
    zeros = np.zeros((100, 3))
    assert complementary_table({"raw": (zeros, zeros)}, 250.0) == {}
    noisy = np.random.default_rng(3).normal(size=(100, 3)) + [0.0, 0.0, 9.81]
    table = complementary_table({"raw": (noisy, zeros)}, 250.0)["raw"]  # a noiseless gyro: trust it alone
    assert table["weight"] == 0.0 and table["predicted_variance"] == 0.0
    assert complementary_variance(0.0, 1.0, 1e-6) == math.inf


@pytest.mark.parametrize("n", [24, 64, 100, 200, 700, 1000])
def test_band_power_of_short_signals(n):
    x = np.random.default_rng(n).normal(size=(n, 2))
    bp = BandPower(x, 2000.0, np.ones(2))
    lo, _, ok = bp.bins(np.full(n, 150.0), 10.0)
    assert len(lo) >= 1 and ok.all() and bp.line_energy(np.full(n, 150.0), 10.0) > 0
    with pytest.raises(ValueError, match="band powers need >= 24"):
        BandPower(x[:20], 2000.0, np.ones(2))
