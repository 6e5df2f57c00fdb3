"""DataFlash importer on a seeded mutation corpus of a written log: one-line QlogErrors or an honest report."""

from __future__ import annotations

import struct
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from mutations import corpus

from qlog.errors import QlogError
from qlog.io import ImportOptions
from qlog.io.dataflash import reader as df

HEAD = b"\xa3\x95"


def _fmt(typ: int, length: int, name: str, fmt: str, cols: str) -> bytes:
    return HEAD + bytes([0x80]) + struct.pack("<BB4s16s64s", typ, length, name.encode(), fmt.encode(), cols.encode())


def write_dataflash(n: int = 200, disarm: bool = True) -> bytes:
    """ArduCopter-like messages: FMT, IMU at 100 Hz (Qffffff), EV ARMED first and DISARMED last."""
    out = bytearray(_fmt(0x80, 89, "FMT", "BBnNZ", "Type,Length,Name,Format,Columns"))
    out += _fmt(0x81, 3 + 8 + 24, "IMU", "Qffffff", "TimeUS,GyrX,GyrY,GyrZ,AccX,AccY,AccZ")
    out += _fmt(0x82, 3 + 8 + 1, "EV", "QB", "TimeUS,Id")
    rng = np.random.default_rng(0)
    t0 = 10_000_000
    out += HEAD + bytes([0x82]) + struct.pack("<QB", t0 - 1000, 10)
    for i in range(n):
        g = rng.normal(0, 0.2, 3)
        a = rng.normal(0, 0.3, 3) + [0, 0, -9.8]
        out += HEAD + bytes([0x81]) + struct.pack("<Q6f", t0 + 10_000 * i, *g, *a)
    if disarm:
        out += HEAD + bytes([0x82]) + struct.pack("<QB", t0 + 10_000 * n, 11)
    return bytes(out)


CLEAN = write_dataflash()
HEADER_BYTES = 3 * 89


@pytest.fixture(scope="module")
def original(tmp_path_factory):
    p = tmp_path_factory.mktemp("df") / "clean.bin"
    p.write_bytes(CLEAN)
    f = df.read(p, ImportOptions())
    assert f.meta.report["status"] == "complete" and len(f.imu) == 200
    return f


def test_written_log_end_evidence(tmp_path):
    p = tmp_path / "cut.bin"
    p.write_bytes(write_dataflash(disarm=False))
    rep = df.read(p, ImportOptions()).meta.report
    assert rep["status"] == "truncated" and "ends while the vehicle is armed" in rep["truncated_reason"]
    q = tmp_path / "no_events.bin"
    q.write_bytes(CLEAN.replace(HEAD + b"\x82", b"\x00\x00\x00"))  # EV messages gone: bytes lost, end unmarked
    f = df.read(q, ImportOptions())
    assert any(i.kind == "unmarked_end" for i in f.meta.issues)


def test_pymavlink_chatter_is_captured(tmp_path, capfd):
    raw = bytearray(CLEAN)
    for at in range(400, len(raw) - 200, 700):
        raw[at:at + 40] = bytes(range(40))
    p = tmp_path / "damaged.bin"
    p.write_bytes(bytes(raw))
    f = df.read(p, ImportOptions())
    out, err = capfd.readouterr()
    assert out == "" and err == ""
    assert f.meta.report["status"] == "malformed"
    assert any("pymavlink resynchronised" in n for n in f.meta.report["notes"])


@pytest.mark.parametrize("mutant", list(corpus(CLEAN, per_kind=8, header_bytes=HEADER_BYTES)), ids=lambda m: m.name)
def test_dataflash_mutant(tmp_path, original, mutant, capfd):
    p = tmp_path / "m.bin"
    p.write_bytes(mutant.data)
    try:
        f = df.read(p, ImportOptions())
    except QlogError as e:
        assert str(e) and "\n" not in str(e)
        return
    finally:
        assert capfd.readouterr() == ("", "")
    rep = f.meta.report
    assert rep["status"] in ("complete", "truncated", "malformed")
    if rep["status"] == "complete" and mutant.data != CLEAN:
        assert {k: len(s) for k, s in f.streams.items()} == {k: len(s) for k, s in original.streams.items()}
    if rep["status"] != "malformed":
        assert not rep["lost_bytes"]


def test_damaged_stamp_is_dropped_and_reported(tmp_path, original):
    raw = bytearray(CLEAN)
    imu = [i for i in range(len(raw) - 2) if raw[i:i + 3] == HEAD + b"\x81"]
    at = imu[100] + 3 + 5  # byte 5 of message 100's TimeUS: +1.1e12 us
    raw[at] ^= 0x01
    p = tmp_path / "stamp.bin"
    p.write_bytes(bytes(raw))
    f = df.read(p, ImportOptions())
    rep = f.meta.report
    assert rep["status"] == "malformed" and len(f.imu) == 199
    assert f.imu.duration_s == pytest.approx(original.imu.duration_s)
    assert [(x["start"], x["end"]) for x in rep["lost_bytes"]] == [(imu[100], imu[100] + 35)]
