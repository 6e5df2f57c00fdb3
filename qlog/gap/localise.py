"""Where and when the residual exceeds the noise floor, and what it correlates with.

Computed on the nominal (base-model) residual over every usable sample (labelled so in
the report: it describes the training and held-out data together). Flight conditions
are measured quantities on the analysis grid: speed, tilt, |yaw rate|, rotor
acceleration |dW_r/dt|, thrust level T / (m g).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from qlog import rotations as rot
from qlog.gap.model import GapModel
from qlog.gap.residuals import lowpass
from qlog.signal.smoothing import savgol_derivative
from qlog.units import G0_M_S2

__all__ = ["flight_conditions", "localise"]

_AXES = "xyz"


def flight_conditions(model: GapModel, tau_s: float) -> dict[str, np.ndarray]:
    """Measured quantities (Na,) or (Na, 3) on the analysis grid, low-passed like the IMU channels."""
    p = model.prep
    sos = p.sos.get("rotational", next(iter(p.sos.values())))
    f_w, w_r = model.rotor_means(tau_s, 0.0)
    thrust = f_w.sum(axis=1) / model.mass
    out: dict[str, np.ndarray] = {
        "thrust_level": p.to_a(lowpass(thrust, sos)) / G0_M_S2,
        "rotor_accel_rad_s2": np.abs(p.to_a(savgol_derivative(p.t_w, lowpass(w_r, sos), 4.5 / p.work_hz, 2))),
        "rate_b_rad_s": p.to_a(lowpass(p.rate_w, sos)),
    }
    out["yaw_rate_abs_rad_s"] = np.abs(out["rate_b_rad_s"][:, 2])
    if p.ang_accel_w is not None:
        out["ang_accel_b_rad_s2"] = p.to_a(p.ang_accel_w)
    out["thrust_rate_m_s3"] = savgol_derivative(p.t_a, out["thrust_level"] * G0_M_S2, 4.5 / (p.work_hz / p.step), 2)
    if p.odometry is not None:
        q, v = p.odometry_at(p.t_w)
        q, v = p.to_a(q), p.to_a(lowpass(v, sos))
        out["vel_b_m_s"] = rot.rotate_inverse(q, v)
        out["speed_m_s"] = np.linalg.norm(v, axis=1)
        z_b = rot.rotate(q, np.broadcast_to([0.0, 0.0, 1.0], (len(q), 3)))
        out["tilt_deg"] = np.degrees(np.arccos(np.clip(z_b[:, 2], -1.0, 1.0)))
    return out


def _segments(t: np.ndarray, excess: np.ndarray, ok: np.ndarray, min_s: float = 0.3) -> list[tuple[int, int]]:
    flag = excess & ok
    idx = np.flatnonzero(np.diff(np.concatenate([[0], flag.astype(int), [0]])))
    runs = [(int(a), int(b)) for a, b in zip(idx[::2], idx[1::2])]
    merged: list[tuple[int, int]] = []
    for a, b in runs:
        if merged and t[a] - t[merged[-1][1] - 1] < min_s:
            merged[-1] = (merged[-1][0], b)
        else:
            merged.append((a, b))
    return [(a, b) for a, b in merged if t[b - 1] - t[a] >= min_s]


def localise(model: GapModel, errors: dict[str, np.ndarray], mask: np.ndarray, tau_s: float,
             window_s: float = 0.5, factor: float = 2.0) -> dict[str, Any]:
    """Localise the residual per channel.

    Parameters
    ----------
    model : the gap model
    errors : channel -> (Na, 3) measured minus predicted (the base model)
    mask : (Na,) usable rows
    tau_s : the base rotor lag (for the rotor conditions)
    window_s : moving-RMS window for time segments
    factor : a segment is where the moving RMS exceeds ``factor`` x the noise floor

    Returns
    -------
    {channel: {axes: {x: {rms, floor, ratio}}, segments: [...], conditions: {...}, correlations: [...]}}
    """
    p = model.prep
    t = p.t_a
    cond = flight_conditions(model, tau_s)
    n_win = max(1, round(window_s * p.work_hz / p.step))
    kern = np.ones(n_win) / n_win
    out: dict[str, Any] = {"basis": "nominal-model residual, all usable samples (training and held-out)"}
    for ch, r in errors.items():
        floor = p.noise_floor.get(ch)
        rm = r[mask]
        rms = np.sqrt(np.mean(rm ** 2, axis=0))
        axes = {a: {"rms": float(rms[j]), "floor": None if floor is None else float(floor[j]),
                    "ratio": None if floor is None or floor[j] <= 0 else float(rms[j] / floor[j])} for j, a in enumerate(_AXES)}
        mov = np.sqrt(np.column_stack([np.convolve(r[:, j] ** 2, kern, mode="same") for j in range(3)]))
        ref = floor if floor is not None else rms
        excess_ax = mov > factor * np.maximum(ref, 1e-12)
        segs: list[dict[str, Any]] = []
        for a, b in _segments(t, excess_ax.any(axis=1), mask):
            seg_rms = np.sqrt(np.mean(r[a:b] ** 2, axis=0))
            segs.append({"t_start_s": float(t[a]), "t_end_s": float(t[b - 1]),
                         "axes": [_AXES[j] for j in range(3) if excess_ax[a:b, j].mean() > 0.5] or
                         [_AXES[int(np.argmax(seg_rms / np.maximum(ref, 1e-12)))]],
                         "rms": [float(x) for x in seg_rms]})
        segs.sort(key=lambda s: -max(s["rms"]))
        conditions = {}
        mag = np.linalg.norm(r, axis=1)
        for name, q in cond.items():
            if q.ndim != 1:
                continue
            qm, mm = q[mask], mag[mask]
            edges = np.quantile(qm, [0.0, 0.25, 0.5, 0.75, 1.0])
            if edges[-1] - edges[0] <= 1e-12:
                continue
            b = np.clip(np.searchsorted(edges, qm, side="right") - 1, 0, 3)
            conditions[name] = {"quartile_edges": [float(x) for x in edges],
                                "rms_per_quartile": [float(np.sqrt(np.mean(mm[b == i] ** 2))) if np.any(b == i) else None
                                                     for i in range(4)]}
        corr: list[dict[str, Any]] = []
        for name, q in cond.items():
            cols = [q] if q.ndim == 1 else [q[:, j] for j in range(q.shape[1])]
            for j, col in enumerate(cols):
                label = name if q.ndim == 1 else f"{name}[{_AXES[j]}]"
                x = col[mask]
                if np.std(x) <= 1e-12:
                    continue
                for k in range(3):
                    y = rm[:, k]
                    if np.std(y) <= 1e-12:
                        continue
                    rho = float(np.corrcoef(x, y)[0, 1])
                    corr.append({"axis": _AXES[k], "quantity": label, "pearson": rho})
        corr.sort(key=lambda c: -abs(c["pearson"]))
        out[ch] = {"axes": axes, "segments": segs[:10], "n_segments": len(segs), "conditions": conditions,
                   "correlations": corr[:6]}
    return out
