"""``qlog notch``: static and dynamic RPM notch evaluation of a flight (thesis A.2.2, Table A.2).

Policy decisions (all reported in ``report["settings"]``):

- Analysis window: the flight's longest take-off-to-landing segment if it has segments, else the
  overlap of the IMU and motor streams.
- Static notch: one notch per harmonic at the mean RPM over all motors and the window (as the
  thesis does: "the average RPM for the duration of the hover").
- Dynamic notch: one notch per motor per harmonic from exponentially smoothed RPM (A.2.2.2).
  Default smoothing: 0.02 s for commanded RPM (the thesis's 20, read as ms), 0 for measured.
- Aliased harmonics (h f >= fs/2): every firmware drops them; qlog places the notch at the folded
  frequency |h f - k fs| (``fold_aliased=True``) unless that falls below ``fold_min_hz`` (default:
  the highest control frequency, where a notch would remove body motion), and, when a line
  aliases, also reports the unfolded result as stage ``"dynamic_unfolded"``.
- Filters start from the first samples' level (the input's initial median is removed before and
  added back after), and the first ``settle_s`` are left out of every statistic.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from qlog.errors import MissingDataError
from qlog.flight import Flight, Imu, Motors
from qlog.signal.harmonics import fold_frequency
from qlog.signal.notch import bank_metrics, design_comparison, design_notch
from qlog.signal.notch_bands import BandPower, complementary_table, notch_centres
from qlog.signal.notch_kernel import notch_cascade, rpm_to_notch_freqs, smooth_rpm
from qlog.vibration.notch_replay import (
    FIRMWARES,
    detect_stale,
    firmware_settings_like,
    ideal_rpm,
    replay_firmware,
)
from qlog.vibration.notch_result import NotchDesign, NotchHarmonic, NotchReport

__all__ = ["AXES", "NotchAnalysis", "NotchSignals", "notch_analysis", "notch_report"]

AXES = ("gyro_x", "gyro_y", "gyro_z", "accel_x", "accel_y", "accel_z")
_FORMULAS = ("px4", "betaflight")
_FW_KEYS = {"px4": "IMU_GYRO_DNF_EN", "betaflight": "rpm_filter_harmonics", "ardupilot": "INS_HNTCH_ENABLE"}


@dataclass(frozen=True)
class NotchSignals:
    """The analysed samples and every filtered version of them.

    Attributes
    ----------
    t_s : (N,) IMU times, s (flight clock).
    fs_hz : IMU rate, Hz.
    axes : names of the C columns (subset of :data:`AXES`).
    raw : (N, C) samples (gyro rad/s, accel m/s^2, body FLU).
    filtered : stage name -> (N, C): "static", "dynamic", "dynamic_unfolded", "px4", ...
    f0_dynamic_hz : (N, M*H) dynamic notch centres as applied (folded), motor-major.
    f0_static_hz : (H,) static notch centres as applied.
    line_hz : (N, M*H) unfolded line frequencies h * rpm / 60 of the (stale-corrected) RPM.
    harmonics, n_motors, q, formula : the evaluated design.
    offset : (C,) initial level removed before filtering and added back after.
    median_banks : form ("px4", "betaflight") -> (K, 6) second-order sections of the dynamic bank with
        every motor at its median RPM (the bank of ``report.phase_lag_deg["dynamic_at_median_rpm"]``).
    """

    t_s: np.ndarray
    fs_hz: float
    axes: tuple[str, ...]
    raw: np.ndarray
    filtered: dict[str, np.ndarray]
    f0_dynamic_hz: np.ndarray
    f0_static_hz: np.ndarray
    line_hz: np.ndarray
    harmonics: int
    n_motors: int
    q: float
    formula: str
    offset: np.ndarray = field(repr=False)
    median_banks: Mapping[str, np.ndarray] = field(repr=False)

    def after_motors(self, k: int) -> np.ndarray:
        """Raw samples after all harmonics of motors 1..k are notched (thesis Fig. A.7), (N, C)."""
        if not 0 <= k <= self.n_motors:
            raise ValueError(f"k must be in 0..{self.n_motors}, got {k}")
        if k == 0:
            return self.raw.copy()
        f0 = self.f0_dynamic_hz[:, : k * self.harmonics]
        return notch_cascade(self.raw - self.offset, f0, self.fs_hz, self.q, form=self.formula) + self.offset


@dataclass(frozen=True)
class NotchAnalysis:
    """Result of :func:`notch_analysis`: the typed ``report`` and the ``signals`` behind it."""

    report: NotchReport
    signals: NotchSignals


def _pick_imu(flight: Flight, name: str | None) -> tuple[str, Imu]:
    if name is not None:
        if name not in flight.streams:
            raise MissingDataError(f"stream {name!r} is not in the flight (has {', '.join(flight.streams)})")
    else:
        name = next((c for c in ("imu", "imu_raw") if c in flight.streams), None)
        if name is None:
            raise MissingDataError("the flight has no imu stream; the notch needs IMU samples")
    imu = flight.streams[name]
    if not isinstance(imu, Imu):
        raise MissingDataError(f"stream {name!r} is a {imu.kind} stream, not IMU samples")
    return name, imu


def _window(flight: Flight, imu: Imu, motors: Motors) -> tuple[float, float]:
    t0, t1 = max(imu.t_s[0], motors.t_s[0]), min(imu.t_s[-1], motors.t_s[-1])
    if flight.meta.segments:
        a, b = max(flight.meta.segments, key=lambda s: s[1] - s[0])
        if b - a > 1.0 and min(b, t1) - max(a, t0) > 1.0:
            t0, t1 = max(a, t0), min(b, t1)
    if t1 - t0 <= 0:
        raise MissingDataError("the imu and motors streams do not overlap in time")
    return float(t0), float(t1)


def notch_analysis(
    flight: Flight,
    q: float = 5.0,
    harmonics: int = 6,
    formula: str = "px4",
    rpm_smoothing_s: float | None = None,
    mode: str = "both",
    optimize: bool = False,
    phase_budget_deg: float = 30.0,
    budget_freq_hz: float = 30.0,
    control_freqs_hz: Sequence[float] = (10.0, 30.0, 50.0),
    firmware: Sequence[str] = FIRMWARES,
    fold_aliased: bool = True,
    imu_stream: str | None = None,
    settle_s: float = 0.2,
    band_hz: float | None = None,
    fold_min_hz: float | None = None,
) -> NotchAnalysis:
    """Evaluate static and dynamic RPM notches (and firmware replays) on a flight.

    Parameters
    ----------
    flight : Flight with an IMU stream (``imu``, else ``imu_raw``) and ``motors`` with ``rpm``.
    q, harmonics, formula : notch quality factor, harmonics per motor, "px4" (A.2-A.3) or
        "betaflight" (A.4-A.5).
    rpm_smoothing_s : exponential smoothing time constant of the RPM, s (None: see module doc).
    mode : "static", "dynamic" or "both".
    optimize : also search Q x harmonics under a phase-lag budget (``report.optimize``).
    phase_budget_deg, budget_freq_hz : the budget: cascade phase lag at ``budget_freq_hz``.
    control_freqs_hz : frequencies for the phase-lag / group-delay table.
    firmware : firmware replays to run (subset of ``("px4", "betaflight", "ardupilot")``).
    fold_aliased : place aliased harmonics' notches at the folded frequency.
    fold_min_hz : folded notches below this are not placed (default max(control_freqs_hz)).
    band_hz : half-width of the in-band energy band around each line (default 2 STFT bins).

    Returns
    -------
    NotchAnalysis with ``report`` (:class:`~qlog.vibration.notch_result.NotchReport`: settings,
    variance, harmonics, phase_lag_deg, complementary_filter, design_comparison, stale_runs, firmware,
    notes; ``onboard_replay`` when the flight has ``imu_filtered`` and PX4 gyro parameters;
    ``optimize``) and ``signals``.

    Raises
    ------
    MissingDataError
        No IMU stream, no motor RPM, or no overlap.
    ValueError
        Bad arguments.
    """
    if formula not in _FORMULAS:
        raise ValueError(f"formula must be one of {_FORMULAS}, got {formula!r}")
    if mode not in ("static", "dynamic", "both"):
        raise ValueError(f"mode must be 'static', 'dynamic' or 'both', got {mode!r}")
    if not q > 0 or harmonics < 1:
        raise ValueError(f"q must be > 0 and harmonics >= 1, got q={q}, harmonics={harmonics}")
    bad_fw = set(firmware) - set(FIRMWARES)
    if bad_fw:
        raise ValueError(f"firmware must be among {FIRMWARES}, got {sorted(bad_fw)}")
    imu_name, imu = _pick_imu(flight, imu_stream)
    motors = flight.streams.get("motors")
    if not isinstance(motors, Motors) or motors.rpm is None:
        raise MissingDataError("the flight has no motors stream with rpm; the notch needs rotor speeds")
    t0, t1 = _window(flight, imu, motors)
    sel = (imu.t_s >= t0) & (imu.t_s <= t1)
    if sel.sum() < 64:
        raise MissingDataError(f"only {int(sel.sum())} IMU samples overlap the motor data; need >= 64")
    t = imu.t_s[sel]
    cols, axes = [], []
    for fld, names in (("gyro_b_rad_s", AXES[:3]), ("accel_b_m_s2", AXES[3:])):
        a = getattr(imu, fld)
        if a is not None:
            cols.append(a[sel])
            axes += list(names)
    raw = np.concatenate(cols, axis=1)
    fs = float(1.0 / np.median(np.diff(t)))
    jitter = float(np.std(np.diff(t)) * fs)
    notes: list[str] = []
    if jitter > 0.05:
        notes.append(f"IMU sample interval varies by {100 * jitter:.0f}% (filters assume a uniform rate)")
    src = motors.attrs.get("rpm_source", "unknown")
    tau = (0.02 if src == "commanded" else 0.0) if rpm_smoothing_s is None else float(rpm_smoothing_s)

    stale = detect_stale(motors)
    rpm = ideal_rpm(t, motors, stale)
    n_mot = rpm.shape[1]
    offset = np.median(raw[: max(1, int(0.02 * fs))], axis=0)
    x = raw - offset
    line_hz = rpm_to_notch_freqs(smooth_rpm(rpm, fs, tau), fs, harmonics)
    fmin_fold = float(max(control_freqs_hz)) if fold_min_hz is None else float(fold_min_hz)
    f_dyn = notch_centres(line_hz, fs, fold_aliased, fmin_fold)
    spinning = rpm > 0
    mean_rpm = float(rpm[spinning].mean()) if spinning.any() else 0.0
    f_static_line = mean_rpm / 60.0 * np.arange(1, harmonics + 1)
    f_static = notch_centres(f_static_line, fs, fold_aliased, fmin_fold)

    filtered: dict[str, np.ndarray] = {}
    if mode in ("static", "both"):
        filtered["static"] = notch_cascade(x, np.broadcast_to(f_static, (len(x), harmonics)), fs, q, formula) + offset
    aliased_any = bool(np.any(line_hz >= fs / 2))
    if mode in ("dynamic", "both"):
        filtered["dynamic"] = notch_cascade(x, f_dyn, fs, q, formula) + offset
        if aliased_any and fold_aliased:
            filtered["dynamic_unfolded"] = notch_cascade(x, line_hz, fs, q, formula) + offset
    f1_median = float(np.median(rpm[spinning])) / 60.0 if spinning.any() else 0.0
    fw_info = {}
    if firmware and f1_median <= 0:
        notes.append("no motor spins in the window: firmware replays skipped")
    for fw in firmware:
        if f1_median <= 0:
            break
        key = _FW_KEYS[fw]
        params = flight.meta.params
        try:
            enabled = int(params.get(key, 0) or 0)
        except (TypeError, ValueError):
            enabled = 0
        from_flight = bool(enabled & 1) if fw == "px4" else enabled != 0
        settings = dict(params) if from_flight else firmware_settings_like(q, harmonics, f1_median, fw)
        y, info = replay_firmware(fw, x, t, fs, motors, settings, stale)
        info["settings_source"] = "flight parameters" if from_flight else "qlog-equivalent of the design"
        filtered[fw] = y + offset
        fw_info[fw] = info

    keep = slice(int(np.searchsorted(t, t[0] + settle_s)) if t[-1] - t[0] > 4 * settle_s else 0, None)
    stages = {"raw": raw, **filtered}
    variance = {k: {ax: float(np.var(v[keep, i])) for i, ax in enumerate(axes)} for k, v in stages.items()}

    norm = np.maximum(np.var(raw[keep], axis=0), 1e-300)
    bands = {k: BandPower(v[keep], fs, norm) for k, v in stages.items()}
    bw = 2.0 * bands["raw"].df_hz if band_hz is None else float(band_hz)
    lines = line_hz[keep]
    med_rpm = np.median(rpm[keep], axis=0)
    seen, _ = fold_frequency(lines, fs)
    where = bands["raw"].bins(seen, bw)  # (frames, lines): the same frames for every stage
    e_raw = np.asarray(bands["raw"].energy(where))
    e_stage = {k: np.asarray(b.energy(where)) for k, b in bands.items() if k != "raw"}
    sub = slice(None, None, max(1, int(fs // 200)))  # medians of lines sampled at ~200 Hz
    f_med, seen_med, notch_med = (np.median(a[sub], axis=0) for a in (lines, seen, f_dyn[keep]))
    harm_rows = []
    for m in range(n_mot):
        for h in range(harmonics):
            j = m * harmonics + h
            harm_rows.append(NotchHarmonic(
                motor=m + 1, harmonic=h + 1, f_hz_median=float(f_med[j]), aliased=bool(f_med[j] >= fs / 2),
                f_seen_hz_median=float(seen_med[j]), notch_hz_median=float(notch_med[j]),
                band_energy_raw=float(e_raw[j]), attenuation_db={k: _db(e_raw[j], e[j]) for k, e in e_stage.items()}))

    comp = {}
    if "accel_x" in axes and "gyro_x" in axes:
        ia, ig = [axes.index(a) for a in AXES[3:]], [axes.index(a) for a in AXES[:3]]
        comp = complementary_table({k: (v[keep][:, ia], v[keep][:, ig]) for k, v in stages.items()
                                    if k in ("raw", "static", "dynamic")}, fs)

    orders = np.arange(1, harmonics + 1)
    f_median_bank = notch_centres((med_rpm[:, None] / 60.0 * orders).ravel(), fs, fold_aliased, fmin_fold)
    # designed once: the phase table evaluates it, the Rerun view draws it in both forms
    banks = {form: _bank(f_median_bank, fs, q, form) for form in _FORMULAS}
    f_static_bank = notch_centres(mean_rpm / 60.0 * orders, fs, fold_aliased, fmin_fold)
    phase = {"static": bank_metrics(_bank(f_static_bank, fs, q, formula), fs, control_freqs_hz),
             "dynamic_at_median_rpm": bank_metrics(banks[formula], fs, control_freqs_hz)}
    f1_list = [h * f1_median for h in range(1, harmonics + 1)] if f1_median > 0 else []
    design = NotchDesign(
        q=q, harmonics=harmonics, formula=formula, rpm_smoothing_s=tau, rpm_source=src, mode=mode,
        imu_stream=imu_name, fs_hz=fs, window_s=(float(t[0]), float(t[-1])), settle_s=settle_s,
        band_half_width_hz=bw, fold_aliased=fold_aliased, fold_min_hz=fmin_fold, static_rpm=mean_rpm,
        median_rpm=tuple(float(r) for r in med_rpm),
        aliasing_policy=("aliased harmonics notched at the folded frequency |h f - k fs|; "
                         "'dynamic_unfolded' drops them as every firmware does")
        if fold_aliased else "aliased harmonics not notched (as every firmware)")
    onboard = None
    if "imu_filtered" in flight.streams and any(str(k).startswith("IMU_GYRO_") for k in flight.meta.params):
        from qlog.vibration.notch_onboard import replay_onboard_gyro
        raw_name = "imu_raw" if "imu_raw" in flight.streams else imu_name
        raw_imu, filt = flight.streams[raw_name], flight.streams["imu_filtered"]
        if isinstance(raw_imu, Imu) and isinstance(filt, Imu) and raw_imu.gyro_b_rad_s is not None \
                and filt.gyro_b_rad_s is not None:
            onboard = {"raw_stream": raw_name, "filtered_stream": "imu_filtered",
                       **replay_onboard_gyro(flight.meta.params, raw_imu, filt, motors)}
    opt = None
    if optimize:
        from qlog.signal.notch_optimize import optimize_notch
        opt = optimize_notch(x, line_hz, med_rpm, fs, formula, phase_budget_deg, budget_freq_hz,
                             fold_aliased=fold_aliased, fold_min_hz=fmin_fold)
    report = NotchReport(
        settings=design, variance=variance, harmonics=tuple(harm_rows), phase_lag_deg=phase,
        complementary_filter=comp,
        design_comparison={
            "bank": design_comparison(f1_list, fs, q, control_freqs_hz=control_freqs_hz),
            "fixed_q_sweep": design_comparison([fs * r for r in (0.05, 0.1, 0.2, 0.25, 0.3, 0.4, 0.45)], fs, q,
                                               control_freqs_hz=control_freqs_hz)},
        stale_runs=tuple(stale), firmware=fw_info, notes=tuple(notes), onboard_replay=onboard, optimize=opt)
    sig = NotchSignals(t, fs, tuple(axes), raw, filtered, f_dyn, np.asarray(f_static), line_hz, harmonics,
                       n_mot, q, formula, offset, banks)
    return NotchAnalysis(report, sig)


def notch_report(flight: Flight, **kwargs: Any) -> dict[str, Any]:
    """The JSON of :func:`notch_analysis`'s report (same keyword arguments; :meth:`NotchReport.to_dict`)."""
    return notch_analysis(flight, **kwargs).report.to_dict()


def _db(e_before: float, e_after: float) -> float:
    return float(10 * np.log10(max(e_before, 1e-300) / max(e_after, 1e-300)))


def _bank(f0_hz: np.ndarray, fs_hz: float, q: float, form: str) -> np.ndarray:
    """Second-order sections (K, 6) of the notches at the centres in (0, fs/2)."""
    f = np.asarray(f0_hz, dtype=float).ravel()
    f = f[(f > 0) & (f < fs_hz / 2)]
    return design_notch(f, fs_hz, q, form=form) if len(f) else np.zeros((0, 6))
