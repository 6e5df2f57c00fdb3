"""Runtime of run_gap on a long simulated flight (quality bar: a 10-minute flight in under a minute).

Usage: python benchmarks/bench_gap.py [minutes] [imu_rate_hz]

Prints the simulation time (not counted), the run_gap time, the stage split and the ratio of
run_gap time to flight duration. Baseline, run side by side: qlog.load of the same flight
from its saved form (the cost of just reading the log).
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import qlog
from qlog.gap import run_gap
from qlog.sim import simulate


def main() -> None:
    minutes = float(sys.argv[1]) if len(sys.argv) > 1 else 10.0
    rate = float(sys.argv[2]) if len(sys.argv) > 2 else 1000.0
    t = time.perf_counter()
    res = simulate("figure8", effects={"linear_drag": {"d": [0.4, 0.4, 0.1]}, "torque_bias": {"torque": [0.002, 0, 0]}},
                   duration_s=60.0 * minutes, imu_rate_hz=rate, seed=0)
    print(f"simulate {minutes:g} min at {rate:g} Hz: {time.perf_counter() - t:.1f} s (not counted)")
    with tempfile.TemporaryDirectory() as d:
        res.save(d, "flight")
        t = time.perf_counter()
        flight = qlog.load(Path(d) / "flight.qlog")
        t_load = time.perf_counter() - t
    t = time.perf_counter()
    rep = run_gap(flight, res.vehicle)
    t_gap = time.perf_counter() - t
    print(f"baseline qlog.load: {t_load:.2f} s")
    print(f"run_gap: {t_gap:.1f} s  ({rep.model_evaluations} model evaluations)")
    print(f"ratio run_gap / load: {t_gap / max(t_load, 1e-9):.1f}x;  run_gap / flight duration: {t_gap / (60 * minutes):.3f}")
    print("named:", [(e.name, e.parameters) for e in rep.effects])


if __name__ == "__main__":
    main()
