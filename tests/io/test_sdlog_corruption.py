"""SD-log corruption: losses are reported, untouched records recovered, the vectorised scan equals the rule.

``reference_scan`` is the documented rule (qlog.io.sdlog.scan) written as the
obvious per-record loop; the vectorised scanner must agree with it exactly.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from qlog.errors import QlogError
from qlog.flight import Imu, Motors
from qlog.io import ImportOptions
from qlog.io.sdlog import reader as sdlog
from qlog.io.sdlog.buffer import padding
from qlog.io.sdlog.layout import load_record_schema
from qlog.io.sdlog.scan import ScanState, margin, scan_chunk

GYRO, ACCEL = 1.0652644e-3, 4.7884e-3
OPTS = ImportOptions(gyro_scale=GYRO, accel_scale=ACCEL)
SCHEMA = load_record_schema()
PACKED = SCHEMA.find_layout("packed", "little")
HEADER = SCHEMA.checks.run_records + SCHEMA.checks.lookahead_records


def make_log(path, n=300, seed=0, motor_every=1, layout="packed", byteorder="little") -> bytes:
    """A log with exact 500 us stamps (so no bit flip makes one stamp equal another)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 5e-4
    imu = Imu(t, gyro_b_rad_s=rng.normal(0, 0.5, (n, 3)), accel_b_m_s2=rng.normal(0, 3, (n, 3)) + [0, 0, 9.81])
    tm = t[::motor_every] + 1e-6
    motors = Motors(tm, rpm=rng.uniform(4000, 9000, (tm.size, 4)))
    sdlog.write_sdlog(path, imu, motors, GYRO, ACCEL, 40_000_000, layout, byteorder)
    return path.read_bytes()


def boundaries(data: bytes, layout=PACKED) -> list[tuple[int, int, int]]:
    """(offset, size, type) of every record of a clean log."""
    out, p = [], 0
    while p < len(data):
        size = int(layout.size_lut[data[p]])
        out.append((p, size, data[p]))
        p += size
    return out


def reference_scan(data: bytes, lay) -> tuple[list[int], list[tuple[int, int]], int]:
    """The rule of qlog.io.sdlog.scan, record by record: accepted offsets, lost ranges, truncated tail."""
    n, c = len(data), lay.checks

    def rec(p):
        if p >= n or not lay.size_lut[data[p]]:
            return 0, False, -1, False, False
        ty, sz = data[p], int(lay.size_lut[data[p]])
        timed, fits, t = bool(lay.timed_lut[ty]), p + sz <= n, -1
        if timed and fits:
            off, dt = lay.time_fields[ty]
            t = int.from_bytes(data[p + off:p + off + dt.itemsize], "big" if dt.byteorder == ">" else "little")
            t = t - 2**64 if t >= 2**63 else t
        return sz, timed, t, fits and (not timed or 0 <= t <= c.time_max), not fits

    def consistent(a, b):
        return -c.max_backstep <= b - a <= c.max_jump

    def supported(p, t, ref):
        q, agree, disagree, agree_ref = p + rec(p)[0], 0, 0, 0
        for _ in range(c.lookahead_records):
            sz, timed, u, ok, _ = rec(q)
            if not ok:
                break
            if timed:
                agree, disagree = (agree + 1, disagree) if consistent(t, u) else (agree, disagree + 1)
                agree_ref += ref is not None and consistent(ref, u)
            q += sz
        if not (disagree <= 1 or disagree <= agree):
            return False
        return ref is None or (agree >= agree_ref and (agree > 0 or t - ref <= c.max_unconfirmed_step))

    def accepted(p, t, ref, t_first):
        return (ref is None or consistent(ref, t)) and (t_first is None or t >= t_first) and supported(p, t, ref)

    def starts_run(q):
        count, p = 1, q + rec(q)[0]
        for _ in range(c.run_records - 1):
            sz, _, _, ok, over = rec(p)
            if p >= n or over:
                return True
            if not ok:
                return False
            count, p = count + 1, p + sz
        return count >= c.run_records

    def resync(s, ref, t_first, stop=n):  # after a loss, time may have jumped forward
        for q in range(s, stop):
            _, timed, t, ok, _ = rec(q)
            if ok and timed and (ref is None or t - ref >= -c.max_backstep) and (t_first is None or t >= t_first) \
                    and supported(q, t, ref) and starts_run(q):
                return q
        return None

    acc, lost, tail = [], [], 0
    pos = resync(0, None, None)
    if pos is None:
        return acc, [(0, n)] if n else [], 0
    if pos:
        lost.append((0, pos))
    ref = t_first = last = None  # last: the last accepted timed record of the run, and ref before it
    resynced = True  # the record at pos passed resync's checks

    def take_back(q):  # drop the accepted records that end after q; the first one's offset
        first = q
        while acc and acc[-1] + rec(acc[-1])[0] > q:
            first = acc.pop()
        return first

    while pos < n:
        sz, timed, t, ok, over = rec(pos)
        if over:
            tail = n - pos
            break
        if ok and (not timed or resynced or accepted(pos, t, ref, t_first)):
            resynced = False
            acc.append(pos)
            if timed:
                last = (pos, ref)
                ref, t_first = t, t if t_first is None else t_first
            pos += sz
            continue
        if last is not None:  # a run may start inside the last timed record or the records after it
            b, ref_b = last
            b_end = b + rec(b)[0]
            q = resync(b + 1, ref_b, t_first, stop=min(b_end, pos))
            if q is not None:
                take_back(q)
                lost.append((b, q))
                ref, pos, last, resynced = ref_b, q, None, True
                continue
            q = resync(b_end, ref, t_first, stop=pos)
            if q is not None:
                lost.append((take_back(q), q))
                pos, last, resynced = q, None, True
                continue
        q = resync(pos + 1, ref, t_first)
        lost.append((pos, n if q is None else q))
        if q is None:
            break
        pos, last, resynced = q, None, True
    return acc, lost, tail


