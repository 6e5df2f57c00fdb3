"""qlog gap on flights hiding a translational effect (odometry + accelerometer channels)."""

from functools import cache

import numpy as np
import pytest

from qlog.app.render import gap_text
from qlog.gap import run_gap
from qlog.sim import simulate

CASES = {
    "linear_drag": ("figure8", {"linear_drag": {"d": [0.4, 0.4, 0.1]}}, 15.0),
    "quadratic_drag": ("fast_figure8", {"quadratic_drag": {"c": [0.05, 0.05, 0.05]}}, 15.0),
    "linear_fast": ("fast_figure8", {"linear_drag": {"d": [0.3, 0.3, 0.1]}}, 15.0),
    "force_bias": ("figure8", {"force_bias": {"accel": [0.3, -0.2, 0.5]}}, 15.0),
    "force_bias_z": ("figure8", {"force_bias": {"accel": [0.0, 0.0, 0.4]}}, 15.0),
    "thrust_scale": ("figure8", {"thrust_scale": {"scale": 0.9}}, 15.0),
    "time_offset": ("figure8", {"time_offset": {"delay": 0.06}}, 20.0),
    "hover_bias_z": ("hover", {"force_bias": {"accel": [0.0, 0.0, 0.4]}}, 12.0),
    "time_offset_quiet": ("figure8", {"time_offset": {"delay": 0.04}}, 15.0),
}
QUIET = {"time_offset_quiet"}
"""Flights without sensor noise (vibration kept): a time offset's residual is a third of the
odometry noise, so only there can its channel gap halve."""


@cache
def case(key):
    scenario, effects, duration = CASES[key]
    res = simulate(scenario, effects=effects, duration_s=duration, imu_rate_hz=1000, seed=11, noise=key not in QUIET)
    return res, run_gap(res.flight, res.vehicle)


def names(rep):
    return [e.name for e in rep.effects]


def effect(rep, name):
    return next(e for e in rep.effects if e.name == name)


def assert_recovered(rep, truth, rel=0.2, atol=0.03):
    """Named exactly the truth's effects; every component within rel (or atol near zero); gap halves."""
    assert sorted(names(rep)) == sorted(truth), gap_text(rep.to_dict())
    for name, params in truth.items():
        e = effect(rep, name)
        for p, v in params.items():
            fit, true = np.ravel(e.parameters[p]), np.ravel(v)
            assert np.all(np.abs(fit - true) <= np.maximum(rel * np.abs(true), atol)), (name, p, fit, true)
        assert e.gap_after <= 0.5 * e.gap_before, (name, e.channel, e.gap_before, e.gap_after)


@pytest.mark.parametrize("key", ["linear_drag", "quadratic_drag", "force_bias", "thrust_scale"])
def test_hidden_translational_effect_is_named_and_fitted(key):
    res, rep = case(key)
    assert_recovered(rep, res.truth["effects"])
    e = rep.effects[0]
    assert e.channel == "translational"
    assert rep.gap["translational"].after < 0.5 * rep.gap["translational"].before


def test_drag_interval_covers_truth_and_is_tight():
    _, rep = case("linear_drag")
    e = effect(rep, "linear_drag")
    fit, ci = np.array(e.parameters["d"]), np.array(e.ci95["d"])
    assert np.all(ci > 0) and np.all(ci < 0.05)
    assert np.all(np.abs(fit - [0.4, 0.4, 0.1]) < 3 * ci + 0.01)


def test_linear_vs_quadratic_drag_told_apart_on_held_out_data():
    _, lin = case("linear_fast")
    _, quad = case("quadratic_drag")
    assert names(lin) == ["linear_drag"]
    assert names(quad) == ["quadratic_drag"]
    rounds = lin.to_dict()["selection"]["rounds"][0]["candidates"]
    assert rounds["linear_drag"]["heldout_gain"] > rounds["quadratic_drag"]["heldout_gain"]


def test_vertical_force_bias_is_not_mistaken_for_thrust_scale():
    _, rep = case("force_bias_z")
    assert names(rep) == ["force_bias"]
    assert abs(effect(rep, "force_bias").parameters["accel"][2] - 0.4) < 0.04


def test_look_alikes_in_hover_are_not_named_wrongly():
    """In hover thrust is constant: thrust_scale and a vertical force_bias predict the same data."""
    _, rep = case("hover_bias_z")
    assert "thrust_scale" not in names(rep)
    assert names(rep) in ([], ["force_bias"])
    if not rep.effects:
        assert rep.to_dict()["ambiguous"], gap_text(rep.to_dict())


def test_time_offset_between_odometry_and_imu():
    """With realistic odometry noise: named and within 20%; its channel gap shrinks a little."""
    _, rep = case("time_offset")
    assert names(rep) == ["time_offset"]
    e = effect(rep, "time_offset")
    assert abs(e.parameters["delay"] - 0.06) <= 0.012
    assert e.ci95["delay"] < 0.03
    assert e.gap_after < e.gap_before


def test_time_offset_without_sensor_noise_closes_its_gap():
    res, rep = case("time_offset_quiet")
    assert_recovered(rep, res.truth["effects"], atol=0.0)


def test_open_loop_drift_shrinks_with_the_fitted_drag():
    _, rep = case("linear_drag")
    ol = rep.to_dict()["open_loop"]
    assert ol["heldout"] and ol["before"]["windows"] >= 3
    assert ol["after"]["pos_m_median"] < 0.5 * ol["before"]["pos_m_median"]
