import dataclasses
import json
import math

import numpy as np
import pytest

import qlog.io
from qlog.errors import MissingDataError
from qlog.export import export_c, load_model
from qlog.fit.pipeline import apply_model, fit_flights, split_masks
from qlog.fit.report import FitReport, SplitMetrics
from qlog.models import BayesianLinearRegression, SparseSpectrumGP
from qlog.sim import simulate
from qlog.viz.fit_png import write_fit_png

QUAD = {"quadratic_drag": {"c": [0.05, 0.05, 0.02]}}
LIN = {"linear_drag": {"d": [0.4, 0.4, 0.1]}}


@pytest.fixture(scope="module")
def fast8():
    """Up to 6.9 m/s: quadratic drag is visibly nonlinear (thesis Fig. 6.20 at 17 m/s)."""
    return simulate("fast_figure8", effects=QUAD, seed=0, imu_rate_hz=500)


@pytest.fixture(scope="module")
def fast8_other():
    return simulate("fast_figure8", effects=QUAD, seed=2, imu_rate_hz=500, duration_s=24)


@pytest.fixture(scope="module")
def fig8():
    """Up to 3.3 m/s with linear drag."""
    return simulate("figure8", effects=LIN, seed=0, imu_rate_hz=500)


@pytest.fixture(scope="module")
def fits(fast8):
    return {m: fit_flights(fast8.flight, fast8.vehicle, model=m) for m in ("linear", "ssgpr")}


def test_ssgpr_recovers_quadratic_drag_and_beats_linear(fits):
    # measured (sim seeds 0-3): SSGPR hold-out 3-D reduction 0.835-0.852, x 0.88-0.90;
    # linear 0.73 (x 0.765); residual x 0.11-0.13 vs 0.25 m/s^2
    s, lin = fits["ssgpr"].to_dict(), fits["linear"].to_dict()
    json.dumps(s, allow_nan=False)
    assert s["target"] == "accel" and s["model"] == "ssgpr" and s["features"] == ["v"]
    for key in ("rms_before", "rms_after"):
        assert len(s["holdout"][key]) == 3 and len(s["train"][key]) == 3
    assert s["holdout"]["reduction_norm"] >= 0.75
    assert s["holdout"]["reduction"][0] >= 0.8
    assert s["holdout"]["rms_after"][0] < 0.6 * lin["holdout"]["rms_after"][0]
    assert lin["holdout"]["reduction_norm"] < s["holdout"]["reduction_norm"] - 0.05
    assert s["hyperparameters"]["n_features"] == 50 and s["hyperparameters"]["sigma_n"] == 0.5
    assert s["train"]["label"].startswith("train")
    assert s["target_construction"]["source"] == "velocity"
    assert s["split"] == {"mode": "last", "holdout": 0.3, "block_s": None, "guard_s": 0.5,
                          "holdout_flights": []}


def test_linear_is_competitive_at_low_speed(fig8):
    # measured: both 0.81-0.82 hold-out 3-D reduction; linear residual within 2% of SSGPR's
    lin = fit_flights(fig8.flight, fig8.vehicle, model="linear").to_dict()["holdout"]
    gp = fit_flights(fig8.flight, fig8.vehicle, model="ssgpr").to_dict()["holdout"]
    assert lin["reduction_norm"] >= 0.75 and gp["reduction_norm"] >= 0.75
    assert lin["rms_after_norm"] <= 1.05 * gp["rms_after_norm"]


def test_observer_lags_while_the_model_anticipates(fits):
    # measured: observer 270-285 ms behind on x (design K_v/K_a + 1/gamma = 290 ms); SSGPR 50-75 ms
    b = fits["ssgpr"].to_dict()["baselines"]
    obs_lag, model_lag = b["observer"]["lag_ms"][0], b["model"]["lag_ms"][0]
    assert 200.0 < obs_lag < 400.0
    assert abs(model_lag) < 0.4 * obs_lag
    assert b["model"]["rms_error"][0] < 0.6 * b["observer"]["rms_error"][0]
    assert b["observer"]["kind"].startswith("acceleration disturbance observer")



def test_faster_observer_gains_lag_less(fast8, fits):
    fast = fit_flights(fast8.flight, fast8.vehicle, model="linear",
                       observer_gains={"k_v": 32.0, "k_a": 256.0, "gamma": 50.0}).to_dict()["baselines"]
    default = fits["linear"].to_dict()["baselines"]
    assert fast["observer"]["gains"]["k_a"] == [256.0] * 3
    assert 0 < fast["observer"]["lag_ms"][0] < 0.7 * default["observer"]["lag_ms"][0]