def reference_streams(data: bytes, acc: list[int], lay=PACKED) -> dict[str, np.ndarray]:
    """What the importer must make of the accepted records: stamps and raw values per stream.

    An rpm record takes the stamp of the imu record before it in the same run
    (a run restarts after every loss); of equal imu stamps the first is kept,
    of equal rpm stamps the last.
    """
    imu, rpm = [], []
    last_t, end = None, None
    for p in acc:
        if p != end:
            last_t = None
        ty, end = data[p], p + int(lay.size_lut[data[p]])
        rec = np.frombuffer(data, dtype=lay.dtypes[ty], count=1, offset=p)[0]
        if ty == 1:
            last_t = int(rec["timestamp"])
            imu.append((last_t, *rec["gyro"].tolist(), *rec["accel"].tolist()))
        elif last_t is not None:
            rpm.append((last_t, *rec["rpms"].tolist()))
    out = {}
    for name, rows, keep_first in (("imu", imu, True), ("motors", rpm, False)):
        a = np.array(rows, dtype=np.int64).reshape(-1, 7 if name == "imu" else 5)
        a = a[np.argsort(a[:, 0], kind="stable")]
        same = np.append(a[1:, 0] == a[:-1, 0], False)
        out[name] = a[~np.roll(same, 1)] if keep_first else a[~same]
    return out


def vector_scan(data: bytes, lay, chunk: int) -> tuple[list[int], list[tuple[int, int]], int]:
    """The library's scan over ``data`` in chunks of ``chunk`` bytes (as qlog.io.sdlog.reader.scan_file does)."""
    state, acc, lost, tail = ScanState(), [], [], 0
    buf = np.empty(chunk + margin(lay) + padding(lay), dtype=np.uint8)
    base = have = 0
    while True:
        want = chunk + margin(lay) - have
        piece = data[base + have:base + have + want]
        buf[have:have + len(piece)] = np.frombuffer(piece, dtype=np.uint8)
        n, final = have + len(piece), len(piece) < want
        res = scan_chunk(buf, n, base, lay, final, state)
        acc += (base + res.positions()).tolist()
        lost += [(a, b) for a, b, _ in res.lost if b > a]
        tail = res.tail
        if final:
            return acc, lost, tail
        keep = n - res.carry
        buf[:keep] = buf[res.carry:n].copy()
        base, have = base + res.carry, keep


def corrupt(data: bytes, kind: str, at: int, size: int, value: int) -> tuple[bytes, int, int, int]:
    """Corrupted bytes and (start, end) of the damaged original bytes, and the length change."""
    b = bytearray(data)
    at = min(at, len(b) - 1)
    if kind == "flip":
        b[at] ^= 1 << (value % 8)
        return bytes(b), at, at + 1, 0
    if kind == "set":
        b[at] = value % 256
        return bytes(b), at, at + 1, 0
    if kind == "insert":
        b[at:at] = np.random.default_rng(value).integers(0, 256, size, dtype=np.uint8).tobytes()
        return bytes(b), at, at, size
    if kind == "delete":
        del b[at:at + size]
        return bytes(b), at, min(at + size, len(data)), -min(size, len(data) - at)
    if kind == "overwrite":
        junk = np.random.default_rng(value).integers(0, 256, size, dtype=np.uint8).tobytes()
        b[at:at + size] = junk[:len(b[at:at + size])]
        return bytes(b), at, min(at + size, len(data)), 0
    b = b[:at]  # truncate
    return bytes(b), at, len(data), at - len(data)


