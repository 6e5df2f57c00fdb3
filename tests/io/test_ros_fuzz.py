"""Truncation and byte corruption of every ROS container: a QlogError or a flight plus a report."""

from __future__ import annotations

import shutil
import sys
import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

sys.path.insert(0, str(Path(__file__).resolve().parent))
from ros_fixtures import small_flight

from qlog.errors import QlogError
from qlog.flight import Flight
from qlog.io import load
from qlog.io.ros.writers import write_mcap, write_rosbag1, write_rosbag2

FUZZ = settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
STATUS = {"complete", "truncated", "malformed"}


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict[str, tuple[str, Path, Path]]:
    """format -> (registry name, path to load, the byte file inside it to damage)."""
    d = tmp_path_factory.mktemp("ros_fuzz")
    f = small_flight(imu_hz=100.0, odom_hz=50.0, duration_s=1.0)
    bag1 = write_rosbag1(f, d / "f.bag", chunk_size=1 << 12, compression="lz4")
    bag1_plain = write_rosbag1(f, d / "p.bag", chunk_size=1 << 12)
    mc = write_mcap(f, d / "f.mcap", chunk_size=1 << 12)
    b2 = write_rosbag2(f, d / "b2", storage="sqlite3")
    b2m = write_rosbag2(f, d / "b2m", storage="mcap")
    return {
        "rosbag1-lz4": ("rosbag1", bag1, bag1),
        "rosbag1": ("rosbag1", bag1_plain, bag1_plain),
        "mcap": ("mcap", mc, mc),
        "rosbag2": ("rosbag2", b2, next(b2.glob("*.db3"))),
        "rosbag2-mcap": ("rosbag2", b2m, next(b2m.glob("*.mcap"))),
        "rosbag2-metadata": ("rosbag2", b2, b2 / "metadata.yaml"),
    }


def _damaged_copy(src: Path, victim: Path, damage) -> tuple[Path, tempfile.TemporaryDirectory]:
    tmp = tempfile.TemporaryDirectory()
    root = Path(tmp.name)
    if src.is_dir():
        dst = root / src.name
        shutil.copytree(src, dst)
        target = dst / victim.name
    else:
        dst = target = root / src.name
        shutil.copy(src, dst)
    data = bytearray(target.read_bytes())
    target.write_bytes(bytes(damage(data)))
    return dst, tmp


def _check(fmt: str, path: Path, cut: bool = False) -> None:
    """A one-line QlogError, or a flight whose status is honest (``cut``: the file lost its tail)."""
    try:
        f = load(path, format=fmt)
    except QlogError as e:
        assert str(e) and "\n" not in str(e)
        return
    assert isinstance(f, Flight)
    rep = f.meta.report
    assert rep["status"] in STATUS and rep["format"] == fmt
    assert rep["records_kept"] <= rep["records_read"]
    if rep["status"] == "complete":
        assert not rep["lost_bytes"] and not rep["missing_bytes"] and not rep["truncated_tail_bytes"]
    if cut:
        assert rep["status"] != "complete"


KINDS = ["rosbag1-lz4", "rosbag1", "mcap", "rosbag2", "rosbag2-mcap"]


@pytest.mark.parametrize("kind", KINDS)
@FUZZ
@given(frac=st.floats(0.0, 1.0))
def test_truncation(files, kind: str, frac: float) -> None:
    fmt, src, victim = files[kind]
    n = victim.stat().st_size
    path, tmp = _damaged_copy(src, victim, lambda b: b[: int(frac * n)])
    with tmp:
        _check(fmt, path, cut=int(frac * n) < n)


@pytest.mark.parametrize("kind", KINDS + ["rosbag2-metadata"])
@FUZZ
@given(
    flips=st.lists(
        st.tuples(st.floats(0.0, 1.0, exclude_max=True), st.integers(0, 255)), min_size=1, max_size=12
    )
)
def test_byte_corruption(files, kind: str, flips: list[tuple[float, int]]) -> None:
    fmt, src, victim = files[kind]

    def damage(b: bytearray) -> bytearray:
        for at, value in flips:
            b[int(at * len(b))] = value
        return b

    path, tmp = _damaged_copy(src, victim, damage)
    with tmp:
        _check(fmt, path)


@pytest.mark.parametrize("kind", ["rosbag1", "mcap"])
@FUZZ
@given(start=st.floats(0.0, 1.0), length=st.integers(1, 4096), fill=st.integers(0, 255))
def test_zeroed_or_filled_spans(files, kind: str, start: float, length: int, fill: int) -> None:
    fmt, src, victim = files[kind]

    def damage(b: bytearray) -> bytearray:
        i = int(start * len(b))
        b[i : i + length] = bytes([fill]) * len(b[i : i + length])
        return b

    path, tmp = _damaged_copy(src, victim, damage)
    with tmp:
        _check(fmt, path)
