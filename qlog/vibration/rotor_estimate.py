"""Rotor frequencies estimated from the IMU spectrum when a log has motor commands but no RPM.

::

    est = estimate_rotor_frequencies(flight)          # RotorEstimate
    est.quality["label"]                              # "good" | "fair" | "poor" | "none"
    flight = with_estimated_motors(flight, est)       # adds "motors_estimated" (rpm_source "estimated")
    est.command_map.to_dict()                         # reusable on other flights of the craft

Method (the rotor-harmonic model of thesis Appendix A.2.2: lines at k rpm_i / 60):

1. Line spectrum: each IMU axis' STFT PSD over its own running background, averaged over the
   axes that carry lines (:func:`qlog.signal.rotor_spectrum.line_spectrum`).
2. Command-guided search: every motor's fundamental is modelled as
   f_i(t) = f_ref (c_i(t) / c_ref)^gamma (V(t) / V_ref), c_i the frame-averaged command, and
   (f_ref, gamma >= 0) is chosen by grid search to maximise the comb score (line prominence at
   harmonics 1, 2, 3 folded at the log rate, less the lines at 0.5, 1.5, 2.5 f that would make
   f an octave too high) over all frames and motors at once. A line that does not move with
   the commands (a frame resonance) cannot satisfy the model across the flight.
   Aliasing: a rotor at f and one at fs - f put every harmonic at the same folded frequency;
   only the direction in which the lines move with the commands tells them apart, which
   gamma >= 0 encodes. When that does not separate them the lower branch is taken and the
   ambiguity is reported.
3. Group track: one factor rho(t) on all motors' predictions (dynamic programming over
   frames, +-12 %), so motors at nearly the same speed are tracked together and each keeps
   its offset from the others through its own command; then one constant gain per motor
   (+-8 %, from the whole flight: props and CW / CCW pairs differ by more than their commands).
4. Map fit: :func:`qlog.signal.rotor_map.fit_command_map` on the confirmed frames, then a
   second, narrower (+-5 %) group track around the fitted map, and a refit.
5. Confirmation: a frame is confirmed when the fundamental stands ``fundamental_db`` (6 dB) and
   every harmonic of ``harmonics_confirm`` that folds into the usable band ``confirm_db`` (3 dB)
   above the background at some motor's tracked line.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from qlog.errors import Issue, MissingDataError
from qlog.flight import Battery, Flight, Imu, Motors
from qlog.signal.harmonics import frame_average
from qlog.signal.rotor_map import CommandFrequencyMap, fit_command_map, map_degree
from qlog.signal.rotor_quality import (
    CONFIRM_DB,
    FUNDAMENTAL_DB,
    assess_quality,
    detect_lines,
    no_estimate,
    pick_branch,
    search_margins,
)
from qlog.signal.rotor_spectrum import LineSpectrum, line_spectrum
from qlog.signal.rotor_track import refine_motor_gains, refine_power_map, search_power_map, track_group_scale

__all__ = ["RotorEstimate", "estimate_rotor_frequencies", "with_estimated_motors"]

MIN_COMMAND = 0.02
"""Motors commanded below this are taken as stopped."""
MAX_SEARCH_FRAMES = 400
"""The map search uses at most this many frames (evenly spread)."""


@dataclass(frozen=True)
class RotorEstimate:
    """Rotor fundamentals estimated from the spectrum, with their evidence.

    Attributes
    ----------
    t_s : (T,) frame centre times, s
    t_span_s : (T, 2) first and last sample time of each frame, s
    rotor_hz : (T, M) estimated rotation frequency of each rotor, Hz (NaN: stopped or no data)
    command : (T, M) frame-averaged command_norm
    rho : (T,) common factor of the track on the map's prediction
    confirmed : (T,) bool, fundamental and confirming harmonics detected
    snr_db : (T, K) best line level over the motors for harmonics ``harmonics``, dB over background
    motor_snr_db : (T, M, K) the same at each motor's own lines
    harmonics : (K,) 1 followed by ``harmonics_confirm``
    quality : JSON-able dict (see :func:`estimate_rotor_frequencies`)
    command_map : the fitted (or given) map, None when there is no estimate
    voltage_v : (T,) frame-averaged battery voltage, V, or None
    stream, motors : stream names used
    method : one-line description
    settings : JSON-able parameters used
    """

    t_s: np.ndarray
    t_span_s: np.ndarray
    rotor_hz: np.ndarray
    command: np.ndarray
    rho: np.ndarray
    confirmed: np.ndarray
    snr_db: np.ndarray
    motor_snr_db: np.ndarray
    harmonics: tuple[int, ...]
    quality: dict[str, Any]
    command_map: CommandFrequencyMap | None
    voltage_v: np.ndarray | None
    stream: str
    motors: str
    method: str
    settings: dict[str, Any] = field(default_factory=dict)

    @property
    def label(self) -> str:
        return str(self.quality["label"])

    def rotor_hz_at(self, t_s: np.ndarray, command_norm: np.ndarray,
                    voltage_v: np.ndarray | None = None) -> np.ndarray:
        """Rotor frequencies (N, M), Hz, at any times from the commands there: rho(t) map(c, V).

        Follows the commands faster than the frames do; 0 where the command is below
        ``MIN_COMMAND``.
        """
        if self.command_map is None:
            raise ValueError(f"no rotor estimate ({self.quality.get('reason')})")
        rho = np.interp(t_s, self.t_s, self.rho) if self.t_s.size else np.ones(np.size(t_s))
        v = None if voltage_v is None or self.command_map.v_ref_v is None else np.asarray(voltage_v)[:, None]
        f = self.command_map.apply(command_norm, v) * rho[:, None]
        return np.where(np.asarray(command_norm) > MIN_COMMAND, f, 0.0)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able summary: quality, map, fundamental range, method, settings."""
        spin = np.isfinite(self.rotor_hz)
        rng = ([round(float(np.nanpercentile(self.rotor_hz, p)), 2) for p in (1, 50, 99)]
               if spin.any() else None)
        return {"stream": self.stream, "motors": self.motors, "frames": int(self.t_s.size),
                "harmonics": list(self.harmonics), "quality": self.quality,
                "fundamental_hz_p1_p50_p99": rng,
                "command_map": None if self.command_map is None else self.command_map.to_dict(),
                "method": self.method, "settings": self.settings}


