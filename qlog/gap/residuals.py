"""The measured channels of a flight on one time grid, ready to be compared with the model.

Three channels, each used where the log allows it:

translational    world acceleration (m/s^2 ENU): odometry velocity (or position), linearly
                 interpolated to the work grid, zero-phase low-passed at ``fc`` and differentiated
specific_force   accelerometer (m/s^2 body FLU): RPM-notched, block-averaged, zero-phase low-passed
rotational       angular acceleration (rad/s^2 body FLU): gyro (or odometry body rates) notched,
                 block-averaged, zero-phase low-passed and differentiated

Pipeline (thesis 6.8: noncausal smoothing instead of single-step differentiation): the IMU
is first filtered with an RPM-tracking notch cascade (one notch per rotor per harmonic,
aliased lines at their folded frequency) run forward AND backward (zero phase); every stream
is block-averaged onto a uniform work grid (default 200 Hz, bins centred on the stamps);
then ONE zero-phase Butterworth low-pass ``L`` per channel is applied, the same ``L`` that
:mod:`qlog.gap.model` applies to every model prediction and regressor, so a residual is
physics, not filtering; derivatives are Savitzky-Golay slopes (5 samples, order 2) of the
low-passed signal. The analysis grid keeps every k-th work sample (default 50 Hz), which
loses nothing once everything is band-limited to ``fc``.

The noise floor of each channel axis is the measured signal's power in a band just above
``fc`` (where flight dynamics has little energy), extrapolated into the pass band with the
noise's colour (white for the accelerometer, f^2 for differentiated signals) and the exact
responses of ``L`` and the band-pass.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import signal as sps

from qlog import rotations as rot
from qlog.errors import MissingDataError
from qlog.flight import Flight, Imu, Motors, Odometry
from qlog.measure import block_mean, butter_lowpass, filtfilt_sos, notch_rotor_harmonics, rotor_speeds_rpm
from qlog.signal.smoothing import savgol_derivative
from qlog.timebase import contiguous_runs, resample
from qlog.units import rpm_to_hz
from qlog.vehicle import Vehicle

__all__ = ["CHANNELS", "Prepared", "block_mean", "lowpass", "prepare_channels"]

CHANNELS = ("translational", "specific_force", "rotational")
"""Channel names in report order."""

MAX_ANALYSIS_ROWS = 15000
"""Analysis rows above which the analysis grid is thinned (never below 2 fc)."""

MIN_FLOOR_BAND_HZ = 5.0
"""Below this the band above fc still holds flight dynamics: no noise floor is claimed."""

_UNITS = {"translational": "m/s^2", "specific_force": "m/s^2", "rotational": "rad/s^2"}
_DERIV_ORDER = {"translational": 1, "specific_force": 0, "rotational": 1}


lowpass = filtfilt_sos
"""Zero-phase (forward-backward) second-order-sections filter along axis 0 (:func:`qlog.measure.filtfilt_sos`)."""


@dataclass
class Prepared:
    """Measured channels and the states the model needs, on the work grid (W) and analysis grid (A).

    Attributes
    ----------
    vehicle : the nominal vehicle (its ``effects`` are part of the model)
    t_w : (Nw,) work grid, s;  work_hz : its rate
    step : analysis grid = t_w[::step];  t_a : (Na,) s
    fc_hz : channel -> low-pass cut-off;  sos : channel -> the low-pass L (zero-phase)
    measured : channel -> (Na, 3) measured signal after L
    mask : (Na,) usable samples (edges and stream gaps removed)
    rate_w : (Nw, 3) body rates, unfiltered (gyro after notch, or odometry rates)
    ang_accel_w : (Nw, 3) L-filtered angular acceleration (the measured rotational channel)
    odometry : the odometry stream (for states at shifted times) or None
    motors_t, motors_rpm, commanded : the rotor stream (commands are lagged by the model's tau)
    noise_floor : channel -> (3,) per-axis RMS of the noise after L (None if not estimable)
    used : what was used (streams, rates, filters, notch), JSON-able
    """

    vehicle: Vehicle
    t_w: np.ndarray
    work_hz: float
    step: int
    fc_hz: dict[str, float]
    sos: dict[str, np.ndarray]
    measured: dict[str, np.ndarray]
    mask: np.ndarray
    rate_w: np.ndarray
    ang_accel_w: np.ndarray | None
    odometry: Odometry | None
    motors_t: np.ndarray
    motors_rpm: np.ndarray
    commanded: bool
    noise_floor: dict[str, np.ndarray | None]
    used: dict[str, Any] = field(default_factory=dict)

    @property
    def t_a(self) -> np.ndarray:
        return self.t_w[:: self.step]

    @property
    def channels(self) -> tuple[str, ...]:
        return tuple(c for c in CHANNELS if c in self.measured)

    def to_a(self, x_w: np.ndarray) -> np.ndarray:
        """Work-grid samples -> analysis-grid samples (after L there is nothing to alias)."""
        return x_w[:: self.step]

    def odometry_at(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Odometry attitude (N, 4) and world velocity (N, 3) at stamps t_s (odometry clock)."""
        od = self.odometry
        if od is None or od.q_wb is None:
            raise MissingDataError("odometry_at needs the odometry attitude (q_wb); the channels were built without it")
        t = np.clip(t_s, od.t_s[0], od.t_s[-1])
        return rot.slerp(t, od.t_s, od.q_wb), resample(od.t_s, _odometry_velocity(od), t, outside="hold")


def _odometry_velocity(od: Odometry) -> np.ndarray:
    if od.vel_w_m_s is not None:
        return od.vel_w_m_s
    if od.pos_w_m is None:
        raise MissingDataError("the odometry has neither vel_w_m_s nor pos_w_m")
    return savgol_derivative(od.t_s, od.pos_w_m, window_s=max(0.1, 7.0 / max(od.rate_hz, 1e-9)), polyorder=2)


_butter = butter_lowpass


def _notch(imu: Imu, t_rotor: np.ndarray, rpm_rotor: np.ndarray, fc_hz: float, q: float,
           harmonics: int) -> tuple[Imu, dict[str, Any]]:
    """Zero-phase RPM-tracking notch cascade on gyro and accelerometer (:mod:`qlog.measure.notch`)."""
    fs = imu.rate_hz
    max_line = float(rpm_to_hz(np.max(rpm_rotor))) * harmonics if rpm_rotor.size else 0.0
    if fs < 200.0 or max_line <= 0:
        return imu, {"applied": False, "why": f"IMU at {fs:.1f} Hz: rotor lines alias anywhere; low-pass only"}
    out: dict[str, np.ndarray | None] = {}
    for name in ("gyro_b_rad_s", "accel_b_m_s2"):
        x = getattr(imu, name)
        out[name] = None if x is None else notch_rotor_harmonics(
            x, fs, imu.t_s, t_rotor, rpm_rotor, harmonics=harmonics, q=q, band_hz=fc_hz)
    info = {"applied": True, "form": "px4 (= scipy iirnotch)", "q": q, "harmonics": harmonics,
            "passes": "forward-backward (zero phase), on the part above 2 fc only",
            "folded_min_hz": 2.0 * fc_hz, "fs_hz": fs}
    return Imu(imu.t_s, gyro_b_rad_s=out["gyro_b_rad_s"], accel_b_m_s2=out["accel_b_m_s2"], attrs=imu.attrs), info


def _gap_mask(t_a: np.ndarray, streams: list, edge_s: float) -> np.ndarray:
    mask = np.ones(t_a.size, dtype=bool)
    for s in streams:
        mask &= (t_a >= s.t_s[0] + edge_s) & (t_a <= s.t_s[-1] - edge_s)
        runs = contiguous_runs(s.t_s, max_gap_s=max(5.0 / max(s.rate_hz, 1e-9), 0.02))
        for a, b in itertools.pairwise(runs):
            t_gap0, t_gap1 = s.t_s[a.stop - 1], s.t_s[b.start]
            mask &= ~((t_a > t_gap0 - edge_s) & (t_a < t_gap1 + edge_s))
    return mask


def _noise_floor(x_w: np.ndarray, fs_hz: float, fc_hz: float, order: int, sos_l: np.ndarray,
                 interp_hz: float | None = None) -> np.ndarray | None:
    """Per-axis RMS of the noise after L, from the band [1.5 fc, 3.5 fc] of the unfiltered signal.

    ``x_w`` is the work-grid signal before L (already differentiated when ``order`` is 1); its
    noise is taken as white before the derivative and before the bin averaging (boxcar) or,
    with ``interp_hz``, before linear interpolation from that rate (triangle kernel).
    """
    f1, f2 = 1.5 * fc_hz, min(3.5 * fc_hz, 0.45 * fs_hz)
    if f2 <= 1.2 * f1 or x_w.shape[0] < 200 or f1 < MIN_FLOOR_BAND_HZ:
        return None
    sos_b = sps.butter(4, [f1, f2], btype="bandpass", fs=fs_hz, output="sos")
    band = lowpass(x_w, sos_b)
    n = band.shape[0]
    band_var = np.mean(band[n // 20: n - n // 20] ** 2, axis=0)
    f = np.linspace(1e-3, fs_hz / 2, 4096)
    _, h_l = sps.sosfreqz(sos_l, worN=f, fs=fs_hz)
    _, h_b = sps.sosfreqz(sos_b, worN=f, fs=fs_hz)
    colour = np.sinc(f / interp_hz) ** 4 if interp_hz else np.sinc(f / fs_hz) ** 2
    if order:  # the Savitzky-Golay slope's own response, not the ideal 2 pi f
        _, h_d = sps.freqz(sps.savgol_coeffs(5, 2, deriv=1, delta=1.0 / fs_hz, use="conv"), worN=f, fs=fs_hz)
        colour = colour * np.abs(h_d) ** 2
    ratio = np.sum(np.abs(h_l) ** 4 * colour) / np.sum(np.abs(h_b) ** 4 * colour)  # filtfilt: |H|^2 twice
    return np.sqrt(band_var * ratio)


def prepare_channels(flight: Flight, vehicle: Vehicle, tau0_s: float, work_hz: float = 200.0,
                     analysis_hz: float = 50.0, fc_imu_hz: float = 10.0, fc_odom_hz: float = 5.0,
                     notch_q: float = 3.0, harmonics: int = 6) -> Prepared:
    """Build the measured channels of ``flight`` for the gap analysis.

    Parameters
    ----------
    flight : needs ``motors`` (rotor speeds, RPM) and ``imu`` and/or ``odometry``
    vehicle : the nominal vehicle
    tau0_s : the model's rotor lag (the vehicle's time_constant or its motor_lag effect)
    work_hz, analysis_hz : work and analysis grid rates (lowered for slow logs)
    fc_imu_hz, fc_odom_hz : low-pass cut-offs of the IMU and odometry channels (lowered to
        0.3 x the slowest input rate of the channel)
    notch_q, harmonics : RPM notch quality factor and harmonics per rotor

    Returns
    -------
    Prepared

    Raises
    ------
    MissingDataError
        No rotor speeds, or neither IMU nor odometry, or too little overlap.
    """
    motors: Motors | None = flight.get("motors")
    if motors is None or motors.rpm is None:
        raise MissingDataError("qlog gap needs rotor speeds (a motors stream with rpm): the model's input")
    if len(motors) < 4:
        raise MissingDataError(f"the motors stream has {len(motors)} samples; qlog gap needs >= 4 rotor-speed "
                               "samples (and >= 10 IMU or odometry samples) to fit")
    if motors.n_rotors != vehicle.n_rotors:
        raise MissingDataError(f"the motors stream has {motors.n_rotors} rotors, the vehicle file {vehicle.n_rotors}")
    imu: Imu | None = flight.get("imu")
    od: Odometry | None = flight.get("odometry")
    if od is not None and (od.q_wb is None or (od.vel_w_m_s is None and od.pos_w_m is None) or len(od) < 10):
        od = None
    short = [f"{s.kind} has {len(s)} samples" for s in (flight.get("imu"), flight.get("odometry")) if s is not None and len(s) < 10]
    if imu is not None and len(imu) < 10:
        imu = None
    if imu is None and od is None:
        why = f" ({', '.join(short)}; >= 10 needed)" if short else ""
        raise MissingDataError(f"qlog gap needs an IMU or odometry besides the rotor speeds{why}")
    commanded = motors.attrs.get("rpm_source", "commanded") == "commanded"
    used: dict[str, Any] = {"rotor_speeds": "commanded RPM lagged by the model's tau" if commanded
                            else f"{motors.attrs.get('rpm_source')} RPM (no lag applied)"}
    spans = [(motors.t_s[0], motors.t_s[-1])]
    if imu is not None:
        spans.append((imu.t_s[0], imu.t_s[-1]))
    t0, t1 = max(s[0] for s in spans), min(s[1] for s in spans)
    if od is not None:
        o0, o1 = max(t0, od.t_s[0]), min(t1, od.t_s[-1])
        if o1 - o0 < 0.5 * (t1 - t0):
            used["odometry"] = "ignored: overlaps less than half of the IMU and motors"
            od = None
        else:
            t0, t1 = o0, o1
    if imu is None:
        if od is None:  # its overlap with the rotor speeds was too short
            raise MissingDataError("qlog gap needs an IMU or odometry overlapping the rotor speeds")
        t0, t1 = max(t0, od.t_s[0]), min(t1, od.t_s[-1])
    if t1 - t0 < 4.0:
        raise MissingDataError(f"the streams qlog gap needs overlap for {max(t1 - t0, 0):.2f} s; at least 4 s needed")

    slow = [motors.rate_hz] + ([imu.rate_hz] if imu is not None else [])
    fc_i = min(fc_imu_hz, 0.3 * min(slow))
    fc_o = min(fc_odom_hz, 0.3 * min(slow + ([od.rate_hz] if od is not None else [])))
    fc_max = max(fc_i, fc_o if od is not None else 0.0)
    w_hz = min(work_hz, max(20.0 * fc_max, 8.0))
    step = max(1, int(np.floor(w_hz / max(min(analysis_hz, w_hz), 5.0 * fc_max))))
    t_w = t0 + np.arange(int(np.floor((t1 - t0) * w_hz)) + 1) / w_hz
    # Long flights: fewer analysis rows (down to 2 fc, the band's own sampling rate), so the
    # regression cost stays bounded; the information lost is the noise's, not the signal's.
    step = max(step, min(int(np.ceil(t_w.size / MAX_ANALYSIS_ROWS)), int(np.floor(w_hz / (2.0 * fc_max)))))

    rotor = rotor_speeds_rpm(motors.t_s, motors.rpm, tau0_s, commanded)
    sos_i = _butter(fc_i, w_hz)
    measured: dict[str, np.ndarray] = {}
    fc: dict[str, float] = {}
    sos: dict[str, np.ndarray] = {}
    floor: dict[str, np.ndarray | None] = {}
    ang_accel_w = None
    rate_w = None
    if imu is not None:
        imu_n, used["notch"] = _notch(imu, motors.t_s, rotor, fc_i, notch_q, harmonics)
        if imu_n.gyro_b_rad_s is not None:
            rate_w = block_mean(imu_n.t_s, imu_n.gyro_b_rad_s, t_w)
            used["rate_source"] = "gyro"
        if imu_n.accel_b_m_s2 is not None:
            acc_w = block_mean(imu_n.t_s, imu_n.accel_b_m_s2, t_w)
            measured["specific_force"] = lowpass(acc_w, sos_i)[::step]
            fc["specific_force"], sos["specific_force"] = fc_i, sos_i
            floor["specific_force"] = _noise_floor(acc_w, w_hz, fc_i, 0, sos_i)
    if rate_w is None and od is not None and od.rate_b_rad_s is not None:
        rate_w = resample(od.t_s, od.rate_b_rad_s, t_w, outside="hold")
        used["rate_source"] = "odometry body rates"
    if rate_w is not None:
        deriv = savgol_derivative(t_w, lowpass(rate_w, sos_i), window_s=4.5 / w_hz, polyorder=2)
        ang_accel_w = deriv
        measured["rotational"] = deriv[::step]
        fc["rotational"], sos["rotational"] = fc_i, sos_i
        floor["rotational"] = _noise_floor(savgol_derivative(t_w, rate_w, 4.5 / w_hz, 2), w_hz, fc_i, 1, sos_i)
    if od is not None:
        sos_o = _butter(fc_o, w_hz)
        v_w = resample(od.t_s, _odometry_velocity(od), t_w, outside="hold")
        measured["translational"] = savgol_derivative(t_w, lowpass(v_w, sos_o), 4.5 / w_hz, 2)[::step]
        fc["translational"], sos["translational"] = fc_o, sos_o
        floor["translational"] = _noise_floor(savgol_derivative(t_w, v_w, 4.5 / w_hz, 2), w_hz, fc_o, 1, sos_o,
                                              interp_hz=od.rate_hz if od.rate_hz < w_hz else None)
        used["odometry_velocity"] = "vel_w_m_s" if od.vel_w_m_s is not None else "Savitzky-Golay derivative of pos_w_m"
    if rate_w is None:
        rate_w = np.zeros((t_w.size, 3))
        used["rate_source"] = "none (rates taken as zero)"
    edge = max(0.5, 3.0 / min(fc.values()))
    streams = [motors] + ([imu] if imu is not None else []) + ([od] if od is not None else [])
    mask = _gap_mask(t_w[::step], streams, edge)
    if mask.sum() < 20:
        raise MissingDataError(f"only {int(mask.sum())} usable samples after trimming {edge:.1f} s edges and gaps")
    used.update({
        "work_hz": w_hz, "analysis_hz": w_hz / step, "lowpass": "Butterworth order 4, zero-phase (sosfiltfilt)",
        "fc_hz": dict(fc), "derivative": "Savitzky-Golay slope, 5 samples, polyorder 2, of the low-passed signal",
        "smoothing": "savgol", "block_mean": "IMU and motors averaged into work-grid bins",
        "rates_hz": {"imu": imu.rate_hz if imu is not None else None, "motors": motors.rate_hz,
                     "odometry": od.rate_hz if od is not None else None},
        "edge_trim_s": edge, "channels": [c for c in CHANNELS if c in measured],
    })
    return Prepared(vehicle=vehicle, t_w=t_w, work_hz=w_hz, step=step, fc_hz=fc, sos=sos, measured=measured,
                    mask=mask, rate_w=rate_w, ang_accel_w=ang_accel_w, odometry=od, motors_t=motors.t_s,
                    motors_rpm=motors.rpm, commanded=commanded, noise_floor=floor, used=used)


def channel_unit(channel: str) -> str:
    """Unit of a channel's signal."""
    return _UNITS[channel]
