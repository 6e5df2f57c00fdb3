"""Building blocks of qlog gap: split, bin means, rotor lag integrals, statistics, the effect library."""

import math

import numpy as np
import pytest

from qlog.dynamics import lag_rotor_rpm
from qlog.effects import EFFECTS, parse_effect_arg, validate_effect
from qlog.effects.rotor import lagged_bin_means
from qlog.errors import MissingDataError
from qlog.flight import Flight, FlightMeta
from qlog.gap import run_gap
from qlog.gap.model import GapModel, ParamLayout
from qlog.gap.residuals import block_mean, prepare_channels
from qlog.gap.select import blocked_split
from qlog.gap.stats import heldout_gain, integrated_time, ljung_box
from qlog.sim import default_vehicle, simulate


def test_blocked_split_is_contiguous_spread_and_guarded():
    t = np.arange(0, 30, 0.02)
    mask = (t > 1) & (t < 29)
    sp = blocked_split(t, mask, 0.3, guard_s=0.3)
    assert not np.any(sp.train & sp.test)
    assert not np.any((sp.train | sp.test) & ~mask)
    assert 0.25 < sp.test.sum() / (sp.train.sum() + sp.test.sum()) < 0.35
    held = [b for b in sp.blocks if b[2]]
    assert len(held) >= 3 and held[0][0] < 10 < held[-1][0]  # spread, not just the tail
    for a, b, h in sp.blocks[1:]:
        near = np.abs(t - a) < 0.3
        if h != sp.blocks[sp.blocks.index((a, b, h)) - 1][2]:
            assert not np.any((sp.train | sp.test) & near)
    with pytest.raises(ValueError):
        blocked_split(t, mask, 0.9)


def test_block_mean_is_the_exact_bin_average():
    t = np.sort(np.random.default_rng(0).uniform(0, 1, 400))
    x = np.column_stack([3 * t + 1, np.ones_like(t)])
    g = np.linspace(0.1, 0.9, 41)
    out = block_mean(t, x, g)
    assert np.allclose(out[:, 0], 3 * g + 1, atol=1e-12)  # linear signal: bin mean = centre value
    ts, xs, g2 = np.array([0.0, 0.5, 1.0]), np.array([0.0, 1.0, 2.0]), np.array([0.5, 0.75])
    # bin [0.375, 0.625): a zero-order hold is 0 before 0.5 and 1 after; the linear interpolant is the ramp 2t
    assert np.isclose(block_mean(ts, xs, g2, hold=True)[0], 0.5)
    assert np.isclose(block_mean(ts, xs, g2)[0], 1.0)


def test_lagged_bin_means_match_a_fine_simulation_of_the_lag():
    v = default_vehicle()
    rng = np.random.default_rng(1)
    t = np.arange(0, 2, 0.001)
    cmd = v.hover_rpm + rng.normal(0, 300, (t.size, 4)).cumsum(axis=0) * 0.05
    g = np.arange(0.2, 1.8, 0.005)
    f, _ = lagged_bin_means(t, cmd, 0.03, v, g)
    tf = np.arange(0, 2, 1e-5)
    k = np.clip(np.searchsorted(t, tf, side="right") - 1, 0, None)
    rf = lag_rotor_rpm(tf, cmd[k], 0.03)
    ref = block_mean(tf, v.rotor_force_n(rf), g)
    assert np.abs(f - ref).max() < 1e-6 * np.abs(ref).max()
    f0, _ = lagged_bin_means(t, cmd, 0.0, v, g)
    assert np.allclose(f0, block_mean(t, v.rotor_force_n(cmd), g, hold=True), atol=1e-9)


def test_heldout_gain_rejects_noise_fits_and_accepts_signal():
    rng = np.random.default_rng(2)
    n = 2000
    noise = np.cumsum(rng.normal(size=(n, 1)), axis=0) * 0.05  # strongly coloured
    noise -= noise.mean()
    junk = 0.3 * rng.normal(size=(n, 1))
    z_junk, gain = heldout_gain(noise, noise - junk, np.ones(1))
    assert z_junk < 3 and gain < 0
    signal = np.sin(np.arange(n)[:, None] / 40.0)
    z_sig, _ = heldout_gain(signal + 0.1 * noise, 0.1 * noise, np.ones(1))
    assert z_sig > 10