def test_optimised_ssgpr_is_calibrated(fast8):
    r = fit_flights(fast8.flight, fast8.vehicle, model="ssgpr", optimize=True).to_dict()
    c = r["calibration"]
    # measured: msse 1.5-1.8, 88-90% within 2 sigma (the target's noise is not quite white)
    assert r["hyperparameters"]["optimized"] and r["hyperparameters"]["n_starts"] == 4
    assert all(0.5 < m < 2.5 for m in c["msse"])
    assert all(w >= 0.8 for w in c["within_2sigma"])
    assert r["holdout"]["reduction_norm"] >= 0.75
    # the thesis's sigma_n = 0.5 (Table 6.3) is far wider than this log's noise: under-confident
    default = fit_flights(fast8.flight, fast8.vehicle, model="ssgpr").to_dict()["calibration"]
    assert all(m < 0.2 for m in default["msse"])


def test_angular_torque_bias_recovered_by_a_constant():
    tau = np.array([0.01, -0.008, 0.004])
    res = simulate("figure8", effects={"torque_bias": {"torque": tau.tolist()}}, seed=0, imu_rate_hz=1000,
                   duration_s=16)
    r = fit_flights(res.flight, res.vehicle, target="angular", model="linear", features=("const",)).to_dict()
    coef = np.ravel(r["hyperparameters"]["coef"])
    assert np.allclose(coef, tau / np.diag(res.vehicle.inertia_kg_m2), rtol=0.03)
    assert r["holdout"]["reduction_norm"] >= 0.7 and r["unit"] == "rad/s^2" and r["frame"] == "body"
    assert r["hyperparameters"]["fit_intercept"] is False
    assert r["baselines"]["observer"]["kind"].startswith("angular-acceleration")


def test_save_and_apply_to_another_flight(fits, fast8, fast8_other, tmp_path):
    path = fits["ssgpr"].save(tmp_path / "model.json")
    loaded = load_model(path)
    assert loaded.target["kind"] == "accel" and loaded.spec.quantities == ("v",)
    assert loaded.target["components"] == [f"accel_disturbance_w_{a}_m_s2" for a in "xyz"]
    assert {p.name for p in export_c(loaded, tmp_path / "c")} >= {"qlog_model.h", "qlog_model.c"}
    assert loaded.meta["fit"]["holdout"]["rms_after"] == fits["ssgpr"].to_dict()["holdout"]["rms_after"]
    out = apply_model(loaded, fast8_other.flight, fast8.vehicle).to_dict()
    # measured: 0.87 on the other flight (same vehicle and drag, another seed and length)
    assert out["all"]["reduction_norm"] >= 0.75
    assert out["flights"][0]["n"] == out["all"]["n"] > 1000
    json.dumps(out, allow_nan=False)


def test_several_flights_equal_the_pooled_fit(fast8, fast8_other):
    flights = [fast8.flight, fast8_other.flight]
    for model, cls in (("ssgpr", SparseSpectrumGP), ("linear", BayesianLinearRegression)):
        r = fit_flights(flights, fast8.vehicle, model=model, features=("v", "yaw"))
        X = np.vstack([T.features(r.spec)[m] for T, m in zip(r.targets, r.train)])
        y = np.vstack([T.y[m] for T, m in zip(r.targets, r.train)])
        params = r.model.get_params()
        pooled = cls(**params).fit(X, y)
        assert np.allclose(r.model.coef_, pooled.coef_, rtol=1e-8, atol=1e-10)
        d = r.to_dict()
        assert d["train"]["n"] == X.shape[0] == sum(f["n_train"] for f in d["flights"])
    held = fit_flights(flights, fast8.vehicle, model="linear", holdout_flights=[1]).to_dict()
    assert held["split"]["mode"] == "whole flights" and held["flights"][1]["n_train"] == 0
    assert held["holdout"]["n"] == held["flights"][1]["n_samples"]


