"""Saves killed with SIGKILL: the path always loads the old or the new flight, and the next save
removes what the killed one left.

A fork server (``store_kill_worker.py``) runs each save in a child process. The child either kills
itself at its k-th filesystem step (``store._checkpoint``), for every k until the save completes, or
is killed by the server after a seeded delay while it saves bigger flights in a loop. The asserted
invariant does not depend on where a timed kill lands, so no run can fail by chance.
"""

from __future__ import annotations

import json
import os
import random
import shutil
import subprocess
import sys
import threading
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
sys.path.insert(0, str(HERE))

from store_kill_worker import flights, no_exchange
from test_store import assert_flights_equal

from qlog.errors import SchemaError
from qlog.io import store
from qlog.io.store import load_flight, save_flight

FLIGHTS = flights()

pytestmark = pytest.mark.skipif(not hasattr(os, "fork"), reason="the kill worker forks")


class Worker:
    def __init__(self, folder: Path) -> None:
        self.folder = folder
        env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1",
                   JE_ARROW_MALLOC_CONF="background_thread:false",
                   PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
        self.proc = subprocess.Popen([sys.executable, str(HERE / "store_kill_worker.py")], text=True, env=env,
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, cwd=folder)
        # a hung child must fail the test, not hang it: readline() returns "" once the worker is killed
        self.watchdog = threading.Timer(240, self.proc.kill)
        self.watchdog.start()
        self.ready = self.proc.stdout.readline().strip()
        assert self.ready.startswith("ready"), self.ready

    def ask(self, *words) -> list[str]:
        self.proc.stdin.write(" ".join(map(str, words)) + "\n")
        self.proc.stdin.flush()
        lines = []
        while (line := self.proc.stdout.readline()) != "end\n":
            assert line, f"the worker died (or hung) after {words}: {lines}"
            lines.append(line.strip())
        return lines

    def close(self) -> None:
        self.watchdog.cancel()
        self.proc.stdin.close()
        self.proc.wait(timeout=30)


@pytest.fixture(scope="module")
def worker(tmp_path_factory):
    w = Worker(tmp_path_factory.mktemp("kill"))
    yield w
    w.close()


def which(dest: Path) -> str | None:
    """The name of the flight at ``dest`` (None when nothing is there), checking it loads whole."""
    if not os.path.lexists(dest):
        return None
    f = load_flight(dest)
    expected = FLIGHTS[f.meta.name]
    if f.meta.name.startswith("big"):
        assert {k: len(s) for k, s in f.streams.items()} == {k: len(s) for k, s in expected.streams.items()}
    else:
        assert_flights_equal(expected, f)
    return f.meta.name


def leftovers(dest: Path) -> list[str]:
    """Temporaries beside ``dest``, and files in it that its manifest does not name."""
    out = sorted(p.name for p in dest.parent.iterdir() if p.name.startswith(f".{dest.name}."))
    if dest.is_dir():
        named = {i["file"] for i in json.loads((dest / "manifest.json").read_text())["streams"].values()}
        out += sorted(f"{dest.name}/{n}" for n in os.listdir(dest) if n not in named | {"manifest.json"})
    return out


def clean_save(dest: Path, name: str, mode: str, monkeypatch) -> None:
    """A save by this process; it must remove everything the killed saves left."""
    with monkeypatch.context() as m:
        if mode == "inplace":
            m.setattr(store, "_renameat2", no_exchange)
        save_flight(FLIGHTS[name], dest)
    assert leftovers(dest) == []
    assert which(dest) == name


@pytest.mark.parametrize("mode", ["fresh", "swap", "inplace"])
def test_kill_at_every_step(worker, mode, monkeypatch):
    """fresh: nothing at the path before; swap: renameat2 exchange; inplace: the fallback."""
    dest = worker.folder / f"{mode}.qlog"
    if mode != "fresh":
        clean_save(dest, "old", mode, monkeypatch)
    steps = []
    for k in range(1, 100):
        if mode == "fresh":
            shutil.rmtree(dest, ignore_errors=True)
        before = which(dest)
        assert before == (None if mode == "fresh" else "old")
        # a second save starts among what the first left; killing it early kills its clean-up
        answers = []
        for kill_at in (k, 1 + k % 3):
            state = which(dest)
            answer, = worker.ask("step", "inplace" if mode == "inplace" else "swap", kill_at, "new", dest)
            assert answer.startswith(("killed", "done")), answer
            assert which(dest) in {state, "new"}, (k, answer)
            answers.append(answer)
        clean_save(dest, "old", mode, monkeypatch)
        steps += [a.split()[-1] for a in answers]
        if answers[0] == "done":
            break
    else:
        pytest.fail("the save never completed")
    expected = {"temp_created", "stream_written", "manifest_written", "stale_temp_removed"}
    expected |= {"fresh": {"renamed"}, "swap": {"swapped"},
                 "inplace": {"stream_staged", "manifest_staged", "manifest_switched", "old_stream_removed",
                             "stale_file_removed"}}[mode]
    assert expected <= set(steps), sorted(set(steps))


def test_timed_kills(worker, monkeypatch):
    """Real SIGKILLs at seeded delays into a loop saving two bigger flights in turn."""
    rng = random.Random(12)
    for mode in ["swap", "swap", "swap", "inplace", "inplace"]:
        dest = worker.folder / f"timed_{mode}.qlog"
        clean_save(dest, "big_old", mode, monkeypatch)
        answers = worker.ask("timed", mode, round(rng.uniform(0.05, 0.6), 3), dest)
        assert not [a for a in answers if a.startswith("error")], answers
        assert which(dest) in {"big_old", "big_new"}
    clean_save(dest, "big_old", mode, monkeypatch)


def test_worker_forks_a_single_threaded_process(worker):
    """Forking a process with other threads could copy a held lock into the child."""
    assert worker.ready == "ready 1"


def test_damaged_flight_still_fails_to_load(worker):
    """``which`` must be able to fail: a flight with a stream file cut short does not load."""
    dest = worker.folder / "cut.qlog"
    save_flight(FLIGHTS["old"], dest)
    with open(dest / "imu.parquet", "r+b") as fh:
        fh.truncate(100)
    with pytest.raises(SchemaError):
        which(dest)
