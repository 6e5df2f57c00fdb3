"""SD-log import: qlog's throughput and peak memory against a struct.unpack-per-record reader.

Run::

    python benchmarks/bench_sdlog.py [--mb 200] [--repeat 3] [--baseline-mb 32] [--motor-every 1]

Writes a synthetic log of at least ``--mb`` MB (IMU and commanded RPM at 2 kHz,
packed little-endian) into a temporary folder that is deleted afterwards. Each
qlog import runs in a fresh subprocess, which reports its time, a breakdown and
its peak RSS growth (``VmHWM`` after the import minus the RSS before it).
The baseline reads only the first ``--baseline-mb`` MB record by record with
``struct.unpack_from`` and its rate is extrapolated to the whole file. The file
is in the page cache (just written), so disk speed is not measured.
"""

from __future__ import annotations

import argparse
import json
import statistics
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from qlog.flight import Imu, Motors
from qlog.io.sdlog.reader import write_sdlog

GYRO, ACCEL = 1.0652644e-3, 4.7884e-3

CHILD = r"""
import json, resource, sys, time
import qlog.io.sdlog.reader as sd
import qlog.io.sdlog.assemble as asm
from qlog.io import ImportOptions
def rss_bytes():
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * resource.getpagesize()

def peak_rss_bytes():
    # VmHWM, not ru_maxrss: on Linux ru_maxrss keeps the forking parent's peak across exec
    with open("/proc/self/status") as fh:
        return next(int(line.split()[1]) * 1024 for line in fh if line.startswith("VmHWM:"))

spent = {}
def timed(mod, name):
    f = getattr(mod, name)
    def g(*a, **k):
        t = time.perf_counter()
        out = f(*a, **k)
        spent[name] = spent.get(name, 0.0) + time.perf_counter() - t
        return out
    setattr(mod, name, g)

import qlog.io.report as rp
timed(sd, "scan_file"); timed(sd, "assemble_flight"); timed(asm, "finish_report"); timed(rp, "stale_channels")
path = sys.argv[1]
with open("/proc/self/clear_refs", "w") as fh:
    fh.write("5")  # reset the peak to the current RSS
before = rss_bytes()
t = time.perf_counter()
flight = sd.read(path, ImportOptions(gyro_scale=float(sys.argv[2]), accel_scale=float(sys.argv[3])))
seconds = time.perf_counter() - t
peak = peak_rss_bytes()
decoded = sum(s.t_s.nbytes + sum(a.nbytes for a in s.arrays().values()) for s in flight.streams.values())
print(json.dumps({"seconds": seconds, "rss_growth": peak - before, "decoded": decoded,
                  "status": flight.meta.report["status"], "records": flight.meta.report["records_kept"],
                  "scan_decode_s": spent["scan_file"],
                  "assemble_s": spent["assemble_flight"] - spent["finish_report"],
                  "finish_report_s": spent["finish_report"], "stale_channels_s": spent.get("stale_channels", 0.0)}))
"""


def make_log(path: Path, mb: float, motor_every: float = 1.0) -> dict:
    """A packed little-endian log of at least ``mb`` MB: IMU at 2 kHz, commanded RPM every
    ``motor_every`` IMU samples (1: 30 bytes per IMU + RPM pair; 2.5: an irregular pattern)."""
    n = int(np.ceil(mb * 1e6 / (21 + 9 / motor_every)))
    rng = np.random.default_rng(0)
    t = np.arange(n) * 5e-4
    k = np.arange(n, dtype=np.float64)[:, None]
    gyro = 0.8 * np.sin(2 * np.pi * 1e-4 * k + np.arange(3)) + rng.normal(0, 0.05, (n, 3))
    accel = np.array([0.0, 0.0, 9.81]) + rng.normal(0, 2.0, (n, 3))
    m = np.unique(np.floor(np.arange(0, n, motor_every)).astype(np.int64))
    rpm = 6500 + 300 * np.sin(2 * np.pi * 5e-5 * k[m] + np.arange(4)) + rng.normal(0, 20, (m.size, 4))
    return write_sdlog(path, Imu(t, gyro_b_rad_s=gyro, accel_b_m_s2=accel), Motors(t[m] + 1e-6, rpm=rpm),
                       GYRO, ACCEL, t0_us=5_000_000)