def _imu_matrix(flight: Flight, stream: str, axes: tuple[str, ...] | None) -> tuple[Imu, np.ndarray, list[str]]:
    imu = flight.get(stream)
    if not isinstance(imu, Imu):
        raise MissingDataError(f"the flight has no IMU stream {stream!r} (streams: {', '.join(flight.streams)})")
    cols, names = [], []
    for a, pre in ((imu.gyro_b_rad_s, "gyro"), (imu.accel_b_m_s2, "accel")):
        if a is None:
            continue
        for j, ax in enumerate("xyz"):
            if axes is None or f"{pre}_{ax}" in axes:
                cols.append(a[:, j])
                names.append(f"{pre}_{ax}")
    if not cols:
        raise MissingDataError(f"IMU stream {stream!r} has none of the axes {axes}")
    return imu, np.stack(cols, axis=1), names


def estimate_rotor_frequencies(
    flight: Flight,
    stream: str = "imu",
    motors: str = "motors",
    harmonics_confirm: tuple[int, ...] = (2, 3),
    f_range_hz: tuple[float, float] | None = None,
    command_map: CommandFrequencyMap | None = None,
    battery: str | None = "battery",
    axes: tuple[str, ...] | None = None,
    window_s: float | None = None,
    fundamental_db: float = FUNDAMENTAL_DB,
    confirm_db: float = CONFIRM_DB,
) -> RotorEstimate:
    """Estimate each rotor's fundamental from the IMU spectrum, guided by the motor commands.

    Parameters
    ----------
    flight : a flight with an IMU stream and a motors stream with ``command_norm``
    stream, motors : stream names
    harmonics_confirm : harmonics that must also be detected for a frame to count as confirmed
    f_range_hz : search range of the fundamental at the median command, Hz (default
        [max(15 Hz, 3 bins), min(fs, 1000 Hz)]: up to one fold above Nyquist)
    command_map : a map from another flight of the craft: used directly, refined by +-5 %
    battery : battery stream whose voltage scales the map (None or absent: no voltage term)
    axes : IMU axes to use (default every gyro and accel axis present)
    window_s : STFT window (default max(0.25 s, 64 samples))
    fundamental_db, confirm_db : detection levels over the background of the fundamental and of
        the confirming harmonics, dB

    Returns
    -------
    RotorEstimate. ``quality``: label ("good" >= 70 % of spinning frames confirmed and map residual
    <= 5 %, "fair" >= 40 %, "poor" >= 10 %, else "none"; "none" also when the best track does not
    move with widely varying commands), reason (why not better; None when good),
    confirmed_fraction, harmonic_detected_fraction {k: fraction}, snr_db_median and snr_db_mean (the
    fundamental's level over the background at the track, dB),
    continuity (share of confirmed frames with a confirmed neighbour), longest_confirmed_s,
    spinning_frames, per_motor [{motor, confirmed_fraction, snr_db_median, separable_fraction}],
    search {f_ref_hz, gamma, c_ref, score_db, fixed_line_score_db, octave_margin_db,
    alias_margin_db, alias_ambiguous, other_branch}, map_residual_rel (of the fitted map, or the
    RMS refinement of a given one), thresholds_db.

    Raises
    ------
    MissingDataError
        No such IMU stream, or no motors stream with command_norm.
    """
    imu, x, axis_names = _imu_matrix(flight, stream, axes)
    mot = flight.get(motors)
    if not isinstance(mot, Motors) or mot.command_norm is None:
        raise MissingDataError(f"the flight has no motors stream {motors!r} with command_norm "
                               "to guide the rotor-frequency estimate")
    harmonics = (1,) + tuple(int(k) for k in harmonics_confirm if int(k) > 1)
    fs = imu.rate_hz
    w = max(0.25, 64.0 / fs) if window_s is None else float(window_s)
    settings = {"axes": axis_names, "window_s": w, "fs_hz": round(fs, 3),
                "harmonics_confirm": list(harmonics[1:]), "command_map_given": command_map is not None}
    spec = line_spectrum(imu.t_s, x, fs, w) if len(imu) >= 16 else line_spectrum(imu.t_s[:0], x[:0], max(fs, 1.0), w)
    t_n, m_n = spec.t_s.size, mot.command_norm.shape[1]
    lo = max(spec.f_floor_hz, 15.0) if f_range_hz is None else float(f_range_hz[0])
    hi = min(fs, 1000.0) if f_range_hz is None else float(f_range_hz[1])
    settings["f_range_hz"] = [round(lo, 2), round(hi, 2)]
    cmd = (frame_average(mot.t_s, mot.command_norm, spec.t_span_s)[0] if len(mot) >= 2 and t_n
           else np.full((t_n, m_n), np.nan))
    spinning = np.isfinite(cmd) & (cmd > MIN_COMMAND)
    volt, scale = _voltage(flight, battery, spec, spinning, command_map)
    method = ("command-guided harmonic comb search + group track (DP) on the "
              f"{stream} line spectrum; harmonics {list(harmonics)} folded at {fs:.0f} Hz")

    def result(rotor: np.ndarray, rho: np.ndarray, quality: dict[str, Any], cmap: CommandFrequencyMap | None,
               snr: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None) -> RotorEstimate:
        k_n = len(harmonics)
        m, g, conf = snr if snr is not None else (np.full((t_n, m_n, k_n), np.nan), np.full((t_n, k_n), np.nan),
                                                   np.zeros(t_n, bool))
        return RotorEstimate(spec.t_s, spec.t_span_s, rotor, cmd, rho, conf, g, m, harmonics, quality, cmap,
                             volt, stream, motors, method, settings)

    nan = np.full((t_n, m_n), np.nan)
    if not np.any(mot.command_norm > MIN_COMMAND):
        return result(nan, np.ones(t_n), no_estimate(f"no motor of {motors!r} is ever commanded above {MIN_COMMAND} "
                                               "(disarmed)", harmonics), None)
    if t_n < 3:
        return result(nan, np.ones(t_n), no_estimate(f"IMU stream {stream!r} gives {t_n} spectrum frames of "
                                               f"{w:g} s; need >= 3", harmonics), None)
    if not spinning.any():
        return result(nan, np.ones(t_n), no_estimate(f"no motor is commanded above {MIN_COMMAND} in any frame "
                                               "(disarmed, or the motor data does not cover the IMU)", harmonics),
                      None)
    c = np.where(spinning, cmd, np.nan)
    search: dict[str, Any] = {}
    if command_map is None:
        rows = np.flatnonzero(spinning.any(1))
        rows = rows[:: max(1, int(np.ceil(rows.size / MAX_SEARCH_FRAMES)))]
        s = search_power_map(spec, rows, c[rows], scale[rows], (lo, hi), harmonics)
        c_ref = float(s["c_ref"])
        f_ref, gamma, alias = pick_branch(s, fs, lambda f, g: refine_power_map(
            spec, rows, c[rows], scale[rows], c_ref, f, g, harmonics))
        search = {"f_ref_hz": round(f_ref, 2), "gamma": round(gamma, 3), "c_ref": round(c_ref, 4),
                  **alias, **search_margins(s, f_ref, gamma)}
        f_pred = f_ref * (c / c_ref) ** gamma * scale[:, None]
        rho, _ = track_group_scale(spec, f_pred, harmonics, delta=0.12)
        kappa = refine_motor_gains(spec, rho[:, None] * f_pred, harmonics)
        f1 = rho[:, None] * f_pred * kappa
        conf = detect_lines(spec, f1, harmonics, fundamental_db, confirm_db)[2]
        fit_on = conf if conf.sum() >= 3 else spinning.any(1)
        cmap = fit_command_map(cmd[fit_on], f1[fit_on], None if volt is None else volt[fit_on],
                               degree=map_degree(c[fit_on]), motor_gain=kappa,
                               source=f"spectrum:{flight.meta.name or stream}")
        delta = 0.05
    else:
        cmap, delta = command_map, 0.05
    f_pred = np.where(spinning, cmap.apply(cmd, None if volt is None else volt[:, None]), np.nan)
    f_pred = np.where(f_pred > 0, f_pred, np.nan)
    rho, _ = track_group_scale(spec, f_pred, harmonics, delta=delta)
    rotor = rho[:, None] * f_pred
    det = detect_lines(spec, rotor, harmonics, fundamental_db, confirm_db)
    if command_map is None and det[2].sum() >= 3:
        cmap = fit_command_map(cmd[det[2]], rotor[det[2]], None if volt is None else volt[det[2]],
                               degree=map_degree(c[det[2]]), motor_gain=cmap.motor_gain, source=cmap.source)
    conf = det[2]
    residual = (cmap.residual_rel if command_map is None else
                float(np.sqrt(np.mean((rho[conf] - 1.0) ** 2))) if conf.any() else None)
    quality = assess_quality(spec, rotor, spinning, det, harmonics, search, residual, c, confirm_db, fundamental_db)
    settings["axes_used"] = [axis_names[i] for i in spec.axes_used]
    if quality["label"] == "none":
        return result(nan, np.ones(t_n), quality, None, det)
    return result(rotor, rho, quality, cmap, det)


