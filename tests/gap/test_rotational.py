"""qlog gap on flights hiding a rotational, rotor or accelerometer effect."""

from dataclasses import replace
from functools import cache

import numpy as np
import pytest

from qlog.app.render import gap_text
from qlog.gap import run_gap
from qlog.sim import default_vehicle, simulate

LAGGED = replace(default_vehicle(), time_constant_s=0.03)
"""A nominal vehicle with a known rotor lag (rotor_inertia needs rotors that do not jump)."""

CASES = {
    "torque_bias": ("figure8", {"torque_bias": {"torque": [0.002, -0.003, 0.001]}}, None),
    "inertia_error": ("figure8", {"inertia_error": {"scale": [1.3, 0.8, 1.2]}}, None),
    "motor_lag": ("yaw_steps", {"motor_lag": {"tau": 0.03}}, None),
    "rotor_inertia": ("yaw_steps", {"rotor_inertia": {"inertia": 5e-5}}, LAGGED),
    "lag_and_rotor_inertia": ("yaw_steps", {"motor_lag": {"tau": 0.04}, "rotor_inertia": {"inertia": 5e-5}}, None),
    "imu_offset": ("figure8", {"imu_offset": {"position": [0.05, -0.04, 0.06]}}, None),
}


@cache
def case(key):
    scenario, effects, vehicle = CASES[key]
    res = simulate(scenario, vehicle=vehicle, effects=effects, duration_s=15.0, imu_rate_hz=1000, seed=5)
    return res, run_gap(res.flight, res.vehicle)


def names(rep):
    return [e.name for e in rep.effects]


def effect(rep, name):
    return next(e for e in rep.effects if e.name == name)


@pytest.mark.parametrize("key", list(CASES))
def test_hidden_effect_is_named_fitted_and_closes_its_gap(key):
    res, rep = case(key)
    truth = res.truth["effects"]
    assert sorted(names(rep)) == sorted(truth), gap_text(rep.to_dict())
    for name, params in truth.items():
        e = effect(rep, name)
        for p, v in params.items():
            fit, true = np.ravel(e.parameters[p]), np.ravel(v)
            assert np.all(np.abs(fit - true) <= 0.2 * np.abs(true)), (name, p, fit, true)
        assert e.gap_after <= 0.5 * e.gap_before, (name, e.channel, e.gap_before, e.gap_after)


def test_channels_follow_the_physics():
    assert effect(case("torque_bias")[1], "torque_bias").channel == "rotational"
    assert effect(case("imu_offset")[1], "imu_offset").channel == "specific_force"
    lag = effect(case("motor_lag")[1], "motor_lag")
    assert lag.channel == "rotational"
    assert set(lag.gaps) == {"translational", "specific_force", "rotational"}


def test_motor_lag_and_rotor_inertia_are_told_apart():
    """Alone, each look-alike is named and the other is not (their yaw signatures have opposite signs)."""
    assert names(case("motor_lag")[1]) == ["motor_lag"]
    assert names(case("rotor_inertia")[1]) == ["rotor_inertia"]


def test_ladder_of_two_effects_closes_the_rotational_gap_step_by_step():
    _, rep = case("lag_and_rotor_inertia")
    lad = rep.to_dict()["ladder"]
    assert [len(r["model"]) for r in lad] == [0, 1, 2]
    rot = [r["gap"]["rotational"] for r in lad]
    assert rot[0] > rot[1] > rot[2]
    assert lad[-1]["closed_pct"]["rotational"] > 80


def test_parameter_intervals_are_positive_and_cover_truth():
    _, rep = case("inertia_error")
    e = effect(rep, "inertia_error")
    ci = np.array(e.ci95["scale"])
    assert np.all(ci > 0)
    assert np.all(np.abs(np.array(e.parameters["scale"]) - [1.3, 0.8, 1.2]) < 3 * ci + 0.01)
