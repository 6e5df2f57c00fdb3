"""notch_report on simulated flights with known vibration, a stale ESC, and a real PX4 ULog."""

from __future__ import annotations

import dataclasses
import itertools
import json

import numpy as np
import pytest

from qlog.errors import MissingDataError
from qlog.flight import Motors
from qlog.signal.notch import bank_metrics
from qlog.sim import simulate
from qlog.vibration.notch_eval import AXES, notch_analysis, notch_report


@pytest.fixture(scope="module")
def hover():
    return simulate("hover", duration_s=5, seed=1)


@pytest.fixture(scope="module")
def figure8():
    # commanded RPM lags the true rotor speed: the thesis smooths the commands before use
    return simulate("figure8", duration_s=8, seed=0, effects={"motor_lag": {"tau": 0.03}})


@pytest.fixture(scope="module")
def figure8_analysis(figure8):
    return notch_analysis(figure8.flight, q=5.0, harmonics=6, rpm_smoothing_s=0.03, optimize=True,
                          phase_budget_deg=30.0)


def _check_injected_lines(res, rep):
    vib = res.truth["vibration"]
    n_harm, n_mot = vib["harmonics"], res.flight.streams["motors_true"].rpm.shape[1]
    rows = {(r["motor"], r["harmonic"]): r for r in rep["harmonics"]}
    assert len(rows) == n_harm * n_mot
    true_rpm = np.median(res.flight.streams["motors_true"].rpm, axis=0)
    for m in range(1, n_mot + 1):
        for h in range(1, n_harm + 1):
            r = rows[(m, h)]
            # the report's line is the injected one (true rotor speed x harmonic)
            assert r["f_hz_median"] == pytest.approx(h * true_rpm[m - 1] / 60, rel=0.01)
            assert r["aliased"] == bool(h * true_rpm[m - 1] / 60 >= res.truth["rates_hz"]["imu"] / 2)
            assert r["attenuation_db"]["dynamic"] >= 20.0, (m, h, r["attenuation_db"])


def test_dynamic_notch_removes_every_injected_harmonic_hover(hover):
    rep = notch_report(hover.flight, q=5.0, harmonics=hover.truth["vibration"]["harmonics"], firmware=())
    _check_injected_lines(hover, rep)
    assert set(rep["variance"]) == {"raw", "static", "dynamic"}
    for ax in AXES:
        assert rep["variance"]["dynamic"][ax] < rep["variance"]["raw"][ax]
    json.dumps(rep, allow_nan=False)


def test_dynamic_notch_figure8_and_ranking(figure8, figure8_analysis):
    rep = figure8_analysis.report.to_dict()
    _check_injected_lines(figure8, rep)
    var = rep["variance"]
    for ax in AXES:  # thesis Table A.2: raw > static > dynamic
        assert var["raw"][ax] > var["static"][ax] > var["dynamic"][ax], ax
    # RPM varies in a figure 8, so static is clearly worse than dynamic on the vibration-dominated axes
    for ax in AXES[3:]:
        assert var["static"][ax] > 10 * var["dynamic"][ax]
    # what remains after the dynamic notch is the true motion plus sensor noise (from the truth)
    st = figure8.states
    keep = figure8_analysis.signals.t_s
    i = np.searchsorted(st.t_s, keep)
    noise_gyro = figure8.truth["noise"]["gyro_std_rad_s"] ** 2
    resid = figure8_analysis.signals.filtered["dynamic"][:, :3] - st.rate_b_rad_s[i]
    assert np.all(np.var(resid[400:], axis=0) < 10 * noise_gyro)
    static_att = np.median([r["attenuation_db"]["static"] for r in rep["harmonics"]])
    dyn_att = np.median([r["attenuation_db"]["dynamic"] for r in rep["harmonics"]])
    assert dyn_att > static_att + 20


