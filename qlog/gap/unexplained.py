"""What the named effects leave: noise-like or structured, and an unnamed SSGPR fallback.

Whiteness: per held-out block, the residual of a differentiated channel is first
integrated (its noise is differentiated white noise, so the integral is white), the block
mean removed, the series decimated to 2 fc (the low-pass's correlation gone) and
concatenated; a Ljung-Box test (10 lags) per axis. A channel is "structured" when some axis
rejects whiteness at p < 0.001 AND its held-out RMS exceeds 1.25 x the noise floor (a
coloured residual at the noise level is not worth a model), else "noise-like".

Fallback: for a structured channel, a Sparse Spectrum GP (:class:`qlog.models.SparseSpectrumGP`)
of the residual on measured states, fitted on the training blocks and scored on the
held-out ones. It is labelled unnamed: not a physical effect and not in the fitted vehicle.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from qlog.gap.residuals import Prepared
from qlog.gap.stats import ljung_box

__all__ = ["ssgpr_fallback", "whiteness"]

P_WHITE = 1e-3
FLOOR_FACTOR = 1.25
MIN_SAMPLES = 20


def _blocks(rows: np.ndarray) -> list[slice]:
    idx = np.flatnonzero(np.diff(np.concatenate([[0], rows.astype(int), [0]])))
    return [slice(int(a), int(b)) for a, b in zip(idx[::2], idx[1::2])]


def whiteness(prep: Prepared, channel: str, errors: np.ndarray, rows: np.ndarray) -> dict[str, Any]:
    """Whiteness verdict of one channel's residual (Na, 3) on ``rows`` (held-out)."""
    fa = prep.work_hz / prep.step
    dec = max(1, round(fa / (2.0 * prep.fc_hz[channel])))
    integrate = channel in ("translational", "rotational")
    parts = []
    for b in _blocks(rows):
        x = errors[b]
        if x.shape[0] < 4 * dec:
            continue
        if integrate:
            x = np.cumsum(x, axis=0) / fa
        parts.append((x - x.mean(axis=0))[::dec])
    if not parts:
        return {"verdict": None, "why": "held-out blocks too short"}
    series = np.concatenate(parts)
    if series.shape[0] < MIN_SAMPLES:
        return {"verdict": None, "why": f"{series.shape[0]} independent held-out samples; {MIN_SAMPLES} needed"}
    p_vals = [ljung_box(series[:, j], 10)[1] for j in range(3)]
    rms = float(np.sqrt(np.mean(np.sum(errors[rows] ** 2, axis=1))))
    floor = prep.noise_floor.get(channel)
    floor_rms = None if floor is None else float(np.sqrt(np.sum(floor ** 2)))
    coloured = min(p_vals) < P_WHITE
    above = floor_rms is None or rms > FLOOR_FACTOR * floor_rms
    return {"verdict": "structured" if coloured and above else "noise-like", "ljung_box_p": p_vals,
            "heldout_rms": rms, "noise_floor_rms": floor_rms, "integrated_before_test": integrate,
            "decimated_hz": fa / dec}


def ssgpr_fallback(inputs: dict[str, np.ndarray], errors: np.ndarray, train: np.ndarray, test: np.ndarray,
                   seed: int = 0, max_rows: int = 3000) -> dict[str, Any]:
    """Fit an SSGPR of the residual (Na, 3) on the measured inputs; held-out RMS before and after."""
    from qlog.models import SparseSpectrumGP
    names, cols = [], []
    for k, v in inputs.items():
        v2 = v[:, None] if v.ndim == 1 else v
        for j in range(v2.shape[1]):
            names.append(k if v2.shape[1] == 1 else f"{k}[{'xyz'[j]}]")
            cols.append(v2[:, j])
    x = np.column_stack(cols)
    tr = np.flatnonzero(train)
    if tr.size > max_rows:
        tr = tr[np.linspace(0, tr.size - 1, max_rows).astype(int)]
    y = -errors  # the model's missing part: measured - predicted
    gp = SparseSpectrumGP(n_features=50, n_restarts=0, random_state=seed, max_iter=60, n_optimize_samples=1500)
    gp.fit(x[tr], y[tr])
    pred = gp.predict(x[test])
    before = float(np.sqrt(np.mean(np.sum(y[test] ** 2, axis=1))))
    after = float(np.sqrt(np.mean(np.sum((y[test] - pred) ** 2, axis=1))))
    return {"heldout_before": before, "heldout_after": after,
            "reduction_pct": 100.0 * (1.0 - after / before) if before > 0 else 0.0, "inputs": names}
