"""What qlog gap must NOT do: name effects that are not there, let turbulence hide or fake one,
or give a confident wrong value for a parameter the flight barely excites."""

from functools import cache

import numpy as np
import pytest

from qlog.app.render import gap_text
from qlog.gap import run_gap
from qlog.sim import simulate

TURBULENCE = {"accel_std_m_s2": 0.3, "ang_accel_std_rad_s2": 3.0, "tau_s": 0.3}
MILD = {"accel_std_m_s2": 0.15, "ang_accel_std_rad_s2": 1.5, "tau_s": 0.3}

CASES = {
    "clean_figure8": ("figure8", {}, None, 15.0),
    "clean_yaw_sweep": ("yaw_sweep", {}, None, 15.0),
    "clean_dash": ("dash", {}, None, 15.0),
    "turbulent_figure8": ("figure8", {}, TURBULENCE, 15.0),
    "turbulent_drag": ("figure8", {"linear_drag": {"d": [0.4, 0.4, 0.1]}}, MILD, 20.0),
    "weak_drag": ("figure8", {"linear_drag": {"d": [0.05, 0.05, 0.0]}}, None, 15.0),
    "drag_on_dash": ("dash", {"linear_drag": {"d": [0.4, 0.4, 0.1]}}, None, 15.0),
    "drag_without_motion": ("yaw_sweep", {"quadratic_drag": {"c": [0.05, 0.05, 0.05]}}, None, 15.0),
}


@cache
def case(key):
    scenario, effects, turbulence, duration = CASES[key]
    res = simulate(scenario, effects=effects, duration_s=duration, imu_rate_hz=1000, seed=23, turbulence=turbulence)
    return res, run_gap(res.flight, res.vehicle)


def names(rep):
    return [e.name for e in rep.effects]


@pytest.mark.parametrize("key", ["clean_figure8", "clean_yaw_sweep", "clean_dash"])
def test_flight_without_hidden_effect_names_none(key):
    _, rep = case(key)
    assert rep.effects == (), gap_text(rep.to_dict())
    d = rep.to_dict()
    assert d["gap"]["translational"]["after"] == d["gap"]["translational"]["before"]
    assert d["unexplained"]["rotational"] == "noise-like"


def test_turbulence_is_not_named():
    _, rep = case("turbulent_figure8")
    assert rep.effects == (), gap_text(rep.to_dict())
    assert rep.unexplained["translational"] == "structured"


def test_turbulence_does_not_hide_a_real_effect():
    _, rep = case("turbulent_drag")
    assert names(rep) == ["linear_drag"], gap_text(rep.to_dict())
    e = rep.effects[0]
    fit, ci = np.array(e.parameters["d"]), np.array(e.ci95["d"])
    assert np.all(np.abs(fit[:2] - 0.4) <= 0.08)
    assert abs(fit[2] - 0.1) <= max(2.0 * ci[2], 0.03)
    assert e.gap_after <= 0.5 * e.gap_before


def test_weak_effect_is_named_correctly_or_not_at_all():
    _, rep = case("weak_drag")
    assert names(rep) in ([], ["linear_drag"]), gap_text(rep.to_dict())
    if rep.effects:
        d = np.array(rep.effects[0].parameters["d"])
        assert np.all(np.abs(d - [0.05, 0.05, 0.0]) <= np.maximum(np.array(rep.effects[0].ci95["d"]), 0.02))


def test_barely_excited_component_gets_an_honest_interval():
    """The dash flies along world x only: the body-z drag hardly shows (no climb)."""
    _, rep = case("drag_on_dash")
    assert names(rep) == ["linear_drag"], gap_text(rep.to_dict())
    e = rep.effects[0]
    fit, ci = np.array(e.parameters["d"]), np.array(e.ci95["d"])
    truth = np.array([0.4, 0.4, 0.1])
    assert abs(fit[0] - 0.4) <= 0.08
    for k in range(3):  # never a confident wrong value: accurate, or honestly wide and flagged
        confident = ci[k] < 0.05  # the catalog resolution of d
        if confident:
            assert abs(fit[k] - truth[k]) <= max(0.2 * truth[k], 2.0 * ci[k]), (k, fit, ci)
        else:
            assert f"linear_drag.d[{'xyz'[k]}]" in e.weak_components, (k, fit, ci, e.weak_components)
    assert e.weak_components == ("linear_drag.d[y]",)


def test_unexcited_effect_is_reported_not_identifiable_with_a_manoeuvre():
    _, rep = case("drag_without_motion")
    assert "quadratic_drag" not in names(rep)
    assert rep.effects == (), gap_text(rep.to_dict())
    assert "quadratic_drag" in rep.not_identifiable and "linear_drag" in rep.not_identifiable
    why = rep.to_dict()["not_identifiable_why"]["quadratic_drag"]
    assert "faster than 5 m/s" in why