def untouched(recs, start: int, end: int, shift: int) -> list[int]:
    """Offsets (in the corrupted file) of records whose bytes, and whose time source, were not touched.

    An rpm record takes its time from the imu record before it, so it is
    touched if anything between that record and itself was.
    """
    out, last_imu_end = [], None
    for p, size, ty in recs:
        hit = p < end and p + size > start or (start == end and p < start < p + size)
        if ty == 1:
            last_imu_end = None if hit else p + size
        elif last_imu_end is None or (last_imu_end <= start < p + size) or (start == end == p):
            hit = True
        if not hit:
            out.append(p if p + size <= start else p + shift)
        if ty == 2:
            last_imu_end = last_imu_end if not hit else None
    return out


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    p = tmp_path_factory.mktemp("sd") / "clean.bin"
    data = make_log(p, n=400)
    return data, sdlog.read(p, OPTS)


def _records(f):
    """imu and rpm records of a flight as sets of tuples (stamp, values)."""
    imu = {(round(t * 1e6),) + tuple(g) + tuple(a) for t, g, a in
           zip(f.imu.t_s + f.meta.t0_ns / 1e9, f.imu.gyro_b_rad_s, f.imu.accel_b_m_s2)}
    rpm = {(round(t * 1e6),) + tuple(r) for t, r in zip(f.motors.t_s + f.meta.t0_ns / 1e9, f.motors.rpm)}
    return imu, rpm


@pytest.mark.parametrize("record", [30, 150, 301])
def test_flipped_type_byte_loses_one_record_keeps_the_rest(tmp_path, clean, record):
    data, ref = clean
    p0, size, _ = boundaries(data)[2 * record]  # an imu record
    bad = bytearray(data)
    bad[p0] = 0xEE
    q = tmp_path / "flip.bin"
    q.write_bytes(bytes(bad))
    f = sdlog.read(q, OPTS)
    rep = f.meta.report
    assert rep["status"] == "malformed"
    assert rep["lost_bytes"] == [{"start": p0, "end": p0 + size + 9, "reason": "record type 238 is unknown"}]
    imu, rpm = _records(f)
    imu0, rpm0 = _records(ref)
    assert len(imu0 - imu) == 1 and not imu - imu0 and len(rpm0 - rpm) == 1 and not rpm - rpm0


def test_inserted_garbage_is_exactly_the_lost_range(tmp_path, clean):
    data, ref = clean
    at = boundaries(data)[400][0]  # an imu record boundary in the middle
    junk = b"\xff\x00\xaa" * 11
    q = tmp_path / "ins.bin"
    q.write_bytes(data[:at] + junk + data[at:])
    f = sdlog.read(q, OPTS)
    assert f.meta.report["status"] == "malformed"
    assert [(x["start"], x["end"]) for x in f.meta.report["lost_bytes"]] == [(at, at + len(junk))]
    assert _records(f) == _records(ref)


def test_deletion_inside_a_record_loses_only_that_record(tmp_path, clean):
    data, ref = clean
    p0 = boundaries(data)[500][0]  # an imu record; cut 5 bytes of its accel
    q = tmp_path / "del.bin"
    q.write_bytes(data[:p0 + 14] + data[p0 + 19:])
    f = sdlog.read(q, OPTS)
    rep = f.meta.report
    assert rep["status"] == "malformed" and len(rep["lost_bytes"]) == 1
    lost = rep["lost_bytes"][0]
    assert p0 < lost["start"] < lost["end"] <= p0 + 30 + 21
    imu, rpm = _records(f)
    imu0, rpm0 = _records(ref)
    assert len(imu0 - imu) <= 1 and len(rpm0 - rpm) <= 1  # the damaged imu record (kept with bad accel) and its rpm
    assert len(imu & imu0) >= len(imu0) - 1 and len(rpm & rpm0) == len(rpm0) - 1


def test_stamp_glitch_drops_one_record_without_dragging_the_reference(tmp_path, clean):
    data, ref = clean
    bad = bytearray(data)
    p0 = boundaries(data)[300][0]
    bad[p0 + 3] ^= 0x40  # +4.19 s: within max_jump, contradicted by every later stamp
    q = tmp_path / "glitch.bin"
    q.write_bytes(bytes(bad))
    f = sdlog.read(q, OPTS)
    assert [(x["start"], x["end"]) for x in f.meta.report["lost_bytes"]] == [(p0, p0 + 30)]
    assert len(f.imu) == len(ref.imu) - 1 and f.imu.t_s[-1] == ref.imu.t_s[-1]


