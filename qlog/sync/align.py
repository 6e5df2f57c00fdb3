"""Clock alignment of two recorders of one flight, by the motion both observe.

Each flight yields *observables* (:func:`observables`): ``body_rate`` (IMU gyro,
odometry body rate or differentiated attitude), ``specific_force`` (IMU accel, or
``R_wb^T (dv/dt - g)`` from odometry) and ``thrust`` (sum of squared rotor speeds,
rotor commands or a thrust stream). A quantity both flights observe makes a *pair*;
only when there is none is thrust paired with the body-z specific force (rotor lag
then biases the offset by the motor time constant). Where one side has an attitude
(``q_wb``) and the other a gyro, a ``body_angle`` pair (summed body-frame attitude
increments against the integrated gyro) joins the fine search: at the low frequencies
of most manoeuvres attitude noise hides timing far less than rate noise does.

Observables are split at gaps, resampled uniformly at their own rate and low-passed
with a zero-phase Butterworth filter (:data:`LOWPASS_HZ`, halved per differentiation
of the noisier side), so rotor-harmonic vibration is gone and no filter delays one side.

1. Coarse (:func:`masked_ncc`): on a common :data:`COARSE_HZ` grid, the Pearson
   correlation of every axis of every pair at every lag leaving ``min_overlap_s`` of
   overlap (FFT, over the overlapping samples only), averaged over the axes weighted by
   the signal-to-noise ratio of their own peak; parabolic refinement of the peak. The
   lobe, the best rival peak and the chance level (Bartlett) decide refusals.
2. Fine: the higher-rate side is interpolated at the lower-rate side's stamps mapped by
   ``t_primary = (1 + drift) t_other + offset``; the offset maximises the Gaussian
   log-likelihood of the residuals ``J = sum_pairs B_p sum_axes -log(1 - rho^2)``
   (B_p the pair's bandwidth: independent samples per second / 2).
   ``J`` is summed over windows of :data:`WINDOW_S` (angles are detrended per window,
   which removes a gyro bias).
3. Drift: ``J`` is maximised in each window; a line through the window offsets weighted
   by their likelihood curvature gives the drift (kept if significant); windows that
   disagree beyond their expected scatter are refused.
"""

from __future__ import annotations

import functools
import itertools
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from scipy import fft as sfft
from scipy.interpolate import CubicSpline
from scipy.optimize import minimize_scalar
from scipy.signal import butter, sosfiltfilt

from qlog import rotations as rot
from qlog.errors import QlogError
from qlog.flight import Flight, Stream
from qlog.jsonable import to_jsonable
from qlog.timebase import contiguous_runs, estimate_rate, map_time, resample, uniform_grid, unmap_time
from qlog.units import GRAVITY_W_M_S2

LOWPASS_HZ = 15.0
"""Low-pass cutoff of direct observables, Hz (well below the first rotor harmonic, ~100 Hz)."""
COARSE_HZ = 200.0
"""Rate of the common grid of the full-range correlation, Hz."""
FINE_REF_HZ = 250.0
"""The lower-rate side of a pair is used at most at this rate in the fine search, Hz."""
MIN_NCC = 0.5
"""Refuse below this combined correlation at the peak."""
MIN_SIGNIFICANCE = 8.0
"""Refuse when atanh(peak) is below this many chance standard deviations (Bartlett's formula)."""
MIN_MISFIT_RATIO = 2.0
"""Refuse when the best peak outside the main lobe leaves less than this times the peak's
unexplained variance ``1 - ncc``."""
MIN_OVERLAP_FRACTION = 0.5
"""Default least overlap as a fraction of the shorter recording: motion matching over a smaller
overlap is as likely a repeated manoeuvre as the same instant."""
MAX_WINDOW_CHI2 = 25.0
"""Refuse when the window offsets scatter about their line by more than 5 x their expected
deviation (chi^2 per degree of freedom): a repeated manoeuvre matches only in parts."""
DRIFT_MIN_OVERLAP_S = 10.0
"""Drift is estimated (``drift=None``) only with at least this much overlap, s."""
DRIFT_SIGNIFICANCE = 1.0
"""An estimated drift is applied only if it exceeds this many of its standard deviations (beyond one,
the mapping's mean-square error is smaller with it than without)."""
MAX_DRIFT_PPM = 1000.0
"""Largest clock drift the windowed search looks for, ppm."""
WINDOW_S = 6.0
"""Target length of the drift windows, s (4 to 12 windows)."""

SAME = ("body_rate", "specific_force", "thrust")


class AlignmentError(QlogError):
    """Two flights cannot be put on one clock: no common signal, no overlap, or no clear correlation peak."""


@dataclass(frozen=True)
class Piece:
    """A gap-free run of an observable on a uniform grid.

    t0_s : first stamp, s (own flight's clock);  fs_hz : grid rate, Hz;  values : (n, k)
    smooth : band-limited well below fs_hz / 40 (linear interpolation is exact enough)
    """

    t0_s: float
    fs_hz: float
    values: np.ndarray
    smooth: bool = False

    @property
    def t_s(self) -> np.ndarray:
        return self.t0_s + np.arange(len(self.values)) / self.fs_hz

    @property
    def t1_s(self) -> float:
        return self.t0_s + (len(self.values) - 1) / self.fs_hz

    @functools.cached_property
    def _spline(self) -> CubicSpline:
        return CubicSpline(np.arange(len(self.values), dtype=float), self.values, axis=0)

    def at(self, t_s: np.ndarray) -> np.ndarray:
        """Values (M, k) at stamps (M,) s inside the piece."""
        u = np.clip((np.asarray(t_s, dtype=float) - self.t0_s) * self.fs_hz, 0.0, len(self.values) - 1.0)
        if not self.smooth:
            return self._spline(u)
        i = np.clip(u.astype(np.int64), 0, len(self.values) - 2)
        f = (u - i)[:, None]
        return self.values[i] * (1.0 - f) + self.values[i + 1] * f


