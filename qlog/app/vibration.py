"""Library entry points behind ``qlog spectrogram`` and ``qlog notch``."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from qlog.atomic import output_errors
from qlog.errors import MissingDataError
from qlog.export import exporter
from qlog.export.notch import NotchSettings
from qlog.flight import Flight, Imu, Motors
from qlog.vibration.notch_eval import NotchSignals, notch_analysis
from qlog.vibration.notch_result import NotchExport, NotchReport
from qlog.vibration.rotor_estimate import estimate_rotor_frequencies, with_estimated_motors
from qlog.vibration.spectrogram import SpectrogramReport, compute_spectrogram, score_spectrogram


def pick_motors(flight: Flight, motors: str = "motors") -> str:
    """The motors stream to take rotor speeds from: ``motors`` if it has RPM, else a stream that does."""
    m = flight.get(motors)
    if isinstance(m, Motors) and m.rpm is not None:
        return motors
    for name, s in flight.streams.items():
        if isinstance(s, Motors) and s.rpm is not None:
            return name
    return motors


def with_rotor_speeds(flight: Flight) -> Flight:
    """The flight with rotor speeds: as logged, else estimated from the IMU spectrum (issue noted).

    A flight with motor commands but no RPM gets the estimate of
    :func:`qlog.vibration.rotor_estimate.estimate_rotor_frequencies`; with no trackable lines the
    flight is returned with only the estimator's Issue saying why.
    """
    if any(isinstance(s, Motors) and s.rpm is not None for s in flight.streams.values()):
        return flight
    m = flight.get("motors")
    if m is None or m.command_norm is None or not flight.has("imu"):
        return flight
    return with_estimated_motors(flight, estimate_rotor_frequencies(flight))


def _rpm_note(flight: Flight) -> str | None:
    for i in flight.meta.issues:
        if i.kind in ("rpm_estimated", "rpm_estimate"):
            return i.message
    return None


def spectrogram(flight: Flight, axes: Sequence[str] | None = None, harmonics: int = 6,
                window_s: float | None = None, png: str | Path | None = None,
                stream: str = "imu", rerun: str | Path | None = None,
                recording_id: str | None = None) -> SpectrogramReport:
    """Spectrogram report of ``flight`` and optionally its PNG and Rerun part.

    Rotor lines come from the first motors stream with RPM; the report says which.
    """
    imu = flight.get(stream)
    if window_s is not None and imu is not None and len(imu) and window_s > imu.duration_s:
        # refused before the STFT allocates a window of that length
        raise MissingDataError(f"a {window_s:g} s spectrogram window is longer than IMU stream {stream!r} "
                               f"({imu.duration_s:.3g} s)")
    flight = with_rotor_speeds(flight)
    motors = pick_motors(flight)
    res = compute_spectrogram(flight, tuple(axes) if axes else None, harmonics, window_s, stream=stream,
                              motors=motors)
    out = dataclasses.replace(score_spectrogram(res), rpm_estimate=_rpm_note(flight))
    if png is not None:
        from qlog.viz.spectrogram_png import write_spectrogram_png
        out = dataclasses.replace(out, png=str(write_spectrogram_png(res, png)))
    if rerun is not None:
        from qlog.viz.rerun_log import new_recording, write_recording
        from qlog.viz.rerun_pipelines import log_spectrogram_result
        rec = log_spectrogram_result(new_recording(flight, recording_id), res)
        out = dataclasses.replace(out, rerun=str(write_recording(rerun, rec, append=True)["path"]))
    return out


def notch_settings(report: NotchReport, source: str = "") -> NotchSettings:
    """Firmware-independent :class:`~qlog.export.notch.NotchSettings` of a notch report.

    With ``optimize`` results present, the chosen Q and harmonic count are used.
    """
    s = report.settings
    harmonics = report.chosen_harmonics
    median_rpm = s.finite_median_rpm
    f1 = float(np.median(median_rpm)) / 60.0 if median_rpm else None
    static = tuple(k * s.static_rpm / 60.0 for k in range(1, harmonics + 1)) if s.static_rpm else ()
    mode = s.mode if static or s.mode == "dynamic" else "dynamic"
    return NotchSettings(fs_hz=s.fs_hz, q=report.chosen_q, harmonics=harmonics, n_motors=max(len(median_rpm), 1),
                         mode=mode, formula=s.formula, rpm_smoothing_tau_s=s.rpm_smoothing_s,
                         rotor_hz_median=f1, static_f0_hz=static, source=source)


def notch(flight: Flight, q: float = 5.0, harmonics: int = 6, formula: str = "px4",
          rpm_smoothing_s: float | None = None, mode: str = "both", optimize: bool = False,
          phase_budget_deg: float = 30.0, export: str | None = None, out: str | Path | None = None,
          source: str = "", rerun: str | Path | None = None, recording_id: str | None = None) -> NotchReport:
    """Notch design + evaluation report of ``flight``; optionally export the settings.

    ``export`` is one of px4, ardupilot, betaflight, json (file ``out``) or c (directory ``out``).
    """
    _require_vibration(flight)
    flight = with_rotor_speeds(flight)
    motors = pick_motors(flight)
    if motors != "motors":
        flight = flight.with_streams(motors=flight.streams[motors])
    analysis = notch_analysis(flight, q=q, harmonics=harmonics, formula=formula, rpm_smoothing_s=rpm_smoothing_s,
                              mode=mode, optimize=optimize, phase_budget_deg=phase_budget_deg)
    report = dataclasses.replace(analysis.report, motors_stream=motors, rpm_estimate=_rpm_note(flight))
    if export is not None:
        if out is None:
            raise ValueError("export needs an output path (out)")
        if not any(r > 0 for r in report.settings.finite_median_rpm):
            raise MissingDataError(f"{source or 'the flight'}: no rotor spins in the analysed window, so there is "
                                   f"no rotor frequency to export {export} notch settings for")
        settings = notch_settings(report, source)
        name = "notch_c" if export == "c" else ("notch_json" if export == "json" else export)
        with output_errors(out):
            files = exporter(name).export(settings, out, target=name)
        report = dataclasses.replace(report, exported=NotchExport(export, tuple(str(f) for f in files),
                                                                  settings.to_dict()))
    if rerun is not None:
        report = dataclasses.replace(report, rerun=_log_notch_rerun(flight, analysis.signals, rerun, recording_id))
    return report


def _require_vibration(flight: Flight, stream: str = "imu") -> None:
    """Refuse a notch design from an IMU that never moves: there is no vibration to remove or to measure.

    The gyro decides when it is logged (the firmware notches filter the gyro); else the accelerometer.
    """
    imu = flight.get(stream)
    if not isinstance(imu, Imu):
        return  # notch_analysis names the missing stream
    for a, label in ((imu.gyro_b_rad_s, "gyro"), (imu.accel_b_m_s2, "accelerometer")):
        if a is None or len(a) < 2:
            continue  # too short to say: notch_analysis counts the samples
        if np.any(np.ptp(a, axis=0) > 0):
            return
        what = "zero" if not np.any(a) else "constant"
        raise MissingDataError(f"the {label} of stream {stream!r} is {what} throughout "
                               f"({len(a)} samples): no vibration to design a notch from")


def _log_notch_rerun(flight: Flight, signals: NotchSignals, path: str | Path, recording_id: str | None) -> str:
    """Magnitude/phase of the evaluated bank at the median RPM, each formulation, into ``path``."""
    from qlog.signal.notch import notch_response
    from qlog.viz.rerun_log import new_recording, write_recording
    from qlog.viz.rerun_pipelines import log_notch_responses
    fs = signals.fs_hz
    freqs = np.linspace(1.0, 0.5 * fs - 1.0, 1024)
    mag, phase = {}, {}
    for form in ("px4", "betaflight"):
        sos = signals.median_banks[form]
        h = notch_response(sos, freqs, fs) if len(sos) else np.ones_like(freqs)
        mag[form] = 20 * np.log10(np.maximum(np.abs(h), 1e-12))
        phase[form] = np.degrees(np.unwrap(np.angle(h)))
    rec = log_notch_responses(new_recording(flight, recording_id), freqs, mag, phase)
    return str(write_recording(path, rec, append=True)["path"])
