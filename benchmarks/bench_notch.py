"""qlog's numba notch kernel vs the exported C99 (cc -O2), 10 minutes of 2 kHz 6-axis IMU data, 24 dynamic notches.

The data: a smooth RPM profile per motor (4 motors, 4,000-11,000 RPM, slow sweeps and steps
smoothed like a real rotor) and IMU vibration at harmonics 1..6 of every rotor's rotation angle,
plus white noise. Both sides run the same float32 dynamic notch: the RPMs exponentially
smoothed (tau), 4 x 6 = 24 Direct Form I biquads per axis with coefficients recomputed every
sample with the fast polynomial trig:

* C baseline: ``qlog.export.notch_c`` (``replay=True``) compiled with ``cc -std=c99 -O2``; the
  time is the replay tool's own ``clock()`` around its per-sample loop (file I/O excluded);
* qlog: ``rpm_to_notch_freqs`` + ``notch_cascade(..., trig="fast", dtype=np.float32)``, timed
  in this process after a warm-up call, in CPU seconds (``time.process_time``, like the C's
  ``clock()``, so load from other processes on a shared machine does not count) and wall
  seconds; the cold numba compile is timed separately, in a subprocess with an empty
  ``NUMBA_CACHE_DIR``.

Prints both times, the ratio and the largest output difference, for the targets qlog <= 2x C
and <= 3 s.

    python benchmarks/bench_notch.py [--minutes 10] [--formula px4|betaflight] [--repeat 3]
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

FS_HZ = 2000.0
Q = 5.0
HARMONICS = 6
MOTORS = 4
TAU_S = float(np.float32(0.005))  # as the C receives it (float32)


def synthesize(minutes: float, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(x (N, 6) float32: gyro rad/s then accel m/s^2, rpm (N, 4) float32) at FS_HZ."""
    rng = np.random.default_rng(seed)
    n = int(minutes * 60 * FS_HZ)
    t = np.arange(n) / FS_HZ
    base = 7000 + 2500 * np.sin(2 * np.pi * t / 47.0) + 800 * np.sin(2 * np.pi * t / 6.3)
    steps = np.repeat(rng.uniform(-600, 600, size=n // 4000 + 1), 4000)[:n]
    rpm = base[:, None] + steps[:, None] + rng.uniform(-300, 300, MOTORS)[None, :]
    a = 1 - np.exp(-1 / (FS_HZ * 0.03))  # rotor lag
    from scipy.signal import lfilter

    rpm = lfilter([a], [1, -(1 - a)], rpm, axis=0, zi=(1 - a) * rpm[:1])[0]
    rpm = np.clip(rpm, 4000, 11000)
    phi = 2 * np.pi * np.cumsum(rpm / 60.0, axis=0) / FS_HZ
    x = np.empty((n, 6))
    x[:, :3] = 0.02 * rng.standard_normal((n, 3))
    x[:, 3:] = 0.3 * rng.standard_normal((n, 3)) + np.array([0.0, 0.0, 9.81])
    for k in range(1, HARMONICS + 1):
        gain = rng.uniform(0.5, 1.5, (MOTORS, 6)) * np.array([0.08] * 3 + [3.5] * 3) / k
        x += np.sin(k * phi + rng.uniform(0, 2 * np.pi, MOTORS)) @ gain
    return x.astype(np.float32), rpm.astype(np.float32)


def qlog_filter(x: np.ndarray, rpm: np.ndarray, formula: str) -> np.ndarray:
    from qlog.signal.notch_kernel import notch_cascade, rpm_to_notch_freqs
    f0 = rpm_to_notch_freqs(rpm, FS_HZ, HARMONICS, TAU_S)
    return notch_cascade(x, f0, FS_HZ, Q, form=formula, trig="fast", dtype=np.float32)


def cold_compile_s(formula: str) -> float:
    """Seconds of the first qlog call on 1,000 samples in a fresh interpreter with an empty numba cache."""
    here = str(Path(__file__).parent)
    code = (f"import time, sys; sys.path.insert(0, {here!r}); import bench_notch as b; "
            f"x, r = b.synthesize(1000 / 2000 / 60); t = time.perf_counter(); b.qlog_filter(x, r, {formula!r}); "
            "print(time.perf_counter() - t)")
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        out = subprocess.run([sys.executable, "-c", code], env=env, check=True, capture_output=True, text=True)
    return float(out.stdout.split()[-1])


def build_c(work: Path, formula: str) -> Path:
    from qlog.export.notch import NotchSettings
    from qlog.export.notch_c import export_notch_c
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        sys.exit("no C compiler (cc / gcc) on PATH: the C baseline cannot be built")
    s = NotchSettings(fs_hz=FS_HZ, q=Q, harmonics=HARMONICS, n_motors=MOTORS, formula=formula,
                      rpm_smoothing_tau_s=TAU_S)
    export_notch_c(s, work, replay=True)
    exe = work / "qlog_notch_replay"
    subprocess.run([cc, "-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic", "-o", str(exe),
                    str(work / "qlog_notch.c"), str(work / "qlog_notch_replay.c"), "-lm"], check=True)
    return exe


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--formula", choices=("px4", "betaflight"), default="px4")
    ap.add_argument("--repeat", type=int, default=3, help="best of this many runs, each side")
    args = ap.parse_args()

    x, rpm = synthesize(args.minutes)
    n = len(x)
    print(f"data: {n} samples ({args.minutes:g} min at {FS_HZ:g} Hz) x 6 axes, {MOTORS} motors x {HARMONICS} "
          f"harmonics = {MOTORS * HARMONICS} dynamic notches, Q {Q:g}, tau {TAU_S:g} s, formula {args.formula}")
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        exe = build_c(work, args.formula)
        np.hstack([x, rpm]).astype(np.float32).tofile(work / "in.f32")
        c_times, c_walls = [], []
        for _ in range(args.repeat):
            t = time.perf_counter()
            out = subprocess.run([str(exe), str(work / "in.f32"), str(work / "out.f32"), repr(FS_HZ), repr(Q),
                                  repr(TAU_S)], check=True, capture_output=True, text=True)
            c_walls.append(time.perf_counter() - t)
            c_times.append(float(out.stdout.split()[-1]))
        y_c = np.fromfile(work / "out.f32", dtype=np.float32).reshape(n, 6)

    cold = cold_compile_s(args.formula)
    qlog_filter(x[:1000], rpm[:1000], args.formula)  # warm: compile or load the cached kernel
    q_times, q_walls = [], []
    for _ in range(args.repeat):
        t, w = time.process_time(), time.perf_counter()
        y_q = qlog_filter(x, rpm, args.formula)
        q_times.append(time.process_time() - t)
        q_walls.append(time.perf_counter() - w)

    t_c, t_q = min(c_times), min(q_times)
    rms = np.sqrt(np.mean(x.astype(np.float64) ** 2, axis=0))
    diff = np.max(np.abs(y_q.astype(np.float64) - y_c) / rms)
    print(f"C    (cc -O2, replay loop, CPU s, best of {args.repeat}):          {t_c:7.3f} s   "
          f"(process wall incl. file I/O {min(c_walls):.3f} s)")
    print(f"qlog (numba, RPM smoothing + cascade, CPU s, best of {args.repeat}):  {t_q:7.3f} s   "
          f"(wall {min(q_walls):.3f} s)")
    print(f"ratio qlog / C (CPU): {t_q / t_c:.2f}   (target <= 2.00; qlog wall <= 3 s: "
          f"{'yes' if min(q_walls) <= 3.0 else 'NO'})")
    print(f"numba cold compile (fresh cache, separate process): {cold:.2f} s")
    print(f"max |qlog - C| / RMS(x) over axes: {diff:.3g}   (bit-identical samples: {np.mean(y_q == y_c):.4f})")


if __name__ == "__main__":
    main()
