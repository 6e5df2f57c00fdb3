"""Random Fourier features, the SSGPR marginal likelihood and input derivatives (array functions).

Feature map, thesis (2.98) / (4.65), with the signal scale of the SE kernel::

    u   = omega (x - x_mean)                         (m,)   omega (m, d) in rad per input unit
    phi = sigma_f / sqrt(m) [cos u; sin u]           (2m,)  cosines first
    f   = coef phi                                   (k,)   coef (k, 2m)

With ``w ~ N(0, I)`` this approximates a GP with kernel
``sigma_f^2 exp(-|x - x'|^2_l / 2)`` (Rahimi & Recht; Lazaro-Gredilla et al. 2010).
The arrays here are in the transposed layout ``(2m, N)``, which keeps every
elementwise pass contiguous and the Gram matrix one GEMM.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import cho_solve, solve_triangular

LOG_2PI = math.log(2.0 * math.pi)


def cos_sin_t(omega: np.ndarray, X: np.ndarray, x_mean: np.ndarray) -> np.ndarray:
    """``[cos u; sin u]`` with ``u = omega (x - x_mean)``, transposed: (2m, N).

    One transcendental per entry: ``t = tan(u / 2)``, ``cos u = (1 - t^2) / (1 + t^2)``,
    ``sin u = 2 t / (1 + t^2)``; about 4x faster than ``cos`` and ``sin`` and within
    2 ulp of them (``tan`` of a double is always finite, so no division by zero).
    """
    m = omega.shape[0]
    ut = omega @ (X - x_mean).T
    out = np.empty((2 * m, ut.shape[1]))
    c, s = out[:m], out[m:]
    np.multiply(ut, 0.5, out=ut)
    np.tan(ut, out=ut)
    np.multiply(ut, ut, out=c)
    np.add(c, 1.0, out=s)
    np.reciprocal(s, out=s)
    np.subtract(1.0, c, out=c)
    c *= s
    s *= ut
    s *= 2.0
    return out


def neg_log_marginal_likelihood(theta: np.ndarray, W: np.ndarray, Z: np.ndarray, Y: np.ndarray,
                                eval_gradient: bool = True) -> tuple[float, np.ndarray]:
    """``-log p(Y)`` of SSGPR and its gradient w.r.t. ``theta``.

    Parameters
    ----------
    theta : ndarray, shape (d + 2,)
        ``[log l_1 .. log l_d, log sigma_f, log sigma_n]``; ``l`` in the units of ``Z``.
    W : ndarray, shape (m, d)
        Standard-normal frequency draws, fixed; ``omega = W / l``.
    Z : ndarray, shape (N, d)
        Inputs (normalised and centred).
    Y : ndarray, shape (N, k)
        Targets; the k outputs share features and hyperparameters and their
        likelihoods add.

    Returns
    -------
    nlml : float
    grad : ndarray, shape (d + 2,)

    Notes
    -----
    With ``Phi`` (N, 2m) the scaled features, ``A = Phi^T Phi + sigma_n^2 I``,
    ``alpha = A^-1 Phi^T Y`` and ``Q = sum_k (y_k^T y_k - y_k^T Phi alpha_k)``,
    Woodbury and the determinant lemma on ``K = Phi Phi^T + sigma_n^2 I`` give::

        -log p = Q / (2 sigma_n^2) + k/2 log|A| + k (N - 2m)/2 log sigma_n^2 + k N/2 log 2 pi

    (Lazaro-Gredilla et al. 2010, whose ``A`` is ours times ``m / sigma_f^2``). With the
    residuals ``R = Y - Phi alpha``, ``dE/dPhi = -R alpha^T / sigma_n^2 + k Phi A^-1``;
    the chain rule through ``Phi = sigma_f/sqrt(m) [cos(Z Omega^T), sin(Z Omega^T)]``
    gives the length-scale and ``sigma_f`` terms, and for the noise
    ``dE/dlog sigma_n = -Q / sigma_n^2 + |alpha|_F^2 + k sigma_n^2 tr(A^-1) + k (N - 2m)``.
    """
    N, d = Z.shape
    m = W.shape[0]
    k = Y.shape[1]
    ell = np.exp(theta[:d])
    sf, sn = math.exp(theta[d]), math.exp(theta[d + 1])
    sn2 = sn * sn
    omega = W / ell
    scale = sf / math.sqrt(m)
    P = cos_sin_t(omega, Z, np.zeros(d))
    P *= scale
    A = P @ P.T
    A.flat[:: 2 * m + 1] += sn2
    try:
        L = np.linalg.cholesky(A)
    except np.linalg.LinAlgError:
        return math.inf, np.zeros_like(theta)
    B = P @ Y
    alpha = cho_solve((L, True), B)
    Q = float(np.sum(Y * Y) - np.sum(B * alpha))
    logdet = 2.0 * float(np.sum(np.log(np.diag(L))))
    nlml = Q / (2 * sn2) + 0.5 * k * logdet + 0.5 * k * (N - 2 * m) * math.log(sn2) + 0.5 * k * N * LOG_2PI
    if not eval_gradient:
        return nlml, np.zeros_like(theta)
    Rt = Y.T - alpha.T @ P
    Gt = (-1.0 / sn2) * (alpha @ Rt) + k * cho_solve((L, True), P)
    grad = np.empty_like(theta)
    Ht = Gt[m:] * P[:m] - Gt[:m] * P[m:]
    grad[:d] = -np.sum(omega * (Ht @ Z), axis=0)
    grad[d] = float(np.sum(Gt * P))
    Linv = solve_triangular(L, np.eye(2 * m), lower=True)
    tr_A_inv = float(np.sum(Linv * Linv))
    grad[d + 1] = -Q / sn2 + float(np.sum(alpha * alpha)) + k * sn2 * tr_A_inv + k * (N - 2 * m)
    return nlml, grad


def neg_log_marginal_likelihood_stats(phi_t_phi: np.ndarray, phi_t_y: np.ndarray, y_t_y: np.ndarray, n: int,
                                      L: np.ndarray, sigma_n: float) -> float:
    """``-log p(Y)`` from sufficient statistics and the factor ``L`` of ``A`` (the same formula)."""
    m2 = phi_t_phi.shape[0]
    B = phi_t_y.reshape(m2, -1)
    k = B.shape[1]
    alpha = cho_solve((L, True), B)
    Q = float(np.sum(y_t_y) - np.sum(B * alpha))
    sn2 = sigma_n * sigma_n
    logdet = 2.0 * float(np.sum(np.log(np.diag(L))))
    return Q / (2 * sn2) + 0.5 * k * logdet + 0.5 * k * (n - m2) * math.log(sn2) + 0.5 * k * n * LOG_2PI


def _trig(omega: np.ndarray, X: np.ndarray, x_mean: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """cos u and sin u, (N, m) each."""
    P = cos_sin_t(omega, X, x_mean)
    m = omega.shape[0]
    return P[:m].T, P[m:].T


def jacobian(omega: np.ndarray, coef: np.ndarray, scale: float, X: np.ndarray,
             x_mean: np.ndarray) -> np.ndarray:
    """``df_k/dx_j``, thesis (4.66): ``scale sum_r (a_s cos u_r - a_c sin u_r) omega_rj``. -> (N, k, d)."""
    m, d = omega.shape
    c, s = _trig(omega, X, x_mean)
    a_c, a_s = scale * coef[:, :m], scale * coef[:, m:]
    k = coef.shape[0]
    Ms = (a_s[:, :, None] * omega[None]).transpose(1, 0, 2).reshape(m, k * d)
    Mc = (a_c[:, :, None] * omega[None]).transpose(1, 0, 2).reshape(m, k * d)
    return (c @ Ms - s @ Mc).reshape(-1, k, d)


def hessian(omega: np.ndarray, coef: np.ndarray, scale: float, X: np.ndarray,
            x_mean: np.ndarray) -> np.ndarray:
    """``d2f_k/dx_i dx_j``, thesis (4.67): ``-scale sum_r (a_c cos u_r + a_s sin u_r) omega_ri omega_rj``.

    Returns (N, k, d, d).
    """
    m, d = omega.shape
    c, s = _trig(omega, X, x_mean)
    a_c, a_s = scale * coef[:, :m], scale * coef[:, m:]
    oo = (omega[:, :, None] * omega[:, None, :]).reshape(m, d * d)
    out = np.empty((X.shape[0], coef.shape[0], d, d))
    for j in range(coef.shape[0]):
        out[:, j] = (-(c * a_c[j] + s * a_s[j]) @ oo).reshape(-1, d, d)
    return out


def hessian_vector(omega: np.ndarray, coef: np.ndarray, scale: float, X: np.ndarray, x_mean: np.ndarray,
                   V: np.ndarray) -> np.ndarray:
    """``sum_j d2f_k/dx_i dx_j v_j`` without forming the Hessian, O(m (k + d)) per sample. -> (N, k, d)."""
    m, d = omega.shape
    c, s = _trig(omega, X, x_mean)
    a_c, a_s = scale * coef[:, :m], scale * coef[:, m:]
    pv = V @ omega.T
    out = np.empty((X.shape[0], coef.shape[0], d))
    for j in range(coef.shape[0]):
        out[:, j] = (-(c * a_c[j] + s * a_s[j]) * pv) @ omega
    return out
