"""SD-log importer on a seeded mutation corpus: one-line QlogErrors, an honest status, and every record whose
bytes (and time source) the damage did not touch recovered."""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from mutations import corpus
from test_sdlog_corruption import HEADER, OPTS, _records, boundaries, make_log, untouched

from qlog.errors import QlogError
from qlog.io.sdlog import reader as sdlog


def _clean() -> bytes:
    with tempfile.TemporaryDirectory() as d:
        return make_log(Path(d) / "clean.bin", n=250, seed=3)


CLEAN = _clean()
RECS = boundaries(CLEAN)


@pytest.fixture(scope="module")
def original(tmp_path_factory):
    p = tmp_path_factory.mktemp("sd") / "clean.bin"
    p.write_bytes(CLEAN)
    f = sdlog.read(p, OPTS)
    assert f.meta.report["status"] == "complete" and len(f.imu) == 250 and len(f.motors) == 250
    return f


def _rows_by_offset(f) -> dict[int, tuple]:
    """Original record offset -> its (stamp, values) tuple in the clean flight (records are in stamp order)."""
    imu = sorted(_records(f)[0])
    rpm = sorted(_records(f)[1])
    out, k_imu, k_rpm = {}, 0, 0
    for p, _, ty in RECS:
        if ty == 1:
            out[p], k_imu = ("imu", imu[k_imu]), k_imu + 1
        else:
            out[p], k_rpm = ("rpm", rpm[k_rpm]), k_rpm + 1
    return out


def _only_reported_gaps(f, original, cut: bool) -> None:
    """A complete import of damaged bytes may miss records only inside a gap it reports, or after the end of a
    file cut at a record boundary: the format has no record counter and no end marker, so whole records cut
    out leave a valid log whose only trace is the jump of the stamps (or nothing, at the end)."""
    for name, s0 in original.streams.items():
        t_new = f.streams[name].t_s + f.meta.t0_ns * 1e-9
        t_old = s0.t_s + original.meta.t0_ns * 1e-9
        missing = sorted(set(t_old.round(6)) - set(t_new.round(6)))
        gaps = [(g["t_s"] + f.meta.t0_ns * 1e-9, g["length_s"]) for g in f.meta.report["streams"][name]["gaps"]]
        for t in missing:
            assert any(a < t < a + L for a, L in gaps) or (cut and t > t_new[-1]), (name, t)


@pytest.mark.parametrize("mutant", list(corpus(CLEAN, per_kind=8, header_bytes=HEADER * 30)), ids=lambda m: m.name)
def test_sdlog_mutant(tmp_path, original, mutant):
    p = tmp_path / "m.bin"
    p.write_bytes(mutant.data)
    start, end = mutant.damaged
    try:
        f = sdlog.read(p, OPTS)
    except QlogError as e:
        assert str(e) and "\n" not in str(e)
        assert start < RECS[min(HEADER, len(RECS) - 1)][0] or not mutant.data  # only damage near the start
        return
    rep = f.meta.report
    assert rep["status"] in ("complete", "truncated", "malformed")
    if rep["status"] == "complete" and mutant.data != CLEAN:
        _only_reported_gaps(f, original, mutant.kind in ("truncate", "header_only"))
    if rep["status"] != "malformed":
        assert not rep["lost_bytes"]
    if start >= RECS[min(HEADER, len(RECS) - 1)][0]:
        shift = len(mutant.data) - len(CLEAN)
        rows = _rows_by_offset(original)
        imu, rpm = _records(f)
        for q in untouched(RECS, start, end, shift):
            o = q if q < start else q - shift
            kind, row = rows[o]
            assert row in (imu if kind == "imu" else rpm), (kind, o)
