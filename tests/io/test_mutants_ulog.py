"""The seeded mutation corpus on a written ULog: a one-line QlogError or a flight whose status is honest."""

from __future__ import annotations

import functools
import json
import struct
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from mutations import Mutant, corpus

from qlog import rotations as rot
from qlog.errors import QlogError
from qlog.flight import Battery, Flight, FlightMeta, Imu, Motors, Odometry, Thrust
from qlog.io import load
from qlog.io.px4.writer import write_ulog

STATUS = {"complete", "truncated", "malformed"}


def _flight() -> tuple[Flight, tuple[np.ndarray, np.ndarray]]:
    t = np.arange(0.0, 3.0, 0.01)
    to = np.arange(0.0, 3.0, 0.02)
    tm = np.arange(0.0, 3.0, 0.05)
    tb = np.arange(0.0, 3.0, 0.2)
    flight = Flight(FlightMeta(t0_ns=5_000_000_000_000, clock="test"), {
        "imu": Imu(t, gyro_b_rad_s=np.stack([np.sin(t), np.cos(t), 0.1 * t], 1),
                   accel_b_m_s2=np.stack([0.1 * np.sin(t), 0.2 * np.cos(t), 9.81 + 0 * t], 1)),
        "odometry": Odometry(to, pos_w_m=np.stack([to, 0 * to, 0.5 * to], 1), vel_w_m_s=np.ones((to.size, 3)),
                             q_wb=rot.from_euler_zyx(0.3 * to, 0 * to, 0 * to), rate_b_rad_s=np.zeros((to.size, 3))),
        "motors": Motors(tm, rpm=np.round(5000.0 + 10 * np.arange(4)[None, :] + 0 * tm[:, None])),
        "thrust": Thrust(to, thrust_norm=0.4 + 0 * to),
        "battery": Battery(tb, voltage_v=16.0 - 0.01 * tb, current_a=5.0 + 0 * tb),
    })
    tl = np.arange(0.0, 3.0, 0.5)
    return flight, (tl, (tl < 1.0) | (tl > 2.0))


@functools.cache
def _intact() -> bytes:
    flight, landed = _flight()
    with tempfile.TemporaryDirectory() as d:
        return write_ulog(Path(d) / "base.ulg", flight, landed=landed,
                          params={"MC_ROLLRATE_P": 0.15, "CA_ROTOR_COUNT": 4}, dropouts=[(1.5, 20)]).read_bytes()


@pytest.fixture(scope="module")
def base() -> tuple[bytes, frozenset[int], frozenset[int]]:
    """The intact file, its message start offsets, and the offsets of its message-header bytes."""
    data = _intact()
    starts, heads, pos = set(), set(), 16
    while pos < len(data):
        size, _ = struct.unpack_from("<HB", data, pos)
        starts.add(pos)
        heads.update(range(pos, pos + 3))
        pos += 3 + size
    assert pos == len(data)
    return data, frozenset(starts), frozenset(heads)


MUTANTS = list(corpus(_intact(), per_kind=8))


def _splices_cleanly(data: bytes, starts: frozenset[int], a: int, b: int) -> bool:
    """Joining the file at byte a to the file at byte b gives whole messages again: both offsets are message
    boundaries, or the same offset into two messages with the same header and id (a valid message of
    mixed bytes, which no reader can tell from an intact one)."""
    if b >= len(data):
        return a in starts
    sa, sb = max(s for s in starts if s <= a), max(s for s in starts if s <= b)
    return a - sa == b - sb and (a == sa or data[sa:sa + 5] == data[sb:sb + 5])


def _must_show_damage(m: Mutant, data: bytes, starts: frozenset[int], heads: frozenset[int]) -> bool:
    """Whether the damage is visible to any ULog reader (the format has no checksums: a changed payload
    byte is not, nor is a cut or a removed / repeated range that splices cleanly)."""
    a, b = m.damaged
    if m.kind in ("truncate", "header_only"):
        return a not in starts
    if m.kind in ("delete", "duplicate"):
        return not _splices_cleanly(data, starts, a, b)
    if m.kind == "insert":
        return True
    changed = np.flatnonzero(np.frombuffer(data, np.uint8) != np.frombuffer(m.data, np.uint8))
    return any(int(i) in heads for i in changed)


@pytest.mark.parametrize("m", MUTANTS, ids=[m.name for m in MUTANTS])
def test_ulog_mutant(m: Mutant, base, tmp_path):
    data, starts, heads = base
    assert len(MUTANTS) == 56
    p = tmp_path / "m.ulg"
    p.write_bytes(m.data)
    try:
        f = load(p, format="ulog")
    except QlogError as e:
        msg = str(e)
        assert msg and "\n" not in msg and str(p) in msg
        return
    rep = f.meta.report
    assert rep["status"] in STATUS
    json.dumps(rep, allow_nan=False)
    if _must_show_damage(m, data, starts, heads):
        assert rep["status"] != "complete", f"{m.name}: damage at {m.damaged} not reported"
    # nothing before the damage is reported lost, except the message right before it (its end cannot be told
    # from damaged bytes, so the importer drops it)
    first_damaged = max([s for s in starts if s < max(s for s in starts if s <= m.damaged[0])] or [16])
    reported = [x["start"] for x in rep["lost_bytes"]]
    if rep["truncated_tail_bytes"]:
        reported.append(len(m.data) - rep["truncated_tail_bytes"])
    assert all(r >= first_damaged for r in reported), (m.name, reported, first_damaged)
    for s in f.streams.values():
        assert len(s) > 0 and np.all(np.diff(s.t_s) > 0)