def test_report_sections(figure8_analysis):
    rep = figure8_analysis.report.to_dict()
    json.dumps(rep, allow_nan=False)
    ph = rep["phase_lag_deg"]["dynamic_at_median_rpm"]["phase_lag_deg"]
    assert 0 < ph["10"] < ph["30"] < ph["50"]  # the latency price grows with frequency
    cf = rep["complementary_filter"]
    # cleaner accelerometers earn a larger weight and a smaller predicted variance (thesis Table A.3)
    assert cf["raw"]["weight"] < cf["static"]["weight"] < cf["dynamic"]["weight"]
    assert cf["raw"]["predicted_variance"] > cf["static"]["predicted_variance"] > cf["dynamic"]["predicted_variance"]
    for k in cf:  # the optimal weight is optimal
        assert cf[k]["predicted_variance"] <= min(cf[k]["predicted_variance_at_weight_of"].values()) + 1e-18
    bank = rep["design_comparison"]["bank"]
    assert len(bank) == 6 and all("betaflight" in row for row in bank if not row["aliased"])
    sweep = rep["design_comparison"]["fixed_q_sweep"]
    widths = [r["betaflight"]["width_3db_hz"] / r["px4"]["width_3db_hz"] for r in sweep]
    assert widths[-1] < 0.15 < widths[0]  # Betaflight's form collapses towards Nyquist
    fw = rep["firmware"]
    assert set(fw) == {"px4", "betaflight", "ardupilot"}
    assert fw["betaflight"]["settings"]["rpm_filter_harmonics"] == 3  # Betaflight's maximum
    for name in fw:
        assert rep["variance"][name]["accel_x"] < rep["variance"]["raw"]["accel_x"]
    # Betaflight stops at 3 harmonics: harmonics 4-6 pass untouched
    assert all(r["attenuation_db"]["betaflight"] < 3 for r in rep["harmonics"] if r["harmonic"] > 3)


def test_optimize_returns_grid_and_choice_within_budget(figure8_analysis):
    opt = figure8_analysis.report.to_dict()["optimize"]
    assert len(opt["grid"]) == len(opt["q_grid"]) * len(opt["harmonics_grid"])
    choice = opt["choice"]
    assert choice is not None and abs(choice["phase_lag_deg"]) <= opt["budget"]["phase_lag_deg"]
    within = [g for g in opt["grid"] if abs(g["phase_lag_deg"]) <= opt["budget"]["phase_lag_deg"]]
    assert choice["residual_ratio"] == min(g["residual_ratio"] for g in within)
    # the trade-off is real: some grid point beats the choice on noise but breaks the budget
    assert any(g["residual_ratio"] < choice["residual_ratio"] for g in opt["grid"])
    for h in opt["harmonics_grid"]:  # at fixed harmonics a wider notch (lower Q) costs more phase
        lags = [g["phase_lag_deg"] for g in opt["grid"] if g["harmonics"] == h]
        assert lags == sorted(lags, reverse=True)


def test_spectrogram_after_each_motor(figure8_analysis):
    sig = figure8_analysis.signals
    v = [np.var(sig.after_motors(k)[400:, 3:], axis=0).sum() for k in range(sig.n_motors + 1)]
    assert all(a > b for a, b in itertools.pairwise(v))  # every motor's notches remove more (Fig. A.7)
    np.testing.assert_allclose(sig.after_motors(sig.n_motors), sig.filtered["dynamic"], atol=1e-9)


def test_stale_esc_is_reported_and_not_frozen(figure8):
    fl = figure8.flight
    m = fl.streams["motors"]
    rpm = m.rpm.copy()
    i = np.searchsorted(m.t_s, 3.0)
    rpm[i:, 1] = rpm[i, 1]  # ESC 2 stops reporting at t = 3 s
    broken = fl.with_streams(motors=Motors(m.t_s, rpm=rpm, attrs=m.attrs))
    an = notch_analysis(broken, rpm_smoothing_s=0.03, firmware=("px4", "betaflight", "ardupilot"))
    rep = an.report.to_dict()
    runs = rep["stale_esc"]["runs"]
    assert [r["motor"] for r in runs] == [2] and runs[0]["t_start_s"] == pytest.approx(3.0, abs=0.01)
    assert "frozen" in rep["firmware"]["betaflight"]["stale_behaviour"]
    # qlog's fallback keeps motor 2's notches much closer to its true line than frozen notches would
    sig = an.signals
    late = sig.t_s > 3.2
    true_hz = np.interp(sig.t_s, figure8.flight.streams["motors_true"].t_s,
                        figure8.flight.streams["motors_true"].rpm[:, 1]) / 60
    j = 1 * sig.harmonics  # motor 2, harmonic 1
    frozen_hz = sig.line_hz[np.argmax(sig.t_s >= 3.0), j]
    err_fallback = np.abs(sig.line_hz[late, j] - true_hz[late]).mean()
    err_frozen = np.abs(frozen_hz - true_hz[late]).mean()
    assert err_fallback < 0.5 * err_frozen
    # and the fallback still notches motor 2's harmonics hard
    rows = [r for r in rep["harmonics"] if r["motor"] == 2]
    assert all(r["attenuation_db"]["dynamic"] > 20 for r in rows)


def test_errors(figure8):
    fl = figure8.flight
    with pytest.raises(ValueError):
        notch_report(fl, formula="cheby")
    with pytest.raises(ValueError):
        notch_report(fl, mode="sometimes")
    with pytest.raises(MissingDataError):
        notch_report(fl.with_streams(motors=None, motors_true=None))
    with pytest.raises(MissingDataError):
        notch_report(fl.with_streams(imu=None))


