"""Hamilton quaternion algebra, scalar first (w, x, y, z).

``q_ab`` maps vectors in frame b into frame a: ``v_a = rotate(q_ab, v_b)``.
Arrays are time-major: quaternions (N, 4), vectors (N, 3); a single
quaternion (4,) broadcasts. Scalar-last (x, y, z, w) exists only behind
:func:`from_xyzw` / :func:`to_xyzw`, for the ROS / scipy / Rerun adapters.
"""

from __future__ import annotations

import numpy as np


def normalize(q: np.ndarray) -> np.ndarray:
    """Unit quaternions with the canonical sign w >= 0. (..., 4) -> (..., 4)."""
    q = np.asarray(q, dtype=float)
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(n == 0):
        raise ValueError("zero-norm quaternion")
    q = q / n
    return np.where(q[..., :1] < 0, -q, q)


def multiply(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Hamilton product p * q. (..., 4) x (..., 4) -> (..., 4)."""
    p = np.asarray(p, dtype=float)
    q = np.asarray(q, dtype=float)
    pw, px, py, pz = np.moveaxis(p, -1, 0)
    qw, qx, qy, qz = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw,
        ],
        axis=-1,
    )


def conjugate(q: np.ndarray) -> np.ndarray:
    """Inverse of a unit quaternion. (..., 4) -> (..., 4)."""
    q = np.asarray(q, dtype=float)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices R_ab from q_ab. (..., 4) -> (..., 3, 3)."""
    q = np.asarray(q, dtype=float)
    w, x, y, z = np.moveaxis(q, -1, 0)
    r = np.empty(q.shape[:-1] + (3, 3))
    r[..., 0, 0] = 1 - 2 * (y * y + z * z)
    r[..., 0, 1] = 2 * (x * y - w * z)
    r[..., 0, 2] = 2 * (x * z + w * y)
    r[..., 1, 0] = 2 * (x * y + w * z)
    r[..., 1, 1] = 1 - 2 * (x * x + z * z)
    r[..., 1, 2] = 2 * (y * z - w * x)
    r[..., 2, 0] = 2 * (x * z - w * y)
    r[..., 2, 1] = 2 * (y * z + w * x)
    r[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return r


def from_matrix(r: np.ndarray) -> np.ndarray:
    """Quaternions q_ab from rotation matrices R_ab. (..., 3, 3) -> (..., 4), w >= 0."""
    r = np.asarray(r, dtype=float)
    m00, m11, m22 = r[..., 0, 0], r[..., 1, 1], r[..., 2, 2]
    # Shepperd's method: pick the largest diagonal combination for stability.
    cand = np.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], -1)
    k = np.argmax(cand, axis=-1)
    s = np.sqrt(np.maximum(np.take_along_axis(cand, k[..., None], -1)[..., 0], 1e-300)) * 2.0
    q = np.empty(r.shape[:-2] + (4,))
    a = [
        (s / 4, (r[..., 2, 1] - r[..., 1, 2]) / s, (r[..., 0, 2] - r[..., 2, 0]) / s, (r[..., 1, 0] - r[..., 0, 1]) / s),
        ((r[..., 2, 1] - r[..., 1, 2]) / s, s / 4, (r[..., 0, 1] + r[..., 1, 0]) / s, (r[..., 0, 2] + r[..., 2, 0]) / s),
        ((r[..., 0, 2] - r[..., 2, 0]) / s, (r[..., 0, 1] + r[..., 1, 0]) / s, s / 4, (r[..., 1, 2] + r[..., 2, 1]) / s),
        ((r[..., 1, 0] - r[..., 0, 1]) / s, (r[..., 0, 2] + r[..., 2, 0]) / s, (r[..., 1, 2] + r[..., 2, 1]) / s, s / 4),
    ]
    for i in range(4):
        sel = k == i
        for j in range(4):
            q[..., j] = np.where(sel, a[i][j], q[..., j]) if i else a[i][j]
    return normalize(q)


def rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors: v_a = R(q_ab) v_b. (..., 4), (..., 3) -> (..., 3)."""
    q = np.asarray(q, dtype=float)
    v = np.asarray(v, dtype=float)
    w = q[..., :1]
    u = q[..., 1:]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def rotate_inverse(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors by the inverse: v_b = R(q_ab)^T v_a."""
    return rotate(conjugate(q), v)


def exp(rotvec: np.ndarray) -> np.ndarray:
    """Quaternion of a rotation vector (axis * angle, rad). (..., 3) -> (..., 4)."""
    rv = np.asarray(rotvec, dtype=float)
    angle = np.linalg.norm(rv, axis=-1, keepdims=True)
    half = 0.5 * angle
    # sin(x/2)/x with its series near zero.
    k = np.where(angle > 1e-8, np.sin(half) / np.where(angle > 1e-8, angle, 1.0), 0.5 - angle**2 / 48.0)
    return np.concatenate([np.cos(half), rv * k], axis=-1)