@dataclass(frozen=True)
class Observable:
    """A physical signal of one flight.

    quantity : ``body_rate``, ``specific_force``, ``thrust``, ``body_angle`` or ``specific_force_z``
    label : where it comes from, e.g. ``"odometry.R^T (d/dt vel_w_m_s - g)"``
    rate_hz : the source stream's rate;  order : times differentiated from the recorded data
    pieces : gap-free runs;  cutoff_hz : the low-pass applied (None: raw)
    """

    quantity: str
    label: str
    rate_hz: float
    order: int
    pieces: tuple[Piece, ...]
    cutoff_hz: float | None = None

    @property
    def span_s(self) -> tuple[float, float]:
        return (self.pieces[0].t0_s, self.pieces[-1].t1_s)

    def at(self, t_s: np.ndarray) -> np.ndarray:
        """Values (M, k) at stamps (M,) s; NaN where no piece covers the stamp."""
        t = np.asarray(t_s, dtype=float)
        out = np.full((t.size, self.pieces[0].values.shape[1]), np.nan)
        ordered = t.size < 2 or bool(np.all(t[1:] >= t[:-1]))
        for p in self.pieces:
            if ordered:
                i0, i1 = np.searchsorted(t, p.t0_s, "left"), np.searchsorted(t, p.t1_s, "right")
                sel = slice(i0, i1) if i1 > i0 else None
            else:
                sel = (t >= p.t0_s) & (t <= p.t1_s)
                sel = sel if sel.any() else None
            if sel is not None:
                out[sel] = p.at(t[sel])
        return out

    def samples(self, max_hz: float) -> tuple[np.ndarray, np.ndarray]:
        """Own grid samples decimated to at most ``max_hz``: stamps (M,) s and values (M, k)."""
        ts, vs = [], []
        for p in self.pieces:
            step = max(1, int(p.fs_hz // max_hz))
            ts.append(p.t_s[::step])
            vs.append(p.values[::step])
        return np.concatenate(ts), np.concatenate(vs)

    def lowpassed(self, cutoff_hz: float) -> Observable | None:
        """Zero-phase 4th-order Butterworth low-pass (forward-backward), filter edges trimmed; None if too short."""
        pieces = []
        for p in self.pieces:
            edge = max(3, math.ceil(3.0 * p.fs_hz / cutoff_hz))
            if len(p.values) < 4 * edge:
                continue
            v = p.values
            if cutoff_hz < 0.45 * p.fs_hz:
                v = sosfiltfilt(butter(4, cutoff_hz, fs=p.fs_hz, output="sos"), v, axis=0)
            pieces.append(Piece(p.t0_s + edge / p.fs_hz, p.fs_hz, np.ascontiguousarray(v[edge:-edge]),
                                smooth=p.fs_hz >= 40.0 * cutoff_hz))
        return replace(self, pieces=tuple(pieces), cutoff_hz=cutoff_hz) if pieces else None

    def axis(self, j: int, quantity: str) -> Observable:
        """One component (k = 1) as a new quantity."""
        return replace(self, quantity=quantity, label=f"{self.label}[{'xyz'[j]}]",
                       pieces=tuple(replace(p, values=p.values[:, j:j + 1]) for p in self.pieces))


@dataclass(frozen=True)
class Pair:
    """Two observables of one quantity, low-passed alike: ``primary``'s and ``other``'s.

    coarse : used in the full-range correlation;  detrend : compared after removing a line per window
    """

    name: str
    primary: Observable
    other: Observable
    cutoff_hz: float
    coarse: bool = True
    detrend: bool = False


@dataclass(frozen=True)
class Alignment:
    """How another recorder's clock maps onto the primary's: ``t_primary = (1 + drift) t + offset_s``.

    Attributes
    ----------
    method : ``"cross-correlation"``, ``"given"``, ``"clock"`` or ``"none"``
    offset_s : s, at the other flight's ``t_s = 0``
    drift_ppm : clock-rate difference, ppm (``drift = 1e-6 drift_ppm``)
    details : JSON-able diagnostics (signals, overlap, peak sharpness, confidence, windows)
    """

    method: str
    offset_s: float
    drift_ppm: float = 0.0
    details: dict[str, Any] = field(default_factory=dict)

    @property
    def drift(self) -> float:
        return 1e-6 * self.drift_ppm

    def map_time(self, t_s: np.ndarray) -> np.ndarray:
        """The other flight's stamps (N,) s on the primary clock."""
        return map_time(t_s, self.offset_s, self.drift)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able: ``method``, ``offset_s``, ``drift_ppm`` and the details."""
        return to_jsonable({"method": self.method, "offset_s": self.offset_s, "drift_ppm": self.drift_ppm,
                          **self.details})


# --- observables ----------------------------------------------------------------------------------------------

_Values = Callable[[np.ndarray, Stream], np.ndarray]


def _rate_from_attitude(t: np.ndarray, s: Stream) -> np.ndarray:
    q = s.q_wb
    w = np.empty((len(t), 3))
    # q_(k-1)^* q_(k+1) is the body-frame increment over two periods: a central, zero-phase difference
    w[1:-1] = rot.log(rot.multiply(rot.conjugate(q[:-2]), q[2:])) / (t[2:] - t[:-2])[:, None]
    w[0], w[-1] = w[1], w[-2]
    return w


def _force_from_odometry(t: np.ndarray, s: Stream) -> np.ndarray:
    v = s.vel_w_m_s if s.vel_w_m_s is not None else np.gradient(s.pos_w_m, t, axis=0)
    return rot.rotate_inverse(s.q_wb, np.gradient(v, t, axis=0) - GRAVITY_W_M_S2)


def _angle_from_attitude(t: np.ndarray, s: Stream) -> np.ndarray:
    # the attitude noise of q_k and q_k+1 cancels in the running sum of body increments
    inc = rot.log(rot.multiply(rot.conjugate(s.q_wb[:-1]), s.q_wb[1:]))
    return np.concatenate([np.zeros((1, 3)), np.cumsum(inc, axis=0)])


def _angle_from_gyro(t: np.ndarray, s: Stream) -> np.ndarray:
    w = s.gyro_b_rad_s
    return np.concatenate([np.zeros((1, 3)), np.cumsum(0.5 * (w[1:] + w[:-1]) * np.diff(t)[:, None], axis=0)])


def _thrust_from_motors(t: np.ndarray, s: Stream) -> np.ndarray:
    if s.rpm is not None:
        return np.sum(s.rpm**2, axis=1, keepdims=True)
    return np.sum(s.command_norm, axis=1, keepdims=True)


RECIPES: dict[str, list[tuple[str, tuple[str, ...], str, int, _Values]]] = {
    "body_rate": [("imu", ("gyro_b_rad_s",), "gyro_b_rad_s", 0, lambda t, s: s.gyro_b_rad_s),
                  ("odometry", ("rate_b_rad_s",), "rate_b_rad_s", 0, lambda t, s: s.rate_b_rad_s),
                  ("odometry", ("q_wb",), "d/dt q_wb", 1, _rate_from_attitude)],
    "specific_force": [("imu", ("accel_b_m_s2",), "accel_b_m_s2", 0, lambda t, s: s.accel_b_m_s2),
                       ("odometry", ("vel_w_m_s", "q_wb"), "R^T (d/dt vel_w_m_s - g)", 1, _force_from_odometry),
                       ("odometry", ("pos_w_m", "q_wb"), "R^T (d2/dt2 pos_w_m - g)", 2, _force_from_odometry)],
    "thrust": [("motors", ("rpm",), "sum rpm^2", 0, _thrust_from_motors),
               ("motors", ("command_norm",), "sum command_norm", 0, _thrust_from_motors),
               ("thrust", ("thrust_n",), "thrust_n", 0, lambda t, s: s.thrust_n[:, None]),
               ("thrust", ("thrust_norm",), "thrust_norm", 0, lambda t, s: s.thrust_norm[:, None])],
    "body_angle": [("odometry", ("q_wb",), "sum log(q_k^* q_k+1)", 0, _angle_from_attitude)],
    "body_angle_gyro": [("imu", ("gyro_b_rad_s",), "int gyro_b_rad_s dt", -1, _angle_from_gyro)],
}
"""quantity -> candidates in order of preference: (stream kind, fields needed, label, differentiations, values)."""


def observables(flight: Flight) -> dict[str, Observable]:
    """The raw alignment observables of a flight, quantity -> :class:`Observable` (not yet low-passed).

    ``body_rate`` (k = 3, rad/s body), ``specific_force`` (k = 3, m/s^2 body), ``thrust``
    (k = 1, arbitrary unit), ``body_angle`` (k = 3, rad: summed body increments of q_wb) and
    ``body_angle_gyro`` (k = 3, rad: integrated gyro), each from the first candidate of
    :data:`RECIPES` present (the highest-rate stream of that kind, the plain-named one on a tie).
    """
    out: dict[str, Observable] = {}
    for quantity, candidates in RECIPES.items():
        for kind, fields, label, order, values_of in candidates:
            found = _best(flight, kind, fields)
            obs = None if found is None else _observable(quantity, found[1], f"{found[0]}.{label}", order, values_of)
            if obs is not None:
                out[quantity] = obs
                break
    return out


def _best(flight: Flight, kind: str, fields: tuple[str, ...]) -> tuple[str, Stream] | None:
    cands = [(name, s) for name, s in flight.streams.items()
             if s.kind == kind and len(s) >= 8 and all(getattr(s, f) is not None for f in fields)]
    return max(cands, key=lambda c: (round(c[1].rate_hz, 3), c[0] == kind)) if cands else None


def _observable(quantity: str, s: Stream, label: str, order: int, values_of: _Values) -> Observable | None:
    """Derive at the recorded stamps run by run (never across a gap), then resample uniformly."""
    rate = estimate_rate(s.t_s)
    pieces = []
    for run in contiguous_runs(s.t_s):
        sub = s.take(run)
        if len(sub) < 8:
            continue
        t_u = uniform_grid(float(sub.t_s[0]), float(sub.t_s[-1]), rate)
        t_u = t_u[t_u <= sub.t_s[-1]]
        pieces.append(Piece(float(t_u[0]), rate, resample(sub.t_s, np.asarray(values_of(sub.t_s, sub), float), t_u)))
    return Observable(quantity, label, rate, order, tuple(pieces)) if pieces else None


def signal_pairs(a: dict[str, Observable], b: dict[str, Observable], lowpass_hz: float = LOWPASS_HZ) -> list[Pair]:
    """Low-passed pairs of the quantities both observe; else thrust ~ body-z specific force.

    A pair's cutoff is ``lowpass_hz / 2^order`` of its more differentiated side, on both sides.
    ``body_angle`` joins (fine search only) when both have body rates and one side an attitude.
    """
    cands = [(q, a[q], b[q]) for q in SAME if q in a and q in b]
    if not cands:
        if "thrust" in a and "specific_force" in b:
            cands.append(("thrust~specific_force_z", a["thrust"], b["specific_force"].axis(2, "specific_force_z")))
        if "specific_force" in a and "thrust" in b:
            cands.append(("specific_force_z~thrust", a["specific_force"].axis(2, "specific_force_z"), b["thrust"]))
    angle = [(x, y) for x, y in (("body_angle_gyro", "body_angle"), ("body_angle", "body_angle_gyro"),
                                  ("body_angle", "body_angle")) if x in a and y in b]
    if angle and "body_rate" in a and "body_rate" in b:
        cands.append(("body_angle", a[angle[0][0]], b[angle[0][1]]))
    out = []
    for name, oa, ob in cands:
        cutoff = lowpass_hz / 2 ** max(oa.order, ob.order, 0)
        fa, fb = oa.lowpassed(cutoff), ob.lowpassed(cutoff)
        if fa is not None and fb is not None:
            angle_pair = name == "body_angle"
            out.append(Pair(name, fa, fb, cutoff, coarse=not angle_pair, detrend=angle_pair))
    return out


# --- coarse: full-range correlation ---------------------------------------------------------------------------

def _xcorr(fa: np.ndarray, fb: np.ndarray, nfft: int, na: int, nb: int) -> np.ndarray:
    """sum_n a[n + k] b[n] for k = -(nb - 1) .. na - 1, from the rFFTs of zero-padded a and b."""
    c = sfft.irfft(fa * np.conj(fb), nfft)
    return np.concatenate([c[nfft - (nb - 1):], c[:na]])


def masked_ncc(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pearson correlation of x[i] and y[i - k], per axis, over the samples both have, at every lag k.

    Parameters
    ----------
    x : (Nx, m), y : (Ny, m); rows with a NaN are missing samples

    Returns
    -------
    rho : (Nx + Ny - 1, m) for lags k = -(Ny - 1) .. Nx - 1 (NaN where undefined)
    n : (Nx + Ny - 1,) overlapping sample counts
    """
    mx, my = np.all(np.isfinite(x), axis=1), np.all(np.isfinite(y), axis=1)
    nx, ny = len(x), len(y)
    rho = np.full((nx + ny - 1, x.shape[1]), np.nan)
    if not mx.any() or not my.any():
        return rho, np.zeros(nx + ny - 1)
    x = np.where(mx[:, None], x - np.mean(x[mx], axis=0), 0.0)
    y = np.where(my[:, None], y - np.mean(y[my], axis=0), 0.0)
    nfft = sfft.next_fast_len(nx + ny - 1, real=True)
    fmx, fmy = sfft.rfft(mx.astype(float), nfft), sfft.rfft(my.astype(float), nfft)
    fx, fy = sfft.rfft(x, nfft, axis=0), sfft.rfft(y, nfft, axis=0)
    fxx, fyy = sfft.rfft(x * x, nfft, axis=0), sfft.rfft(y * y, nfft, axis=0)
    n = np.rint(_xcorr(fmx, fmy, nfft, nx, ny))
    with np.errstate(invalid="ignore", divide="ignore"):
        for j in range(x.shape[1]):
            sx, sy = _xcorr(fx[:, j], fmy, nfft, nx, ny), _xcorr(fmx, fy[:, j], nfft, nx, ny)
            cov = _xcorr(fx[:, j], fy[:, j], nfft, nx, ny) - sx * sy / n
            vx = _xcorr(fxx[:, j], fmy, nfft, nx, ny) - sx * sx / n
            vy = _xcorr(fmx, fyy[:, j], nfft, nx, ny) - sy * sy / n
            # FFT round-off leaves ~1e-15 of the energies where the overlap has no variance
            floor = 1e-10 * float(np.sum(x[:, j] ** 2)) * float(np.sum(y[:, j] ** 2))
            ok = (n >= 3) & (vx > 0) & (vy > 0) & (vx * vy > floor)
            rho[ok, j] = cov[ok] / np.sqrt(vx[ok] * vy[ok])
    return np.clip(rho, -1.0, 1.0), n


def chance_std(x: np.ndarray, y: np.ndarray, n: float, max_lag: int) -> float:
    """Standard deviation of the correlation of two independent series over n samples (Bartlett).

    ``var = (1 + 2 sum_{m=1..max_lag} r_x(m) r_y(m)) / n``, r the autocorrelations; x (Nx,), y (Ny,)
    with NaN entries missing.
    """
    def acf(a: np.ndarray) -> np.ndarray:
        m = np.isfinite(a)
        a = np.where(m, a - np.mean(a[m]), 0.0)
        nfft = sfft.next_fast_len(2 * len(a), real=True)
        g = sfft.irfft(np.abs(sfft.rfft(a, nfft)) ** 2, nfft)[: max_lag + 1]
        return g / g[0] if g[0] > 0 else np.zeros_like(g)

    rx, ry = acf(x), acf(y)
    k = min(len(rx), len(ry))
    return math.sqrt(max(1.0 + 2.0 * float(np.sum(rx[1:k] * ry[1:k])), 1.0) / max(n, 1.0))


@dataclass(frozen=True)
class _Peak:
    offset_s: float
    ncc: float
    second_ncc: float | None
    second_offset_s: float | None
    lobe_width_ms: float | None
    significance: float
    overlap_s: float


def _coarse(pairs: list[Pair], fs: float, min_overlap_s: float) -> _Peak | None:
    """Full-range correlation on a common grid: the peak, its lobe, the best rival and the chance level.

    Axes are averaged weighted by ``rho^2 / (1 - rho^2)`` of their own best peak, so an axis that
    sees no motion adds nothing. None if no lag leaves ``min_overlap_s`` with variance on both sides.
    """
    a0, b0 = min(p.primary.span_s[0] for p in pairs), min(p.other.span_s[0] for p in pairs)
    ga = uniform_grid(a0, max(p.primary.span_s[1] for p in pairs), fs)
    gb = uniform_grid(b0, max(p.other.span_s[1] for p in pairs), fs)
    curves, weights, series, counts = [], [], [], []
    for p in pairs:
        x, y = p.primary.at(ga), p.other.at(gb)
        rho, n = masked_ncc(x, y)
        rho[n < min_overlap_s * fs] = np.nan
        for j in range(rho.shape[1]):
            peak = float(np.nanmax(rho[:, j])) if np.isfinite(rho[:, j]).any() else 0.0
            peak = min(max(peak, 0.0), 1.0 - 1e-9)
            curves.append(rho[:, j])
            weights.append(peak * peak / (1.0 - peak * peak) + 1e-12)
            series.append((x[:, j], y[:, j]))
            counts.append(n)
    w = np.array(weights) / np.sum(weights)
    c = np.sum([wi * r for wi, r in zip(w, curves)], axis=0)
    if not np.isfinite(c).any():
        return None
    lags = np.arange(-(len(gb) - 1), len(ga))
    k1 = int(np.nanargmax(c))
    c1 = float(c[k1])
    shift = 0.0
    if 0 < k1 < len(c) - 1 and np.isfinite(c[k1 - 1]) and np.isfinite(c[k1 + 1]):
        den = c[k1 - 1] - 2.0 * c1 + c[k1 + 1]
        shift = float(0.5 * (c[k1 - 1] - c[k1 + 1]) / den) if den < 0 else 0.0
    lo, hi, width = _lobe(c, k1, fs)
    outside = np.isfinite(c)
    outside[lo:hi + 1] = False
    k2 = int(np.argmax(np.where(outside, c, -np.inf))) if outside.any() else None
    n1 = float(min(n[k1] for n in counts))
    max_lag = max(1, int(min(20.0 * fs, 0.25 * n1)))
    sigma = [chance_std(x, y, n1, max_lag) if wi > 1e-6 else 0.0 for (x, y), wi in zip(series, w)]
    sigma_c = math.sqrt(float(np.sum((w * np.array(sigma)) ** 2)))
    return _Peak(offset_s=float(a0 - b0 + (lags[k1] + shift) / fs), ncc=c1,
                 second_ncc=None if k2 is None else float(c[k2]),
                 second_offset_s=None if k2 is None else float(a0 - b0 + lags[k2] / fs), lobe_width_ms=width,
                 significance=math.atanh(min(max(c1, 0.0), 1.0 - 1e-12)) / max(sigma_c, 1e-12), overlap_s=n1 / fs)


def _lobe(c: np.ndarray, k1: int, fs: float) -> tuple[int, int, float | None]:
    """Main lobe [lo, hi] (down to half the peak, then on to the next minimum) and its -3 dB width, ms."""
    half = 0.5 * c[k1]
    bounds, cross = [], []
    for step in (-1, 1):
        k = k1
        while 0 <= k + step < len(c) and np.isfinite(c[k + step]) and c[k + step] > half:
            k += step
        j = k + step
        ok = 0 <= j < len(c) and np.isfinite(c[j])
        cross.append(k + step * (c[k] - half) / (c[k] - c[j]) if ok else None)
        while 0 <= k + step < len(c) and np.isfinite(c[k + step]) and c[k + step] <= c[k]:
            k += step
        bounds.append(k)
    width = None if None in cross else float((cross[1] - cross[0]) / fs * 1e3)
    return bounds[0], bounds[1], width


# --- fine: continuous offset and drift ------------------------------------------------------------------------

Window = tuple[float, float]


@dataclass(frozen=True)
class _Fine:
    """A pair for the continuous search: the lower-rate side's samples against the other side."""

    name: str
    ref_is_primary: bool
    t_ref: np.ndarray
    v_ref: np.ndarray
    other: Observable
    bandwidth_hz: float
    detrend: bool


def _prepare(pairs: list[Pair]) -> list[_Fine]:
    out = []
    for p in pairs:
        ref_is_primary = p.primary.rate_hz <= p.other.rate_hz
        ref, other = (p.primary, p.other) if ref_is_primary else (p.other, p.primary)
        t, v = ref.samples(FINE_REF_HZ)
        out.append(_Fine(p.name, ref_is_primary, t, v, other, min(p.cutoff_hz, 0.5 * ref.rate_hz), p.detrend))
    return out


def _pair_rho(fp: _Fine, offset_s: float, drift: float, window: Window | None = None
              ) -> tuple[np.ndarray, np.ndarray]:
    """Per-axis correlations (m,) of a pair at (offset, drift) within an other-clock window, and the stamps used."""
    t_ref, v_ref = fp.t_ref, fp.v_ref
    if window is not None:
        lo, hi = map_time(np.array(window), offset_s, drift) if fp.ref_is_primary else window
        i0, i1 = np.searchsorted(t_ref, [lo, hi])
        t_ref, v_ref = t_ref[i0:i1], v_ref[i0:i1]
    t_other = unmap_time(t_ref, offset_s, drift) if fp.ref_is_primary else t_ref
    v = fp.other.at(t_other if fp.ref_is_primary else map_time(t_ref, offset_s, drift))
    sel = np.all(np.isfinite(v), axis=1)
    if np.count_nonzero(sel) < 10:
        return np.full(v.shape[1], np.nan), t_other[sel]
    a = v_ref[sel] - v_ref[sel].mean(axis=0)
    b = v[sel] - v[sel].mean(axis=0)
    if fp.detrend:
        u = t_other[sel] - t_other[sel].mean()
        u = (u / np.sqrt(np.sum(u * u)))[:, None]
        a, b = a - u * np.sum(u * a, axis=0), b - u * np.sum(u * b, axis=0)
    den = np.sqrt(np.sum(a * a, axis=0) * np.sum(b * b, axis=0))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, np.sum(a * b, axis=0) / den, np.nan), t_other[sel]


def _objective(fps: list[_Fine], offset_s: float, drift: float, windows: list[Window]) -> float:
    """J = sum_windows sum_pairs B_p sum_axes -log(1 - rho^2), rho clipped to [0, 1).

    Per window, J is the log-likelihood of the residuals per second of data. Pairs compared
    without detrending are evaluated once over the windows' span (weighted by their count).
    """
    j = 0.0
    span = (windows[0][0], windows[-1][1])
    for fp in fps:
        for w in windows if fp.detrend else [span]:
            r, _ = _pair_rho(fp, offset_s, drift, w)
            r = np.clip(r[np.isfinite(r)], 0.0, 1.0 - 1e-12)
            j -= fp.bandwidth_hz * float(np.sum(np.log1p(-r * r))) * (1 if fp.detrend else len(windows))
    return j


def _maximise(fps: list[_Fine], center_s: float, half_range_s: float, drift: float, windows: list[Window],
              step_s: float = 1e-3) -> tuple[float, float, float]:
    """Offset maximising J within center +- half_range: a grid scan, then bounded Brent.

    Returns (offset s, J, curvature -d2J/do2 at the maximum, 1/s^3).
    """
    f = functools.partial(_objective, fps, drift=drift, windows=windows)
    n = max(2, math.ceil(half_range_s / step_s))
    grid = center_s + np.linspace(-half_range_s, half_range_s, 2 * n + 1)
    vals = np.array([f(o) for o in grid])
    k = int(np.argmax(vals))
    res = minimize_scalar(lambda o: -f(o), method="bounded", options={"xatol": 1e-7},
                          bounds=(grid[max(k - 1, 0)], grid[min(k + 1, len(grid) - 1)]))
    o = float(res.x) if -res.fun >= vals[k] else float(grid[k])
    jo = f(o)
    h = min(float(grid[1] - grid[0]), 1e-3)
    return o, jo, float((2.0 * jo - f(o - h) - f(o + h)) / h**2)


def _fit_line(c: np.ndarray, o: np.ndarray, sigma: np.ndarray, slope: bool
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Weighted line ``o = p0 + p1 c`` (or a weighted mean, p1 = 0), one pass of outlier rejection (5 sigma).

    Returns (params (2,), covariance (2, 2) from sigma, used mask, chi^2 per degree of freedom).
    """
    npar = 2 if slope else 1
    x = np.column_stack([np.ones(len(c)), c])[:, :npar]
    used = np.ones(len(c), dtype=bool)
    for _ in range(2):
        p = np.linalg.lstsq(x[used] / sigma[used, None], o[used] / sigma[used], rcond=None)[0]
        bad = used & (np.abs(o - x @ p) / sigma > 5.0)
        if not bad.any() or used.sum() - bad.sum() < max(npar + 1, math.ceil(0.75 * len(c))):
            break
        used &= ~bad
    cov = np.linalg.inv((x[used] / sigma[used, None] ** 2).T @ x[used])
    chi2 = float(np.sum(((o - x @ p) / sigma)[used] ** 2)) / max(int(used.sum()) - npar, 1)
    if not slope:
        p, cov = np.array([p[0], 0.0]), np.array([[cov[0, 0], 0.0], [0.0, 0.0]])
    return p, cov, used, chi2


def _split(span: Window) -> list[Window]:
    """4 to 12 equal windows of about :data:`WINDOW_S` across an other-clock span."""
    k = int(min(12, max(4, round((span[1] - span[0]) / WINDOW_S))))
    edges = np.linspace(span[0], span[1], k + 1)
    return [(float(a), float(b)) for a, b in itertools.pairwise(edges)]


def _windows(fps: list[_Fine], offset_s: float, windows: list[Window], slope: bool, drift: float = 0.0,
             half_range_s: float | None = None) -> tuple[float, float, dict[str, Any]]:
    """Offsets in each window (under a prior ``drift``), and a line (drift) or a mean through them.

    A window's offset deviation is ``1 / sqrt(T_window J'')`` (J is a log-likelihood per second).
    Returns (offset at other-clock t = 0 s, drift, diagnostics).
    """
    s0, s1 = windows[0][0], windows[-1][1]
    if half_range_s is None:
        half_range_s = max(10e-3, MAX_DRIFT_PPM * 1e-6 * 0.5 * (s1 - s0)) if slope else 10e-3
    rows = []
    for w in windows:
        c = 0.5 * (w[0] + w[1])
        o, j, curv = _maximise(fps, offset_s, half_range_s, drift, [w], step_s=max(1e-3, half_range_s / 15))
        if j > 0 and curv > 0:
            # the prior drift's contribution at the window centre belongs to the line, not the intercept
            rows.append((c, o + drift * c, 1.0 / math.sqrt((w[1] - w[0]) * curv)))
    info: dict[str, Any] = {"windows": [{"t_s": c, "offset_s": o, "std_ms": 1e3 * sd} for c, o, sd in rows],
                            "drift_estimated": False, "drift_fit_ppm": None, "drift_std_ppm": None,
                            "offset_std_ms": None, "window_chi2": None}
    if len(rows) < 3:
        return offset_s, 0.0, info
    c, o, sd = (np.array(v) for v in zip(*rows))
    mid = 0.5 * (s0 + s1)
    p, cov, used, chi2 = _fit_line(c - mid, o, sd, slope)
    inflate = math.sqrt(max(1.0, chi2))
    for row, u in zip(info["windows"], used):
        row["used"] = bool(u)
    info.update(drift_estimated=slope, window_chi2=chi2, offset_std_ms=1e3 * inflate * math.sqrt(cov[0, 0]))
    if slope:
        info.update(drift_fit_ppm=1e6 * float(p[1]), drift_std_ppm=1e6 * inflate * math.sqrt(cov[1, 1]))
    return (float(p[0] - p[1] * mid) if slope else offset_s), float(p[1]), info


# --- the entry point ------------------------------------------------------------------------------------------

def align_flights(primary: Flight, other: Flight, *, lowpass_hz: float = LOWPASS_HZ, coarse_hz: float = COARSE_HZ,
                  min_overlap_s: float | None = None, drift: bool | None = None) -> Alignment:
    """Estimate how ``other``'s clock maps onto ``primary``'s from the motion both recorded.

    Parameters
    ----------
    primary, other : flights of one physical flight from two recorders; their ``meta.t0_ns``
        are never compared (the clocks are unrelated)
    lowpass_hz : zero-phase low-pass of direct observables, Hz (halved per differentiation)
    coarse_hz : rate of the full-range correlation grid, Hz
    min_overlap_s : least overlap a candidate offset must leave, s (default
        ``max(2, MIN_OVERLAP_FRACTION x the shorter recording)``)
    drift : estimate the clock drift (None: when the overlap is at least :data:`DRIFT_MIN_OVERLAP_S`);
        an estimate within :data:`DRIFT_SIGNIFICANCE` standard deviations of 0 is not applied

    Returns
    -------
    Alignment
        ``t_primary = (1 + drift) t_other + offset_s`` and its diagnostics.

    Raises
    ------
    AlignmentError
        No signal observed by both; no candidate overlap of ``min_overlap_s``; a combined peak
        below :data:`MIN_NCC`, within chance (:data:`MIN_SIGNIFICANCE`) or ambiguous
        (:data:`MIN_MISFIT_RATIO`); window offsets that disagree (:data:`MAX_WINDOW_CHI2`).
    """
    if not 0 < lowpass_hz < 0.5 * coarse_hz:
        raise ValueError(f"need 0 < lowpass_hz < coarse_hz / 2, got {lowpass_hz}, {coarse_hz}")
    na, nb = _name(primary, "primary"), _name(other, "other")
    head = f"cannot align {nb} to {na}"
    oa, ob = observables(primary), observables(other)
    pairs = signal_pairs(oa, ob, lowpass_hz)
    if not pairs:
        raise AlignmentError(f"{head}: no signal observed by both ({na} has {', '.join(oa) or 'none'}; {nb} has "
                             f"{', '.join(ob) or 'none'}); needed body rates, specific force or rotor thrust on "
                             f"both sides (IMU, odometry, motors)")
    used = "; ".join(f"{p.name}: {p.primary.label} ~ {p.other.label}" for p in pairs)
    if min_overlap_s is None:
        shorter = min(min(o.span_s[1] - o.span_s[0] for o in (p.primary for p in pairs)),
                      min(o.span_s[1] - o.span_s[0] for o in (p.other for p in pairs)))
        min_overlap_s = max(2.0, MIN_OVERLAP_FRACTION * shorter)
    pk = _coarse([p for p in pairs if p.coarse], coarse_hz, min_overlap_s)
    if pk is None:
        raise AlignmentError(f"{head}: no offset leaves {min_overlap_s:.1f} s of overlap in which both sides move "
                             f"[{used}]")
    where = f"at offset {pk.offset_s:+.3f} s"
    if pk.ncc < MIN_NCC:
        raise AlignmentError(f"{head}: no clear correlation peak (best {pk.ncc:.2f} {where}, need {MIN_NCC}); the "
                             f"recordings do not overlap in time or do not observe the same motion [{used}]")
    if pk.significance < MIN_SIGNIFICANCE:
        raise AlignmentError(f"{head}: the best correlation ({pk.ncc:.2f} {where}) is within chance for these "
                             f"signals ({pk.significance:.1f} standard deviations, need {MIN_SIGNIFICANCE:g}); the "
                             f"recordings do not overlap in time or hold too little motion [{used}]")
    misfit = None if pk.second_ncc is None else (1.0 - pk.second_ncc) / max(1.0 - pk.ncc, 1e-12)
    if misfit is not None and misfit < MIN_MISFIT_RATIO:
        raise AlignmentError(f"{head}: ambiguous, the peaks {where} (correlation {pk.ncc:.3f}) and at "
                             f"{pk.second_offset_s:+.3f} s ({pk.second_ncc:.3f}) fit almost equally well "
                             f"(unexplained-variance ratio {misfit:.2f}, need {MIN_MISFIT_RATIO:g}); periodic "
                             f"motion, or recordings that do not overlap [{used}]")
    fps = _prepare(pairs)
    stamps = np.concatenate([_pair_rho(fp, pk.offset_s, 0.0)[1] for fp, p in zip(fps, pairs) if p.coarse])
    span = (float(stamps.min()), float(stamps.max()))
    windows = _split(span)
    o1 = _maximise(fps, pk.offset_s, 2.0 / coarse_hz, 0.0, windows, step_s=1e-3)[0]
    slope = (span[1] - span[0] >= DRIFT_MIN_OVERLAP_S) if drift is None else bool(drift)
    at0, d, info = _windows(fps, o1, windows, slope)
    if slope and info["drift_estimated"]:
        # again under the drift found: each window's offset is then that of its centre
        at0, d, info = _windows(fps, at0, windows, slope, d, half_range_s=5e-3)
    if info["window_chi2"] is not None and info["window_chi2"] > MAX_WINDOW_CHI2:
        spread = 1e3 * max(abs(w["offset_s"] - o1) for w in info["windows"])
        raise AlignmentError(f"{head}: the offsets found in different parts of the overlap disagree (up to "
                             f"{spread:.1f} ms from {o1:+.4f} s, {math.sqrt(info['window_chi2']):.0f} x their "
                             f"expected scatter): the match {where} is not one consistent clock; repeated motion "
                             f"in recordings that do not overlap? [{used}]")
    applied = bool(info["drift_estimated"] and abs(d) > DRIFT_SIGNIFICANCE * 1e-6 * info["drift_std_ppm"])
    if applied and abs(d) > 1e-6 * MAX_DRIFT_PPM:
        raise AlignmentError(f"{head}: clock drift {1e6 * d:.0f} ppm is beyond the +-{MAX_DRIFT_PPM:g} ppm "
                             f"searched [{used}]")
    o, d = (_maximise(fps, at0, 2e-3, d, windows, step_s=0.25e-3)[0], d) if applied else (o1, 0.0)
    mapped = map_time(np.array(span), o, d)
    details = {
        "reference": na, "source": nb, "primary_t0_ns": int(primary.meta.t0_ns),
        "source_t0_ns": int(other.meta.t0_ns), "source_clock": other.meta.clock,
        "signals": [{"pair": p.name, "primary": p.primary.label, "other": p.other.label, "lowpass_hz": p.cutoff_hz,
                     "ncc": _pair_rho(fp, o, d)[0].tolist()} for p, fp in zip(pairs, fps)],
        "coarse_hz": coarse_hz, "min_overlap_s": min_overlap_s, "overlap_s": float(mapped[1] - mapped[0]),
        "overlap_t_s": [float(mapped[0]), float(mapped[1])], "coarse_offset_s": pk.offset_s,
        "peak_ncc": pk.ncc, "second_ncc": pk.second_ncc, "second_offset_s": pk.second_offset_s,
        "peak_ratio": pk.ncc / pk.second_ncc if pk.second_ncc and pk.second_ncc > 0 else None,
        "misfit_ratio": misfit, "lobe_width_ms": pk.lobe_width_ms, "significance": pk.significance,
        "confidence": pk.ncc * (1.0 - 1.0 / misfit) if misfit else pk.ncc, **info, "drift_applied": applied,
    }
    return Alignment("cross-correlation", float(o), 1e6 * float(d), to_jsonable(details))


def summarize_alignment(d: Mapping[str, Any]) -> str:
    """One line for ``qlog info`` from an alignment dict (:meth:`Alignment.to_dict`, ``Source.alignment``)."""
    method = d.get("method", "none")
    if method in ("reference", "none", "given", "clock"):
        what = {"reference": "clock reference", "none": "not aligned (own clock)",
                "given": "offset given", "clock": "absolute stamps"}[method]
        return what if method in ("reference", "none") else f"{what}: offset {d.get('offset_s', 0.0):+.6f} s"

    def num(key: str, fmt: str, none: str = "?") -> str:
        v = d.get(key)
        return none if v is None else format(v, fmt)

    drift = (f"drift {d.get('drift_ppm', 0.0):+.1f} +- {num('drift_std_ppm', '.1f')} ppm" if d.get("drift_applied")
             else "no drift applied")
    second = (f", 2nd {num('second_ncc', '.3f')} at {num('second_offset_s', '+.3f')} s"
              if d.get("second_ncc") is not None else "")
    pairs = ", ".join(x.get("pair", "") for x in d.get("signals", []))
    return (f"aligned by {method}: offset {d.get('offset_s', 0.0):+.6f} s +- {num('offset_std_ms', '.2f')} ms, "
            f"{drift}; peak {num('peak_ncc', '.4f')}{second}, lobe {num('lobe_width_ms', '.0f')} ms, "
            f"confidence {num('confidence', '.2f')}; overlap {num('overlap_s', '.1f')} s; signals {pairs}")


def _name(flight: Flight, default: str) -> str:
    if flight.meta.sources:
        return flight.meta.sources[0].path.replace("\\", "/").rsplit("/", 1)[-1]
    return flight.meta.name or default