def test_loss_longer_than_max_jump_recovers_what_follows(tmp_path):
    """Stamps after a 20 s hole jump by more than max_jump (10 s); after a loss that is possible."""
    n = 6000
    t = np.arange(n) * 0.01
    rng = np.random.default_rng(2)
    imu = Imu(t, gyro_b_rad_s=rng.normal(0, 0.5, (n, 3)), accel_b_m_s2=rng.normal(0, 3, (n, 3)))
    p = tmp_path / "hole.bin"
    sdlog.write_sdlog(p, imu, Motors(t + 1e-6, rpm=rng.uniform(4000, 9000, (n, 4))), GYRO, ACCEL, 40_000_000)
    data = bytearray(p.read_bytes())
    data[2000 * 30:4000 * 30] = rng.integers(0, 256, 2000 * 30, dtype=np.uint8).tobytes()
    p.write_bytes(bytes(data))
    f = sdlog.read(p, OPTS)
    (lost,) = f.meta.report["lost_bytes"]
    assert 2000 * 30 <= lost["start"] and lost["end"] == 4000 * 30
    assert len(f.imu) >= 4000 - 1 and f.imu.t_s[-1] == pytest.approx(59.99)
    assert any(i.kind == "gap" for i in f.meta.issues)


def test_garbage_tail_is_lost_not_truncated(tmp_path, clean):
    data, _ = clean
    q = tmp_path / "tail.bin"
    q.write_bytes(data + b"\xee" * 40)
    rep = sdlog.read(q, OPTS).meta.report
    assert rep["status"] == "malformed" and rep["lost_bytes"][0]["start"] == len(data)


@pytest.mark.parametrize("layout,byteorder,every", [("packed", "little", 1), ("aligned", "big", 3)])
def test_vector_scan_equals_the_rule_on_heavy_damage(tmp_path, layout, byteorder, every):
    data = bytearray(make_log(tmp_path / "h.bin", n=600, seed=5, motor_every=every, layout=layout,
                              byteorder=byteorder))
    rng = np.random.default_rng(7)
    for at in rng.integers(0, len(data) - 50, 25):
        data[at:at + int(rng.integers(1, 40))] = rng.integers(0, 256, 40, dtype=np.uint8).tobytes()[:1]
    lay = SCHEMA.find_layout("packed" if layout == "packed" else "natural", byteorder)
    want = reference_scan(bytes(data), lay)
    assert len(want[1]) > 5
    for chunk in (4 * margin(lay), 5000, 1 << 20):
        assert vector_scan(bytes(data), lay, chunk) == want


CORRUPTION = st.tuples(st.sampled_from(["flip", "set", "insert", "delete", "overwrite", "truncate"]),
                       st.floats(0.0, 1.0), st.integers(1, 64), st.integers(0, 2**16))


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(corruption=CORRUPTION, seed=st.integers(0, 50), every=st.sampled_from([1, 2, 3]),
       chunk=st.sampled_from([3000, 7000, 1 << 20]))
def test_random_corruption_only_qlog_errors_and_untouched_records_recovered(tmp_path, monkeypatch, corruption,
                                                                              seed, every, chunk):
    data = make_log(tmp_path / "src.bin", n=250, seed=seed, motor_every=every)
    kind, where, size, value = corruption
    bad, start, end, shift = corrupt(data, kind, int(where * len(data)), size, value)
    path = tmp_path / "bad.bin"
    path.write_bytes(bad)
    monkeypatch.setattr(sdlog, "CHUNK_BYTES", chunk)
    acc, lost, tail = vector_scan(bad, PACKED, max(chunk, 4 * margin(PACKED)))
    assert (acc, lost, tail) == reference_scan(bad, PACKED)
    try:
        f = sdlog.read(path, OPTS)
    except QlogError:
        assert not acc or not reference_streams(bad, acc)["imu"].size
    else:
        want = reference_streams(bad, acc)
        t0 = f.meta.t0_ns // 1000
        np.testing.assert_array_equal(f.imu.t_s, (want["imu"][:, 0] - t0) / 1e6)
        np.testing.assert_array_equal(f.imu.gyro_b_rad_s, want["imu"][:, 1:4] * GYRO)
        np.testing.assert_array_equal(f.imu.accel_b_m_s2, want["imu"][:, 4:] * ACCEL)
        if want["motors"].size:
            np.testing.assert_array_equal(f.motors.t_s, (want["motors"][:, 0] - t0) / 1e6)
            np.testing.assert_array_equal(f.motors.rpm, want["motors"][:, 1:])
        assert [(x["start"], x["end"]) for x in f.meta.report["lost_bytes"]] == lost
    recs = boundaries(data)
    if bad and start >= recs[min(HEADER, len(recs) - 1)][0]:
        missing = set(untouched(recs, start, end, shift)) - set(acc)
        assert not missing
