"""Alignment observables: the physical signals a flight's streams show, on uniform gap-free pieces.

Each flight yields *observables* (:func:`observables`): ``body_rate`` (IMU gyro,
odometry body rate or differentiated attitude), ``specific_force`` (IMU accel, or
``R_wb^T (dv/dt - g)`` from odometry) and ``thrust`` (sum of squared rotor speeds,
rotor commands or a thrust stream). A quantity both flights observe makes a *pair*
(:func:`signal_pairs`); only when there is none is thrust paired with the body-z specific
force (rotor lag then biases the offset by the motor time constant). Where one side has an
attitude (``q_wb``) and the other a gyro, a ``body_angle`` pair (summed body-frame attitude
increments against the integrated gyro) joins the fine search: at the low frequencies of
most manoeuvres attitude noise hides timing far less than rate noise does.

Observables are split at gaps, resampled uniformly at their own rate and low-passed
with a zero-phase Butterworth filter (:data:`LOWPASS_HZ`, halved per differentiation
of the noisier side), so rotor-harmonic vibration is gone and no filter delays one side.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.signal import butter, sosfiltfilt

from qlog import rotations as rot
from qlog.flight import Flight, Stream
from qlog.timebase import contiguous_runs, estimate_rate, resample, uniform_grid
from qlog.units import GRAVITY_W_M_S2

LOWPASS_HZ = 15.0
"""Low-pass cutoff of direct observables, Hz (well below the first rotor harmonic, ~100 Hz)."""

SAME = ("body_rate", "specific_force", "thrust")
"""Quantities paired with themselves."""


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
                i0, i1 = int(np.searchsorted(t, p.t0_s, "left")), int(np.searchsorted(t, p.t1_s, "right"))
                if i1 > i0:
                    out[i0:i1] = p.at(t[i0:i1])
            else:
                inside = (t >= p.t0_s) & (t <= p.t1_s)
                if inside.any():
                    out[inside] = p.at(t[inside])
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



_Values = Callable[[np.ndarray, Mapping[str, np.ndarray]], np.ndarray]
"""(stamps (N,) s, the stream's present fields by name) -> values (N, k)."""


def _rate_from_attitude(t: np.ndarray, a: Mapping[str, np.ndarray]) -> np.ndarray:
    q = a["q_wb"]
    w = np.empty((len(t), 3))
    # q_(k-1)^* q_(k+1) is the body-frame increment over two periods: a central, zero-phase difference
    w[1:-1] = rot.log(rot.multiply(rot.conjugate(q[:-2]), q[2:])) / (t[2:] - t[:-2])[:, None]
    w[0], w[-1] = w[1], w[-2]
    return w


def _force_from_odometry(t: np.ndarray, a: Mapping[str, np.ndarray]) -> np.ndarray:
    v = a["vel_w_m_s"] if "vel_w_m_s" in a else np.gradient(a["pos_w_m"], t, axis=0)
    return rot.rotate_inverse(a["q_wb"], np.gradient(v, t, axis=0) - GRAVITY_W_M_S2)


def _angle_from_attitude(t: np.ndarray, a: Mapping[str, np.ndarray]) -> np.ndarray:
    # the attitude noise of q_k and q_k+1 cancels in the running sum of body increments
    q = a["q_wb"]
    inc = rot.log(rot.multiply(rot.conjugate(q[:-1]), q[1:]))
    return np.concatenate([np.zeros((1, 3)), np.cumsum(inc, axis=0)])


def _angle_from_gyro(t: np.ndarray, a: Mapping[str, np.ndarray]) -> np.ndarray:
    w = a["gyro_b_rad_s"]
    return np.concatenate([np.zeros((1, 3)), np.cumsum(0.5 * (w[1:] + w[:-1]) * np.diff(t)[:, None], axis=0)])


def _thrust_from_motors(t: np.ndarray, a: Mapping[str, np.ndarray]) -> np.ndarray:
    if "rpm" in a:
        return np.sum(a["rpm"] ** 2, axis=1, keepdims=True)
    return np.sum(a["command_norm"], axis=1, keepdims=True)


RECIPES: dict[str, list[tuple[str, tuple[str, ...], str, int, _Values]]] = {
    "body_rate": [("imu", ("gyro_b_rad_s",), "gyro_b_rad_s", 0, lambda t, a: a["gyro_b_rad_s"]),
                  ("odometry", ("rate_b_rad_s",), "rate_b_rad_s", 0, lambda t, a: a["rate_b_rad_s"]),
                  ("odometry", ("q_wb",), "d/dt q_wb", 1, _rate_from_attitude)],
    "specific_force": [("imu", ("accel_b_m_s2",), "accel_b_m_s2", 0, lambda t, a: a["accel_b_m_s2"]),
                       ("odometry", ("vel_w_m_s", "q_wb"), "R^T (d/dt vel_w_m_s - g)", 1, _force_from_odometry),
                       ("odometry", ("pos_w_m", "q_wb"), "R^T (d2/dt2 pos_w_m - g)", 2, _force_from_odometry)],
    "thrust": [("motors", ("rpm",), "sum rpm^2", 0, _thrust_from_motors),
               ("motors", ("command_norm",), "sum command_norm", 0, _thrust_from_motors),
               ("thrust", ("thrust_n",), "thrust_n", 0, lambda t, a: a["thrust_n"][:, None]),
               ("thrust", ("thrust_norm",), "thrust_norm", 0, lambda t, a: a["thrust_norm"][:, None])],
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
        pieces.append(Piece(float(t_u[0]), rate, resample(sub.t_s, np.asarray(values_of(sub.t_s, sub.arrays()), float), t_u)))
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
