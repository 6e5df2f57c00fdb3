"""Fit speed and hold-out error: qlog SSGPR from sufficient statistics vs scikit-learn, side by side.

Target (synthetic, physically flavoured): the acceleration disturbance of a
quadrotor with body-frame quadratic and linear drag, ``a = -c |v| v - d v`` plus
0.2 m/s^2 noise, as a function of the world velocity v (uniform in +-12 m/s).

Methods, all with the same kernel hyperparameters (optimised once by qlog on a
5,000-sample subset, timed separately):

1. qlog ``SparseSpectrumGP`` (50 frequencies = 100 basis functions) fitted on all
   1,000,000 samples from chunked sufficient statistics (``init_features`` +
   ``stats`` + ``fit_stats``): the target is <= 2 s.
2. scikit-learn ``RBFSampler(n_components=100)`` + ``Ridge`` on the same samples:
   the same kernel approximation with the same number of basis functions
   (inputs divided by the length scales; ``alpha = sigma_n^2 / sigma_f^2``).
3. scikit-learn ``GaussianProcessRegressor`` (exact GP, the same SE kernel and
   noise, no optimiser) on a 5,000-sample subset.

scikit-learn is used by this benchmark only (it is not a qlog dependency); the
comparisons are skipped if it is not installed. Every method runs with the same
number of BLAS threads (``--blas-threads``, default 1: on this shared 2-core
machine OpenBLAS threads spin-wait and a busy neighbour makes two threads 10x
slower than one; 0 keeps the library default). Run::

    python benchmarks/bench_fit.py [--samples 1000000] [--repeat 3] [--blas-threads 1]
"""

from __future__ import annotations

import argparse
import contextlib
import os
import time

import numpy as np

from qlog.models import SparseSpectrumGP

C_QUAD = np.array([0.03, 0.03, 0.06])  # 1/m
D_LIN = np.array([0.25, 0.25, 0.10])  # 1/s
NOISE = 0.2  # m/s^2


def disturbance(v: np.ndarray) -> np.ndarray:
    """Drag acceleration (N, 3) m/s^2 of world velocity v (N, 3) m/s (level flight, body = world)."""
    return -C_QUAD * np.abs(v) * v - D_LIN * v


def make_data(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    v = rng.uniform(-12.0, 12.0, (n, 3))
    return v, disturbance(v) + NOISE * rng.standard_normal((n, 3))


def timed(fn, repeat: int):
    best, out = np.inf, None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def rms(pred: np.ndarray, y: np.ndarray) -> float:
    return float(np.sqrt(np.mean((pred - y) ** 2)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=1_000_000)
    ap.add_argument("--gp-samples", type=int, default=5_000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--blas-threads", type=int, default=1)
    args = ap.parse_args()
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        threadpool_limits = None
    limit = contextlib.nullcontext()
    if args.blas_threads > 0 and threadpool_limits is not None:
        limit = threadpool_limits(args.blas_threads, user_api="blas")
    with limit:
        run(args)


def run(args: argparse.Namespace) -> None:

    X, y = make_data(args.samples, seed=0)
    Xh, yh = make_data(100_000, seed=1)
    fh = disturbance(Xh)
    print(f"{args.samples:,} samples x 3 inputs -> 3 outputs; hold-out 100,000; noise {NOISE} m/s^2; "
          f"{os.cpu_count()} cores; BLAS threads {args.blas_threads or 'default'}; numpy {np.__version__}; "
          f"load average {os.getloadavg()[0]:.1f}")

    t_opt, hyp = timed(lambda: SparseSpectrumGP(n_features=50, n_restarts=1, n_optimize_samples=5000)
                       .fit(X[:5000], y[:5000]), 1)
    ls, sf, sn = hyp.length_scales_, hyp.sigma_f_, hyp.sigma_n_
    print(f"hyperparameters (qlog, 5,000-sample subset, {t_opt:.1f} s): length scales {np.round(ls, 2)} m/s, "
          f"sigma_f {sf:.3f}, sigma_n {sn:.3f} m/s^2\n")

    def fit_qlog() -> SparseSpectrumGP:
        gp = SparseSpectrumGP(n_features=50, length_scales=ls, sigma_f=sf, sigma_n=sn, optimize=False)
        gp.init_features(X[:50_000])
        return gp.fit_stats(gp.stats(X, y, chunk_rows=50_000))

    rows = []
    t_q, gp = timed(fit_qlog, args.repeat)
    p = gp.predict(Xh)
    rows.append(("qlog SSGPR, sufficient stats", args.samples, t_q, rms(p, yh), rms(p, fh)))
    try:
        from sklearn.gaussian_process import GaussianProcessRegressor
        from sklearn.gaussian_process.kernels import RBF, ConstantKernel
        from sklearn.kernel_approximation import RBFSampler
        from sklearn.linear_model import Ridge
    except ImportError:
        print("scikit-learn is not installed: comparisons skipped (pip install scikit-learn; benchmark only)")
    else:
        def fit_sklearn():
            rbf = RBFSampler(gamma=0.5, n_components=100, random_state=0)
            ridge = Ridge(alpha=sn ** 2 / sf ** 2, fit_intercept=False)
            ridge.fit(rbf.fit_transform(X / ls), y)
            return rbf, ridge

        t_s, (rbf, ridge) = timed(fit_sklearn, args.repeat)
        p = ridge.predict(rbf.transform(Xh / ls))
        rows.append(("sklearn RBFSampler(100) + Ridge", args.samples, t_s, rms(p, yh), rms(p, fh)))
        n = args.gp_samples
        exact = GaussianProcessRegressor(ConstantKernel(sf ** 2, "fixed") * RBF(ls, "fixed"), alpha=sn ** 2,
                                         optimizer=None)
        t_g, _ = timed(lambda: exact.fit(X[:n], y[:n]), 1)
        p = exact.predict(Xh[:20_000])
        rows.append(("sklearn exact GP (subset)", n, t_g, rms(p, yh[:20_000]), rms(p, fh[:20_000])))

    print(f"{'method':34s} {'samples':>10s} {'fit s':>8s} {'rms vs y':>9s} {'rms vs f':>9s}")
    for name, n, t, e_y, e_f in rows:
        print(f"{name:34s} {n:>10,d} {t:8.3f} {e_y:9.4f} {e_f:9.4f}")
    print(f"\n(rms vs y includes the {NOISE} m/s^2 noise; rms vs f is against the noise-free disturbance)")
    for name, n, t, e_y, e_f in rows[1:]:
        print(f"{name}: time / qlog = {t / t_q:.2f}; noise-free error / qlog = {e_f / rows[0][4]:.2f}")
    verdict = "meets" if t_q <= 2.0 else "MISSES"
    print(f"qlog: {args.samples:,} x 100 basis functions in {t_q:.3f} s ({verdict} the 2 s target)")


if __name__ == "__main__":
    main()