def test_real_px4_sitl_ulog(real):
    from qlog.io import load
    fl = load(real("ulog/px4_sitl_quad_flight_sample_px4_events.ulg"))
    an = notch_analysis(fl, optimize=True)
    rep = an.report.to_dict()
    json.dumps(rep, allow_nan=False)
    s = rep["settings"]
    # SITL: 250 Hz IMU, esc_status RPM at 4 Hz, airborne segment only; lines from ~2850 RPM (47.5 Hz)
    assert s["fs_hz"] == pytest.approx(250.0, rel=1e-3) and s["rpm_source"] == "measured"
    assert 16.0 < s["window_s"][0] < s["window_s"][1] < 29.0
    assert all(2000 < r < 3500 for r in s["median_rpm"])
    rows = rep["harmonics"]
    assert len(rows) == 24 and all(r["aliased"] == (r["f_hz_median"] >= 125.0) for r in rows)
    assert any(r["aliased"] for r in rows) and "dynamic_unfolded" in rep["variance"]
    for v in rep["variance"].values():
        assert all(np.isfinite(list(v.values())))
    # the simulator injects no rotor vibration: notches barely change the data (|H| <= 1 keeps it
    # from growing) and the fundamental's band is motion, not a line
    for ax in AXES:
        assert rep["variance"]["dynamic"][ax] <= rep["variance"]["raw"][ax] * 1.001
    assert all(abs(r["attenuation_db"]["dynamic"]) < 3 for r in rows if r["harmonic"] == 1)
    # the flight's own filter (IMU_GYRO_CUTOFF 40 Hz, DNF off) replayed on sensor_combined vs vehicle_angular_velocity
    ob = rep["onboard_replay"]
    assert [st["stage"] for st in ob["stages"] if st["applied"]] == ["lowpass"]
    assert all(ax["correlation"] > 0.95 for ax in ob["axes"].values())
    assert rep["firmware"]["px4"]["settings_source"] == "qlog-equivalent of the design"  # DNF_EN = 0 in the log
    assert rep["optimize"]["choice"] is not None


def test_report_is_frozen_typed_and_its_json_keeps_the_keys(figure8_analysis):
    rep = figure8_analysis.report
    with pytest.raises(dataclasses.FrozenInstanceError):
        rep.notes = ()
    d = rep.to_dict()
    assert list(d) == ["schema_version", "settings", "variance", "harmonics", "phase_lag_deg", "complementary_filter",
                       "design_comparison", "stale_esc", "firmware", "notes", "optimize"]
    assert d["schema_version"] == 1
    assert d["settings"]["median_rpm"] == list(rep.settings.median_rpm)
    assert d["settings"]["window_s"] == list(rep.settings.window_s)
    assert [(h["motor"], h["harmonic"]) for h in d["harmonics"]] == [(h.motor, h.harmonic) for h in rep.harmonics]
    assert rep.optimize is not None and rep.optimize.choice is not None
    assert d["optimize"]["choice"] == dataclasses.asdict(rep.optimize.choice)
    json.dumps(d, allow_nan=False)


def test_the_median_rpm_bank_is_designed_once(figure8_analysis):
    # the bank whose phase lag the report gives is the one the Rerun view draws, in both forms
    rep, sig = figure8_analysis.report, figure8_analysis.signals
    assert set(sig.median_banks) == {"px4", "betaflight"}
    own = bank_metrics(sig.median_banks[rep.settings.formula], sig.fs_hz, (10.0, 30.0, 50.0))
    assert own == rep.phase_lag_deg["dynamic_at_median_rpm"]
    assert all(len(sos) == len(sig.median_banks["px4"]) for sos in sig.median_banks.values())


def test_notch_settings_come_from_the_typed_report(figure8_analysis):
    from qlog.app.vibration import notch_settings
    rep = figure8_analysis.report
    choice = rep.optimize.choice
    s = notch_settings(rep, source="figure8")
    assert (s.q, s.harmonics) == (choice.q, choice.harmonics)
    assert s.fs_hz == rep.settings.fs_hz and s.source == "figure8" and s.mode == "both"
    assert s.n_motors == len(rep.settings.median_rpm) and s.formula == rep.settings.formula
    assert s.rotor_hz_median == pytest.approx(np.median(rep.settings.median_rpm) / 60.0)
    assert s.static_f0_hz == pytest.approx([k * rep.settings.static_rpm / 60.0 for k in range(1, choice.harmonics + 1)])
    assert s.rpm_smoothing_tau_s == pytest.approx(0.03)
    plain = notch_settings(dataclasses.replace(rep, optimize=None))
    assert (plain.q, plain.harmonics) == (rep.settings.q, rep.settings.harmonics)
