"""Flight-level spectrogram with rotor-harmonic lines: the library side of ``qlog spectrogram``.

::

    res = compute_spectrogram(flight)             # arrays for plotting
    report = score_spectrogram(res)               # SpectrogramReport (frozen; report.to_dict() is the JSON)
    report = spectrogram_report(flight)           # both in one call, as the JSON dict

Rotor frequencies come from the motors stream (frame-averaged RPM); any other source,
such as an estimate from the spectrum itself, enters through :func:`attach_lines`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from qlog.errors import MissingDataError
from qlog.flight import Flight, Motors
from qlog.signal.harmonic_scores import THRESHOLD_DB, score_lines, summarize_lines
from qlog.signal.harmonics import HarmonicLines, harmonic_lines, rotor_hz_of_frames
from qlog.signal.rpm_scale import RpmScaleCheck, check_rpm_scale
from qlog.signal.spectrum import Spectrogram, stamped_spectrogram

AXES = {"gyro_x": ("gyro_b_rad_s", 0, "rad/s"), "gyro_y": ("gyro_b_rad_s", 1, "rad/s"),
        "gyro_z": ("gyro_b_rad_s", 2, "rad/s"), "accel_x": ("accel_b_m_s2", 0, "m/s^2"),
        "accel_y": ("accel_b_m_s2", 1, "m/s^2"), "accel_z": ("accel_b_m_s2", 2, "m/s^2")}
"""Axis name -> (Imu field, column, unit)."""
RESOLUTION_HZ = 2.0
"""Default bin spacing: a 0.5 s window."""
MIN_SAMPLES = 64
"""The default window never holds fewer samples than this (slow IMU streams get longer windows)."""
MIN_FRAMES = 8
SCHEMA_VERSION = 1
"""Version of the JSON of :meth:`SpectrogramReport.to_dict`."""


@dataclass(frozen=True)
class SpectrogramResult:
    """Spectrogram of IMU axes with the predicted rotor-harmonic lines.

    Attributes
    ----------
    spectrogram : psd (A, T, F), one row per entry of ``axes``
    axes : axis names ("gyro_x", ...)
    units : unit of each axis ("rad/s", "m/s^2"); the PSD is unit^2/Hz
    stream : IMU stream name
    lines : predicted lines at the frames, or None
    lines_unavailable : why there are no lines (None when there are)
    motors : motors stream name used (None without)
    rpm_source : the motors stream's attrs["rpm_source"] or the label given to attach_lines
    rpm_scale : factor applied to the RPM before predicting lines
    """

    spectrogram: Spectrogram
    axes: tuple[str, ...]
    units: tuple[str, ...]
    stream: str
    lines: HarmonicLines | None
    lines_unavailable: str | None
    motors: str | None
    rpm_source: str | None
    rpm_scale: float = 1.0


def default_window_s(fs_hz: float, duration_s: float) -> float:
    """Window length giving ~2 Hz bins, at least 64 samples, and at least 8 frames at 75 % overlap."""
    w = max(1.0 / RESOLUTION_HZ, MIN_SAMPLES / fs_hz)
    fit = duration_s / (1.0 + 0.25 * (MIN_FRAMES - 1))
    return max(min(w, fit), 16.0 / fs_hz)


def compute_spectrogram(flight: Flight, axes: tuple[str, ...] | list[str] | None = None, harmonics: int = 6,
                        window_s: float | None = None, overlap: float = 0.75, stream: str = "imu",
                        motors: str = "motors", rpm_scale: float = 1.0) -> SpectrogramResult:
    """STFT of IMU axes plus each rotor's harmonic lines, time-aligned with the motors stream.

    Parameters
    ----------
    flight : any flight with an IMU stream
    axes : default every axis the stream has (gyro_x..z, accel_x..z)
    harmonics : harmonics per rotor
    window_s : STFT window, s (default :func:`default_window_s`)
    overlap : fraction of a window shared by consecutive frames
    stream, motors : stream names
    rpm_scale : multiply the RPM by this before predicting lines (to apply a detected factor)

    Raises
    ------
    MissingDataError
        No such IMU stream, a requested axis is absent, or the stream is too short.
    """
    imu = flight.get(stream)
    if imu is None or imu.kind != "imu":
        raise MissingDataError(f"the flight has no IMU stream {stream!r} "
                               f"(streams: {', '.join(flight.streams)})")
    present = [a for a, (fld, _, _) in AXES.items() if getattr(imu, fld) is not None]
    axes = tuple(present if axes is None else axes)
    for a in axes:
        if a not in AXES:
            raise ValueError(f"unknown axis {a!r}; expected one of {', '.join(AXES)}")
        if a not in present:
            raise MissingDataError(f"IMU stream {stream!r} has no {AXES[a][0]} for axis {a}")
    if len(imu) < 16:
        raise MissingDataError(f"IMU stream {stream!r} has {len(imu)} samples; a spectrogram needs >= 16")
    fs = imu.rate_hz
    w = default_window_s(fs, imu.duration_s) if window_s is None else float(window_s)
    x = np.stack([getattr(imu, AXES[a][0])[:, AXES[a][1]] for a in axes], axis=1)
    spec = stamped_spectrogram(imu.t_s, x, fs, w, overlap)
    if spec.t_s.size == 0:
        raise MissingDataError(f"IMU stream {stream!r} has no gap-free run of {w:.3g} s "
                               "for a spectrogram window")
    res = SpectrogramResult(spec, axes, tuple(AXES[a][2] for a in axes), stream, None, None, None, None,
                            float(rpm_scale))
    mot = flight.get(motors)
    if not isinstance(mot, Motors):
        return dataclasses.replace(res, lines_unavailable="unavailable because the flight has no motor data")
    if mot.rpm is None:
        return dataclasses.replace(res, motors=motors, lines_unavailable=(
            f"unavailable because motors stream {motors!r} has no RPM (only normalised commands)"))
    if len(mot) < 2:
        return dataclasses.replace(res, motors=motors, lines_unavailable=(
            f"unavailable because motors stream {motors!r} has {len(mot)} sample"))
    rotor, spread = rotor_hz_of_frames(mot.t_s, mot.rpm * rpm_scale, spec.t_span_s)
    res = dataclasses.replace(res, motors=motors)
    return attach_lines(res, rotor, f"motors:{mot.attrs.get('rpm_source', 'unknown')}", spread, harmonics)


def attach_lines(result: SpectrogramResult, rotor_hz: np.ndarray, source: str,
                 spread_hz: np.ndarray | None = None, harmonics: int = 6) -> SpectrogramResult:
    """A result with harmonic lines from rotor frequencies of any source.

    Parameters
    ----------
    result : from :func:`compute_spectrogram`
    rotor_hz : (T, M) rotor rotation frequency at the spectrogram's frames, Hz (NaN: unknown)
    source : provenance, e.g. "motors:measured" or "estimated:spectrum"
    spread_hz : (T, M) variation of rotor_hz within each frame, Hz
    harmonics : harmonics per rotor
    """
    s = result.spectrogram
    lines = harmonic_lines(s.t_s, rotor_hz, s.fs_hz, s.df_hz, harmonics, spread_hz, source=source)
    if not lines.spinning.any():
        return dataclasses.replace(result, lines=lines, rpm_source=source, lines_unavailable=(
            "unavailable because no rotor spins (or the motor data does not cover the IMU frames)"))
    return dataclasses.replace(result, lines=lines, rpm_source=source, lines_unavailable=None)


@dataclass(frozen=True)
class SpectrogramLines:
    """Where the rotor-harmonic lines came from, or why there are none (``report["lines"]``)."""

    available: bool
    source: str | None
    motors: str | None
    n_motors: int | None
    harmonics: int | None
    rpm_scale_applied: float
    spinning_frames: int
    unavailable: str | None

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class NoiseFloor:
    """Median background PSD of one axis and its density (None: no finite frame)."""

    psd: float | None
    density: float | None
    unit: str
    density_unit: str

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class AxisScore:
    """One IMU axis: its noise floor and the line tables of
    :func:`qlog.signal.harmonic_scores.summarize_lines` (empty without usable lines)."""

    axis: str
    unit: str
    frames: int
    noise_floor: NoiseFloor
    harmonics: tuple[Mapping[str, Any], ...] = ()
    groups: tuple[Mapping[str, Any], ...] = ()
    noise_carrying: tuple[Mapping[str, Any], ...] = ()
    rpm_scale: RpmScaleCheck | None = None

    def to_dict(self) -> dict[str, Any]:
        return {"unit": self.unit, "frames": self.frames, "noise_floor": self.noise_floor.to_dict(),
                "harmonics": [dict(r) for r in self.harmonics], "groups": [dict(g) for g in self.groups],
                "noise_carrying": [dict(c) for c in self.noise_carrying],
                "rpm_scale": None if self.rpm_scale is None else self.rpm_scale.to_dict()}


@dataclass(frozen=True)
class SpectrogramReport:
    """Scored spectrogram of ``qlog spectrogram``; :meth:`to_dict` is its JSON.

    Attributes
    ----------
    stream : IMU stream name
    fs_hz, window_s, overlap, resolution_hz : STFT rate (Hz), window (s), overlap fraction, bin spacing (Hz)
    frames : number of STFT frames
    t_range_s : first and last sample time covered, s (flight clock)
    threshold_db : level over the background at which a harmonic carries noise, dB
    lines : origin of the rotor lines
    rpm_scale : RPM scale check over all axes together (None without usable lines)
    axes : one score per analysed axis, in the order analysed
    rpm_estimate : why the rotor speeds are estimated (None when logged)
    png, rerun : files written by the caller, if any
    """

    stream: str
    fs_hz: float
    window_s: float
    overlap: float
    resolution_hz: float
    frames: int
    t_range_s: tuple[float, float]
    threshold_db: float
    lines: SpectrogramLines
    rpm_scale: RpmScaleCheck | None
    axes: tuple[AxisScore, ...]
    rpm_estimate: str | None = None
    png: str | None = None
    rerun: str | None = None

    def axis(self, name: str) -> AxisScore:
        """The score of axis ``name`` (KeyError if it was not analysed)."""
        for a in self.axes:
            if a.axis == name:
                return a
        raise KeyError(name)

    def to_dict(self) -> dict[str, Any]:
        """The JSON of ``qlog spectrogram --json`` (keys as before typed results, plus ``schema_version``)."""
        out: dict[str, Any] = {
            "schema_version": SCHEMA_VERSION,
            "stream": self.stream, "fs_hz": self.fs_hz, "window_s": self.window_s, "overlap": self.overlap,
            "resolution_hz": self.resolution_hz, "frames": self.frames, "t_range_s": list(self.t_range_s),
            "threshold_db": self.threshold_db, "lines": self.lines.to_dict(),
            "rpm_scale": None if self.rpm_scale is None else self.rpm_scale.to_dict(),
            "axes": {a.axis: a.to_dict() for a in self.axes},
        }
        for key in ("rpm_estimate", "png", "rerun"):
            if getattr(self, key) is not None:
                out[key] = getattr(self, key)
        return out


def score_spectrogram(result: SpectrogramResult, threshold_db: float = THRESHOLD_DB) -> SpectrogramReport:
    """Scored report of a :class:`SpectrogramResult`.

    Returns
    -------
    SpectrogramReport: stream, fs_hz, window_s, overlap, resolution_hz, frames, t_range_s, threshold_db,
    lines {available, source, motors, n_motors, harmonics, spinning_frames, unavailable},
    rpm_scale (all axes together, or None), and ``axes``: per axis {unit, frames, noise_floor
    {psd, density, unit}, harmonics, groups, noise_carrying, rpm_scale}; see
    :func:`qlog.signal.harmonic_scores.summarize_lines` for the tables.
    """
    s, lines = result.spectrogram, result.lines
    usable = lines if lines is not None and result.lines_unavailable is None else None
    info = SpectrogramLines(
        available=usable is not None, source=result.rpm_source, motors=result.motors,
        n_motors=None if lines is None else lines.n_motors,
        harmonics=None if lines is None else int(lines.harmonics.size), rpm_scale_applied=result.rpm_scale,
        spinning_frames=0 if lines is None else int(lines.spinning.any(1).sum()),
        unavailable=result.lines_unavailable)
    combined: RpmScaleCheck | None = None
    per_axis: list[RpmScaleCheck] = []
    if usable is not None:
        per_axis, combined = check_rpm_scale(s.psd, s.df_hz, s.fs_hz, usable.rotor_hz, int(usable.harmonics.size))
    scores = []
    for j, (axis, unit) in enumerate(zip(result.axes, result.units)):
        psd = s.psd[j]
        tables: dict[str, Any] = {}
        if usable is not None:
            sc = score_lines(psd, s.f_hz, usable)
            floor = sc.floor_psd
            tables = {k: tuple(v) for k, v in summarize_lines(sc, usable, threshold_db).items()}
            tables["rpm_scale"] = per_axis[j]
        else:
            floor = np.median(psd[:, 2:], axis=1) / np.log(2)
        finite = floor[np.isfinite(floor)]
        f = float(np.median(finite)) if finite.size else None
        nf = NoiseFloor(psd=None if f is None else float(f"{f:.4g}"),
                        density=None if f is None else float(f"{np.sqrt(f):.4g}"),
                        unit=f"({unit})^2/Hz", density_unit=f"{unit}/sqrt(Hz)")
        scores.append(AxisScore(axis, unit, int(s.t_s.size), nf, **tables))
    return SpectrogramReport(
        stream=result.stream, fs_hz=round(s.fs_hz, 3), window_s=round(s.window_s, 4), overlap=round(s.overlap, 3),
        resolution_hz=round(s.df_hz, 4), frames=int(s.t_s.size),
        t_range_s=(round(float(s.t_span_s[0, 0]), 4), round(float(s.t_span_s[-1, 1]), 4)),
        threshold_db=threshold_db, lines=info, rpm_scale=combined, axes=tuple(scores))


def spectrogram_report(flight: Flight, axes: tuple[str, ...] | list[str] | None = None, harmonics: int = 6,
                       window_s: float | None = None, overlap: float = 0.75, stream: str = "imu",
                       motors: str = "motors", threshold_db: float = THRESHOLD_DB,
                       rpm_scale: float = 1.0) -> dict[str, Any]:
    """:func:`compute_spectrogram` then :func:`score_spectrogram`, as JSON (:meth:`SpectrogramReport.to_dict`)."""
    return score_spectrogram(compute_spectrogram(flight, axes, harmonics, window_s, overlap, stream, motors,
                                                 rpm_scale), threshold_db).to_dict()