def _voltage(flight: Flight, battery: str | None, spec: LineSpectrum, spinning: np.ndarray,
             command_map: CommandFrequencyMap | None) -> tuple[np.ndarray | None, np.ndarray]:
    """Frame-averaged voltage (T,) or None, and the search's scale V / V_ref (T,)."""
    ones = np.ones(spec.t_s.size)
    if battery is None or (command_map is not None and command_map.v_ref_v is None):
        return None, ones
    b = flight.get(battery)
    if not isinstance(b, Battery) or b.voltage_v is None or len(b) < 2:
        return None, ones
    v = frame_average(b.t_s, b.voltage_v[:, None], spec.t_span_s)[0][:, 0]
    ok = np.isfinite(v) & (v > 0)
    if not (ok & spinning.any(1)).any():
        return None, ones
    v = np.where(ok, v, np.median(v[ok]))
    v_ref = command_map.v_ref_v if command_map is not None else float(np.median(v[spinning.any(1)]))
    return v, v / v_ref


def with_estimated_motors(flight: Flight, estimate: RotorEstimate, name: str = "motors_estimated",
                          fill_motors: bool = True) -> Flight:
    """The flight with the estimate as a Motors stream (``attrs["rpm_source"] == "estimated"``).

    Adds ``name`` (rpm = 60 rotor_hz at the estimate's frames, 0 where a rotor is stopped). With
    ``fill_motors`` and a ``motors`` stream without rpm, that stream also gets rpm = 60 rho(t)
    map(command, voltage) at its own stamps (so pipelines reading ``motors``, such as the notch,
    use it), its rpm_source becoming "estimated". A "none" estimate adds no stream, only an
    Issue saying why.
    """
    where = f"{estimate.motors}.rpm"
    if estimate.label == "none" or estimate.command_map is None:
        return flight.add_issues(Issue("rpm_estimate", "rotor frequencies could not be estimated from the "
                                       f"{estimate.stream} spectrum: {estimate.quality.get('reason')}", where))
    info = {"rpm_source": "estimated", "quality": estimate.label, "method": estimate.method,
            "estimated_from": estimate.stream, "confirmed_fraction": estimate.quality["confirmed_fraction"],
            "quality_detail": {k: estimate.quality[k] for k in ("reason", "snr_db_median", "continuity",
                                                                 "harmonic_detected_fraction")},
            "command_map": estimate.command_map.to_dict()}
    rpm = 60.0 * np.nan_to_num(estimate.rotor_hz, nan=0.0)
    streams = {name: Motors(estimate.t_s, rpm=rpm, command_norm=np.nan_to_num(estimate.command, nan=0.0),
                            attrs=info)}
    mot = flight.get(estimate.motors)
    if fill_motors and isinstance(mot, Motors) and mot.rpm is None and mot.command_norm is not None:
        volt = None
        if estimate.voltage_v is not None:
            volt = np.interp(mot.t_s, estimate.t_s, estimate.voltage_v)
        hz = estimate.rotor_hz_at(mot.t_s, mot.command_norm, volt)
        streams[estimate.motors] = Motors(mot.t_s, rpm=60.0 * hz, command_norm=mot.command_norm,
                                          attrs={**mot.attrs, **info, "rpm_estimated_stream": name})
    msg = (f"{where} estimated from the {estimate.stream} spectrum (quality {estimate.label}, "
           f"{100 * estimate.quality['confirmed_fraction']:.0f}% of frames confirmed by harmonics "
           f"{list(estimate.harmonics[1:])})")
    return flight.with_streams(**streams).add_issues(Issue("rpm_estimated", msg, where))
