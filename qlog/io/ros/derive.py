"""Velocity and body rates of a pose series (motion capture) by local quadratic fits on uneven stamps."""

from __future__ import annotations

import numpy as np

from qlog import rotations as rot

DERIVATIVE_HALF_WINDOW_S = 0.02
"""Half-width of the local quadratic fit that differentiates motion-capture poses (±20 ms)."""

DERIVATIVE_GAP_FACTOR = 20.0
DERIVATIVE_MAX_STEP_S = 1.0
"""A stamp step longer than both DERIVATIVE_GAP_FACTOR median periods and DERIVATIVE_MAX_STEP_S ends a
fit run: a motion-capture dropout is bridged, a wild stamp or a pause of the recording is not."""


def local_derivative(t_s: np.ndarray, x: np.ndarray,
                     half_window_s: float = DERIVATIVE_HALF_WINDOW_S) -> np.ndarray:
    """dx/dt by a noncausal local quadratic least-squares fit (Savitzky-Golay on uneven stamps).

    Parameters
    ----------
    t_s : (N,) strictly increasing stamps, s
    x : (N, d) samples
    half_window_s : each fit spans about ±half_window_s (at least one neighbour each side)

    Returns
    -------
    (N, d) derivative; windows are shifted inwards at the ends, never padded. A fit never spans a
    step longer than ``DERIVATIVE_GAP_FACTOR`` median periods and ``DERIVATIVE_MAX_STEP_S`` (a wild
    stamp sorted to an end, a recording pause): the runs between such steps are fitted separately, a
    run of two samples gets their difference quotient and a sample alone in its run gets NaN.
    """
    t = np.asarray(t_s, dtype=float)
    x = np.asarray(x, dtype=float)
    n = t.size
    out = np.full(x.shape, np.nan)
    if n < 2:
        return out
    steps = np.diff(t)
    if not np.all(steps > 0):
        raise ValueError("t_s must be strictly increasing")
    dt = float(np.median(steps))
    k = max(1, round(half_window_s / dt))
    cuts = np.flatnonzero(steps > max(DERIVATIVE_GAP_FACTOR * dt, DERIVATIVE_MAX_STEP_S)) + 1
    for lo, hi in zip([0, *cuts.tolist()], [*cuts.tolist(), n]):
        if hi - lo > 1:
            out[lo:hi] = _quadratic_slope(t[lo:hi], x[lo:hi], k)
    return out


def _quadratic_slope(t: np.ndarray, x: np.ndarray, k: int) -> np.ndarray:
    """Slope at every sample of a run (>= 2 samples) from the quadratic fit of its 2k+1 neighbours.

    Each window's stamps are scaled by its own span, so the normal equations are well conditioned
    whatever the clock's offset or spacing; a window that is still degenerate (stamps clustered far
    below the span) takes the straight-line least-squares slope, defined for any distinct stamps.
    """
    n = t.size
    k = min(k, (n - 1) // 2)
    if k == 0:
        d = (x[1] - x[0]) / (t[1] - t[0])
        return np.repeat(d[None], n, axis=0)
    w = 2 * k + 1
    start = np.clip(np.arange(n) - k, 0, n - w)
    idx = start[:, None] + np.arange(w)
    tau = t[idx] - t[:, None]                                   # (N, w)
    span = np.max(np.abs(tau), axis=1, keepdims=True)
    tau = tau / span
    tau2 = tau * tau
    s = [np.full(n, float(w)), tau.sum(axis=1), tau2.sum(axis=1), (tau2 * tau).sum(axis=1),
         (tau2 * tau2).sum(axis=1)]
    ata = np.stack([s[0], s[1], s[2], s[1], s[2], s[3], s[2], s[3], s[4]], axis=1).reshape(n, 3, 3)
    xw = x[idx]                                                  # (N, w, d)
    atx = np.stack([xw.sum(axis=1), np.einsum("nw,nwd->nd", tau, xw), np.einsum("nw,nwd->nd", tau2, xw)],
                   axis=1)
    # det over the diagonal product (Hadamard ratio, 1 for orthogonal columns): near 0 = degenerate window
    ok = np.linalg.det(ata) > 1e-10 * s[0] * s[2] * s[4]
    out = np.empty((n, x.shape[1]))
    if ok.any():
        out[ok] = np.linalg.solve(ata[ok], atx[ok])[:, 1, :] / span[ok]
    if not ok.all():
        tw = tau[~ok] - tau[~ok].mean(axis=1, keepdims=True)
        xw = x[idx[~ok]] - x[idx[~ok]].mean(axis=1, keepdims=True)
        out[~ok] = np.einsum("nw,nwd->nd", tw, xw) / np.sum(tw * tw, axis=1)[:, None] / span[~ok]
    return out


def derive_motion(t_s: np.ndarray, pos_w_m: np.ndarray,
                  q_wb: np.ndarray | None) -> tuple[np.ndarray, np.ndarray | None]:
    """World velocity and body rates from a pose series (both noncausal, see :func:`local_derivative`).

    rate_b = 2 vec(q_wb^* ⊗ dq_wb/dt), with the quaternion sign made continuous first. Without
    ``q_wb`` (orientation unavailable) the rates are None. Rows NaN where the derivative is undefined.
    """
    vel = local_derivative(t_s, pos_w_m)
    if q_wb is None:
        return vel, None
    q = rot.normalize(q_wb)
    flips = np.concatenate([[1.0], np.sign(np.sum(q[1:] * q[:-1], axis=1))])
    q = q * np.cumprod(np.where(flips == 0, 1.0, flips))[:, None]
    qdot = local_derivative(t_s, q)
    rate = 2.0 * rot.multiply(rot.conjugate(q), qdot)[:, 1:]
    return vel, rate
