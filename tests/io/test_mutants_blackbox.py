"""Blackbox importer on a seeded mutation corpus of a written log: one-line QlogErrors or an honest report."""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from mutations import corpus
from test_blackbox import _signals, write_blackbox

from qlog.errors import QlogError
from qlog.io import ImportOptions
from qlog.io.blackbox import reader as bb


def _clean() -> bytes:
    """Two logs of 120 frames (about 5 KB): the corpus is built at collection time, for the test ids."""
    gyro, acc, motors = _signals(120)
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "clean.bbl"
        write_blackbox(p, gyro, acc, motors, logs=2)
        return p.read_bytes()


CLEAN = _clean()
HEADER_BYTES = CLEAN.index(b"\nI") + 1


@pytest.fixture(scope="module")
def original(tmp_path_factory):
    p = tmp_path_factory.mktemp("bb") / "clean.bbl"
    p.write_bytes(CLEAN)
    f = bb.read(p, ImportOptions())
    assert f.meta.report["status"] == "complete"
    return f


@pytest.mark.parametrize("mutant", list(corpus(CLEAN, per_kind=8, header_bytes=HEADER_BYTES)), ids=lambda m: m.name)
def test_blackbox_mutant(tmp_path, original, mutant):
    p = tmp_path / "m.bbl"
    p.write_bytes(mutant.data)
    try:
        f = bb.read(p, ImportOptions())
    except QlogError as e:
        assert str(e) and "\n" not in str(e)
        return
    rep = f.meta.report
    assert rep["status"] in ("complete", "truncated", "malformed")
    if rep["status"] == "complete" and mutant.data != CLEAN:
        # no checksum: a damaged value can go unseen, but no record may be lost or invented unreported
        assert {k: len(s) for k, s in f.streams.items()} == {k: len(s) for k, s in original.streams.items()}
    if rep["status"] != "malformed":
        assert not rep["lost_bytes"]