def struct_reader(path: Path, limit: int) -> tuple[float, int, int]:
    """Record-by-record ``struct.unpack_from`` over the first ``limit`` bytes: (seconds, bytes, records)."""
    imu, rpm = struct.Struct("<BQ6h"), struct.Struct("<B4H")
    with open(path, "rb") as fh:
        data = fh.read(limit)
    t0 = time.perf_counter()
    stamps, gyro, accel, rpms, rpm_t = [], [], [], [], []
    p, n, last = 0, len(data), 0
    while p < n:
        ty = data[p]
        if ty == 1 and p + 21 <= n:
            _, ts, g0, g1, g2, a0, a1, a2 = imu.unpack_from(data, p)
            stamps.append(ts)
            gyro.append((g0 * GYRO, g1 * GYRO, g2 * GYRO))
            accel.append((a0 * ACCEL, a1 * ACCEL, a2 * ACCEL))
            last = ts
            p += 21
        elif ty == 2 and p + 9 <= n:
            rpms.append(rpm.unpack_from(data, p)[1:])
            rpm_t.append(last)
            p += 9
        else:
            break
    arrays = [np.array(x, dtype=np.float64) for x in (stamps, gyro, accel, rpms, rpm_t)]
    return time.perf_counter() - t0, p, len(stamps) + len(rpms) + 0 * len(arrays)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--mb", type=float, default=200.0, help="log size in MB (>= 200 for the stated targets)")
    ap.add_argument("--repeat", type=int, default=3, help="qlog imports, each in a fresh process")
    ap.add_argument("--baseline-mb", type=float, default=32.0, help="MB the struct reader parses")
    ap.add_argument("--motor-every", type=float, default=1.0,
                    help="IMU samples per RPM record (1: regular [imu rpm] pattern; e.g. 2.5: irregular)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench_sdlog_") as tmp:
        path = Path(tmp) / "flight.bin"
        t = time.perf_counter()
        info = make_log(path, args.mb, args.motor_every)
        size = path.stat().st_size
        print(f"log: {size / 1e6:.1f} MB, {info['imu_records']} imu + {info['rpm_records']} rpm records "
              f"(written in {time.perf_counter() - t:.1f} s, in page cache)")
        runs = []
        for _ in range(args.repeat):
            out = subprocess.run([sys.executable, "-c", CHILD, str(path), repr(GYRO), repr(ACCEL)],
                                 check=True, capture_output=True, text=True)
            runs.append(json.loads(out.stdout.strip().splitlines()[-1]))
        base_s, base_bytes, base_records = struct_reader(path, int(args.baseline_mb * 1e6))
    mbps = [size / 1e6 / r["seconds"] for r in runs]
    best = max(range(len(runs)), key=lambda i: mbps[i])
    r = runs[best]
    base = base_bytes / 1e6 / base_s
    print(f"qlog sdlog.read   : {max(mbps):7.0f} MB/s best, {statistics.median(mbps):.0f} MB/s median "
          f"of {len(runs)} ({r['seconds']:.2f} s best; status {r['status']}, {r['records']} records)")
    print(f"  breakdown (best): scan+decode {r['scan_decode_s']:.2f} s "
          f"({size / 1e6 / r['scan_decode_s']:.0f} MB/s), build streams {r['assemble_s']:.2f} s, "
          f"qlog.io.report.finish_report {r['finish_report_s']:.2f} s (of which stale_channels "
          f"{r['stale_channels_s']:.2f} s)")
    mine = r["seconds"] - r["finish_report_s"]
    print(f"  qlog.io.sdlog.reader alone (read minus finish_report): {size / 1e6 / mine:.0f} MB/s")
    print(f"struct per record : {base:7.1f} MB/s (parsed the first {base_bytes / 1e6:.0f} MB, "
          f"{base_records} records, in {base_s:.2f} s; extrapolated to the whole file: "
          f"{size / 1e6 / base:.1f} s)")
    print(f"ratio qlog/struct : {max(mbps) / base:7.1f}x best, {statistics.median(mbps) / base:.1f}x median")
    peak = max(x["rss_growth"] for x in runs)
    print(f"peak RSS growth   : {peak / 1e6:7.0f} MB (worst run) for {r['decoded'] / 1e6:.0f} MB of decoded "
          f"arrays = {peak / r['decoded']:.2f}x")
    print(f"targets           : >= 300 MB/s {'met' if max(mbps) >= 300 else 'NOT met'}; "
          f">= 5x struct {'met' if max(mbps) / base >= 5 else 'NOT met'}; "
          f"peak <= 2x decoded {'met' if peak <= 2 * r['decoded'] else 'NOT met'}")


if __name__ == "__main__":
    main()
