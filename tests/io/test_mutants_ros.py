"""Seeded mutation corpora of every ROS container: a one-line QlogError or a flight whose status is honest.

For each container (ROS 1 bag plain and lz4; ROS 2 bag with a damaged .db3, message-compressed .db3 or
metadata.yaml; ROS 2 bag with mcap storage; plain MCAP) the 56 mutants of ``tests/mutations.py`` are
imported. A returned flight must say ``complete`` only when nothing the file declares is missing (no
lost, missing or tail bytes, and every message of the intact file read), and a truncated file is never
``complete`` unless the cut only removed bytes that declare nothing.
"""

from __future__ import annotations

import re
import shutil
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from mutations import KINDS, Mutant, corpus
from ros_fixtures import small_flight

from qlog.errors import QlogError
from qlog.flight import Flight
from qlog.io import load
from qlog.io.ros.writers import write_mcap, write_rosbag1, write_rosbag2

PER_KIND = 8
NAMES = [f"{kind}-{seed}" for kind in KINDS for seed in range(PER_KIND)]
STATUS = {"complete", "truncated", "malformed"}
MESSAGES = 60 + 30 + 60
"""imu, odometry and motors messages of the fixture flight."""
CASES = ["rosbag1-lz4", "rosbag1", "rosbag2-db3", "rosbag2-metadata", "rosbag2-zstd", "rosbag2-mcap", "mcap"]


class Corpus:
    """One container: where it is, the file inside it that is damaged, the intact import, the mutants."""

    def __init__(self, fmt: str, src: Path, victim: Path) -> None:
        self.fmt, self.src, self.victim = fmt, src, victim
        self.data = victim.read_bytes()
        self.intact = load(src, format=fmt).meta.report
        self.mutants = {m.name: m for m in corpus(self.data, per_kind=PER_KIND)}


@pytest.fixture(scope="module")
def corpora(tmp_path_factory) -> dict[str, Corpus]:
    d = tmp_path_factory.mktemp("ros_mutants")
    f = small_flight(imu_hz=100.0, odom_hz=50.0, duration_s=0.6)   # 150 messages, a few chunks each
    bag1 = write_rosbag1(f, d / "lz4.bag", chunk_size=1 << 13, compression="lz4")
    plain = write_rosbag1(f, d / "plain.bag", chunk_size=1 << 13)
    b2 = write_rosbag2(f, d / "b2", storage="sqlite3")
    b2m = write_rosbag2(f, d / "b2m", storage="mcap")
    b2z = write_rosbag2(f, d / "b2z", compression="message")
    mc = write_mcap(f, d / "f.mcap", chunk_size=1 << 13)
    return {
        "rosbag1-lz4": Corpus("rosbag1", bag1, bag1),
        "rosbag1": Corpus("rosbag1", plain, plain),
        "rosbag2-db3": Corpus("rosbag2", b2, next(b2.glob("*.db3"))),
        "rosbag2-metadata": Corpus("rosbag2", b2, b2 / "metadata.yaml"),
        "rosbag2-zstd": Corpus("rosbag2", b2z, next(b2z.glob("*.db3"))),
        "rosbag2-mcap": Corpus("rosbag2", b2m, next(b2m.glob("*.mcap"))),
        "mcap": Corpus("mcap", mc, mc),
    }


def _install(c: Corpus, m: Mutant, root: Path) -> Path:
    """A copy of the container with the victim file replaced by the mutant; the path to load."""
    root.mkdir(parents=True, exist_ok=True)
    if c.src.is_dir():
        dst = root / c.src.name
        shutil.copytree(c.src, dst)
        (dst / c.victim.name).write_bytes(m.data)
        return dst
    dst = root / c.src.name
    dst.write_bytes(m.data)
    return dst


def _cut_declares_nothing(c: Corpus, m: Mutant) -> bool:
    """A truncation that removed only bytes declaring nothing (trailing whitespace of metadata.yaml)."""
    if c.victim.name == "metadata.yaml":
        return m.data.rstrip() == c.data.rstrip()
    return False                                  # the binary containers declare every byte to their end


def test_the_corpora_are_damaged_and_the_intact_files_complete(corpora) -> None:
    for name, c in corpora.items():
        assert c.intact["status"] == "complete" and c.intact["records_read"] == MESSAGES, name
        chunks = re.search(r"(\d+) chunk", c.intact["layout"])
        assert c.fmt == "rosbag2" or int(chunks.group(1)) >= 3, name      # damage can spare whole chunks
        assert list(c.mutants) == NAMES, name
        assert all(m.data != c.data for m in c.mutants.values()), name


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("case", CASES)
def test_mutant(corpora, tmp_path: Path, case: str, name: str) -> None:
    c = corpora[case]
    m = c.mutants[name]
    path = _install(c, m, tmp_path)
    try:
        f = load(path, format=c.fmt)
    except QlogError as e:
        text = str(e)
        assert text and "\n" not in text and "Traceback" not in text
        return
    assert isinstance(f, Flight)
    rep = f.meta.report
    assert rep["status"] in STATUS and rep["format"] == c.fmt
    assert rep["records_kept"] <= rep["records_read"]
    if rep["status"] == "complete":
        assert not rep["lost_bytes"] and not rep["missing_bytes"] and rep["truncated_tail_bytes"] == 0
        assert rep["records_read"] == c.intact["records_read"], "complete, yet declared messages are missing"
    if m.kind in ("truncate", "header_only") and not _cut_declares_nothing(c, m):
        assert rep["status"] != "complete", f"cut at byte {m.damaged[0]} of {len(c.data)} reported complete"
        assert rep["records_read"] <= c.intact["records_read"]


@pytest.mark.parametrize("case", ["rosbag1", "rosbag2-db3", "rosbag2-mcap", "mcap"])
def test_nothing_but_the_magic_is_never_complete(corpora, tmp_path: Path, case: str) -> None:
    c = corpora[case]
    magic = {"rosbag1": 13, "rosbag2-db3": 16}.get(case, 8)
    for cut in (magic, magic + 1, 100):
        m = Mutant(f"cut-{cut}", "truncate", c.data[:cut], (cut, len(c.data)))
        path = _install(c, m, tmp_path / str(cut))
        try:
            rep = load(path, format=c.fmt).meta.report
        except QlogError as e:
            assert "\n" not in str(e)
            continue
        assert rep["status"] == "truncated" and rep["records_read"] == 0, cut