def test_integrated_time_of_ar1_and_ljung_box():
    rng = np.random.default_rng(3)
    phi = 0.9
    x = np.zeros(20000)
    e = rng.normal(size=x.size)
    for i in range(1, x.size):
        x[i] = phi * x[i - 1] + e[i]
    assert abs(integrated_time(x) - (1 + phi) / (1 - phi)) < 3.0
    assert integrated_time(e) < 1.3
    assert ljung_box(e)[1] > 0.001 and ljung_box(x)[1] < 1e-6


def test_param_layout_round_trip_and_catalog_hooks():
    lay = ParamLayout(["linear_drag", "motor_lag", "thrust_scale"], tau0_s=0.02)
    assert len(lay) == 5
    assert lay.null.tolist() == [0, 0, 0, 0.02, 1.0]
    th = np.array([0.1, 0.2, 0.3, 0.04, 0.9])
    assert lay.to_effects(th) == {"linear_drag": {"d": [0.1, 0.2, 0.3]}, "motor_lag": {"tau": 0.04},
                                  "thrust_scale": {"scale": 0.9}}
    assert np.allclose(lay.from_effects(lay.to_effects(th)), th)
    for spec in EFFECTS.values():
        assert spec.module.__name__.startswith("qlog.effects.")
        assert set(spec.bounds) == set(spec.params) == set(spec.resolution) == set(spec.null)
        assert spec.reveal
    assert parse_effect_arg("linear_drag:d=0.4,0.4,0.1") == ("linear_drag", {"d": [0.4, 0.4, 0.1]})
    with pytest.raises(ValueError):
        validate_effect("motor_lag", {"tau": -0.01})


def test_model_reproduces_a_noise_free_truth_with_every_effect():
    effects = {"linear_drag": {"d": [0.3, 0.2, 0.1]}, "quadratic_drag": {"c": [0.02, 0.03, 0.01]},
               "force_bias": {"accel": [0.1, -0.1, 0.2]}, "thrust_scale": {"scale": 0.95},
               "motor_lag": {"tau": 0.03}, "rotor_inertia": {"inertia": 4e-5},
               "inertia_error": {"scale": [1.2, 0.9, 1.1]}, "torque_bias": {"torque": [0.001, -0.002, 0.001]},
               "imu_offset": {"position": [0.03, -0.02, 0.01]}, "time_offset": {"delay": 0.02}}
    res = simulate("figure8", effects=effects, duration_s=8.0, imu_rate_hz=1000, vibration=False, noise=False)
    prep = prepare_channels(res.flight, res.vehicle, 0.0)
    pred = GapModel(prep).predict(effects, 0.0)
    nominal = GapModel(prep).predict({}, 0.0)
    for ch in prep.channels:
        err = np.sqrt(np.mean((pred[ch] - prep.measured[ch])[prep.mask] ** 2))
        gap = np.sqrt(np.mean((nominal[ch] - prep.measured[ch])[prep.mask] ** 2))
        assert err < 0.01 * gap, (ch, err, gap)


def test_missing_streams_raise_missing_data_error():
    res = simulate("hover", duration_s=5.0, imu_rate_hz=500, vibration=False, noise=False)
    no_motors = res.flight.with_streams(motors=None)
    with pytest.raises(MissingDataError, match="rotor speeds"):
        run_gap(no_motors, res.vehicle)
    only_motors = Flight(FlightMeta(), {"motors": res.flight.motors})
    with pytest.raises(MissingDataError):
        run_gap(only_motors, res.vehicle)
    short = res.flight.window(0.0, 2.0)
    with pytest.raises(MissingDataError, match="overlap"):
        run_gap(short, res.vehicle)
    with pytest.raises(ValueError):
        run_gap(res.flight, res.vehicle, max_effects=-1)
    assert math.isfinite(run_gap(res.flight, res.vehicle, max_effects=0).gap["rotational"].before)