def test_split_is_time_blocked():
    t = np.arange(0, 30, 0.01)
    tr, ho = split_masks(t, 0.3)
    assert ho.sum() == pytest.approx(0.3 * t.size, rel=0.01) and t[ho].min() >= 21.0 - 1e-9
    assert t[tr].max() < t[ho].min() - 0.5  # the guard
    tr, ho = split_masks(t, 0.25, "blocks", block_s=3.0)
    edges = np.flatnonzero(np.diff(ho.astype(int)))
    assert len(edges) >= 4 and not (tr & ho).any()
    starts = t[1:][np.diff(ho.astype(int)) == 1]
    assert np.allclose(np.diff(starts), 12.0)  # every 4th block of 3 s
    with pytest.raises(ValueError):
        split_masks(t, 1.0)


def test_missing_odometry_asks_for_velocity(fast8):
    with pytest.raises(MissingDataError, match="accel target needs odometry velocity") as e:
        fit_flights(fast8.flight.with_streams(odometry=None), fast8.vehicle)
    assert "imu(gyro_b_rad_s, accel_b_m_s2)" in str(e.value)  # what the flight has
    body = fit_flights(fast8.flight.with_streams(odometry=None), fast8.vehicle, features=("rpm",),
                       target_options={"frame": "body"}).to_dict()
    assert body["target_construction"]["source"] == "specific_force" and body["frame"] == "body"
    assert body["baselines"]["observer"] is None


def test_report_is_a_frozen_typed_record(fits, tmp_path):
    res = fits["ssgpr"]
    r = res.report
    assert isinstance(r, FitReport) and isinstance(r.holdout, SplitMetrics)
    with pytest.raises(dataclasses.FrozenInstanceError):
        r.model = "linear"
    d = res.to_dict()
    assert d["schema_version"] == 1 and list(d)[-2:] == ["baselines", "schema_version"]
    assert d["holdout"]["rms_after"] == list(r.holdout.rms_after) and d["train"]["label"] == r.train.label
    assert d["baselines"]["model"]["lag_ms"] == list(r.baselines.model_lag_ms)
    assert r.baselines.observer is not None and d["baselines"]["observer"]["kind"] == r.baselines.observer.kind
    d["holdout"]["rms_after"][0] = -1.0  # a copy: the record does not change
    assert r.holdout.rms_after[0] != -1.0
    # model.json carries the report itself (no schema_version inside its meta)
    meta = load_model(res.save(tmp_path / "m.json")).meta["fit"]
    assert meta == r.to_dict() and "schema_version" not in meta


def test_png_report(fits, tmp_path):
    p = write_fit_png(fits["ssgpr"], tmp_path / "fit.png")
    assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 20_000
    assert [q.name for q in tmp_path.iterdir()] == ["fit.png"]


def test_real_log_fit_beats_no_model(real):
    # PX4 FMUv3 outdoor flight: local position 9.6 Hz, actuator_controls thrust 9.6 Hz, no vehicle file.
    # Target: thrust_norm * k, k by least squares (hover thrust 0.352; MPC_THR_HOVER is the default 0.5).
    # Measured hold-out (last 30%, 91 samples): 3-D RMS 0.386 -> 0.249 m/s^2 with linear on (v, uz); on v
    # alone the hold-out gets worse (0.551): most of what is learnable is the thrust-command nonlinearity.
    f = qlog.io.load(real("ulog/px4_fmuv3_quad_flight_escrpm_esc_status_log.ulg"))
    r = fit_flights(f, None, model="linear", features=("v", "uz")).to_dict()
    h = r["holdout"]
    assert r["target_construction"]["source"] == "velocity"
    assert 0.25 < r["target_construction"]["hover_thrust"] < 0.5
    assert h["n"] > 60 and h["rms_after_norm"] < 0.8 * h["rms_before_norm"]
    assert math.isfinite(r["baselines"]["observer"]["rms_error"][2])


def test_real_sitl_log_fit_beats_no_model(real):
    # PX4 SITL: accel at 250 Hz, local position at 10 Hz, so the target comes from the specific force.
    # Measured hold-out (222 samples): 3-D RMS 0.061 -> 0.050 m/s^2 (hover thrust estimated 0.490).
    f = qlog.io.load(real("ulog/px4_sitl_quad_flight_sample_px4_events.ulg"))
    r = fit_flights(f, None, model="linear", features=("v",)).to_dict()
    assert r["target_construction"]["source"] == "specific_force"
    h = r["holdout"]
    assert h["n"] > 100 and h["rms_after_norm"] < 0.95 * h["rms_before_norm"]