def log(q: np.ndarray) -> np.ndarray:
    """Rotation vector of a unit quaternion (shortest rotation). (..., 4) -> (..., 3)."""
    q = normalize(q)
    v = q[..., 1:]
    s = np.linalg.norm(v, axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(s, q[..., :1])
    k = np.where(s > 1e-12, angle / np.where(s > 1e-12, s, 1.0), 2.0)
    return v * k


def slerp(t_new: np.ndarray, t: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Spherical linear interpolation of a quaternion series at times t_new.

    Parameters
    ----------
    t_new : (M,) float, s
    t : (N,) float, s, strictly increasing
    q : (N, 4) quaternions (w, x, y, z)

    Returns
    -------
    (M, 4) quaternions; times outside [t[0], t[-1]] are held at the ends.
    """
    t = np.asarray(t, dtype=float)
    q = np.asarray(q, dtype=float)
    t_new = np.clip(np.asarray(t_new, dtype=float), t[0], t[-1])
    if len(t) == 1:
        return np.repeat(q[:1], len(t_new), axis=0)
    i = np.clip(np.searchsorted(t, t_new, side="right") - 1, 0, len(t) - 2)
    h = ((t_new - t[i]) / (t[i + 1] - t[i]))[:, None]
    q0, q1 = q[i], q[i + 1]
    d = multiply(conjugate(q0), q1)
    d = np.where(d[:, :1] < 0, -d, d)
    return normalize(multiply(q0, exp(h * log(d))))


def from_xyzw(q_xyzw: np.ndarray) -> np.ndarray:
    """Scalar-last (ROS, scipy, Rerun) -> scalar-first (w, x, y, z)."""
    q = np.asarray(q_xyzw, dtype=float)
    return q[..., [3, 0, 1, 2]]


def to_xyzw(q_wxyz: np.ndarray) -> np.ndarray:
    """Scalar-first (w, x, y, z) -> scalar-last (x, y, z, w)."""
    q = np.asarray(q_wxyz, dtype=float)
    return q[..., [1, 2, 3, 0]]


def from_euler_zyx(yaw: np.ndarray, pitch: np.ndarray, roll: np.ndarray) -> np.ndarray:
    """q_wb from ZYX Euler angles (rad): R = Rz(yaw) Ry(pitch) Rx(roll)."""
    yaw, pitch, roll = (np.asarray(a, dtype=float) for a in (yaw, pitch, roll))
    qz = np.stack([np.cos(yaw / 2), 0 * yaw, 0 * yaw, np.sin(yaw / 2)], -1)
    qy = np.stack([np.cos(pitch / 2), 0 * pitch, np.sin(pitch / 2), 0 * pitch], -1)
    qx = np.stack([np.cos(roll / 2), np.sin(roll / 2), 0 * roll, 0 * roll], -1)
    return normalize(multiply(multiply(qz, qy), qx))


def to_euler_zyx(q: np.ndarray) -> np.ndarray:
    """ZYX Euler angles (..., 3) as (roll, pitch, yaw) in rad from q_wb."""
    r = to_matrix(q)
    yaw = np.arctan2(r[..., 1, 0], r[..., 0, 0])
    pitch = np.arcsin(np.clip(-r[..., 2, 0], -1.0, 1.0))
    roll = np.arctan2(r[..., 2, 1], r[..., 2, 2])
    return np.stack([roll, pitch, yaw], -1)


# Fixed frame changes used by importers (documented in schemas/conventions.md).
Q_ENU_NED = normalize(np.array([0.0, np.sqrt(0.5), np.sqrt(0.5), 0.0]))
"""q mapping NED vectors into ENU: (n, e, d) -> (e, n, -d)."""
Q_FRD_FLU = np.array([0.0, 1.0, 0.0, 0.0])
"""q mapping FLU vectors into FRD (a rotation of pi about x); its own inverse."""


def ned_to_enu(v: np.ndarray) -> np.ndarray:
    """World vectors NED -> ENU: (n, e, d) -> (e, n, -d). (..., 3)."""
    v = np.asarray(v, dtype=float)
    return np.stack([v[..., 1], v[..., 0], -v[..., 2]], -1)


def frd_to_flu(v: np.ndarray) -> np.ndarray:
    """Body vectors FRD -> FLU: (x, y, z) -> (x, -y, -z). (..., 3)."""
    v = np.asarray(v, dtype=float)
    return np.stack([v[..., 0], -v[..., 1], -v[..., 2]], -1)


def q_ned_frd_to_enu_flu(q_ned_frd: np.ndarray) -> np.ndarray:
    """Attitude q_(NED<-FRD) (PX4, ArduPilot) -> q_(ENU<-FLU), canonical sign."""
    return normalize(multiply(multiply(Q_ENU_NED, q_ned_frd), Q_FRD_FLU))
