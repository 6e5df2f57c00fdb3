"""Fork server for ``test_store_kill.py``: saves a flight in a child process and SIGKILLs it.

Run as ``python store_kill_worker.py``; reads one command a line on stdin:

``step MODE K FLIGHT DEST``
    a child saves FLIGHT to DEST and SIGKILLs itself at the K-th call of ``store._checkpoint``;
``timed MODE SECONDS DEST``
    a child saves ``big_new`` and ``big_old`` to DEST in turn until the server SIGKILLs it after
    SECONDS.

MODE is ``swap`` (this system's renameat2) or ``inplace`` (renameat2 answers EINVAL, as on NFS, so
the save takes the in-place fallback). The child writes ``killed STEP``, ``done`` or ``error ...``;
the server adds ``end`` once the child is reaped (reaped, so that its PID is dead for the next save).

The server only forks and waits: the children do all the writing, so the server never starts Arrow's
thread pool and, with jemalloc's background thread switched off (``JE_ARROW_MALLOC_CONF``, set by
the test), every fork copies a single-threaded process.
"""

from __future__ import annotations

import errno
import os
import signal
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from test_store import full_flight

from qlog.io import store


def flights() -> dict:
    """The flights the tests save: ``new`` has other streams and lengths than ``old``."""
    few = {"imu_2": None, "odometry": None, "thrust": None, "reference": None}  # fewer steps to kill at
    old = full_flight(n=40).with_streams(**few).with_meta(name="old")
    new = full_flight(n=60, rotors=6).with_streams(**few, battery=None).with_meta(name="new")
    return {"old": old, "new": new,
            "big_old": full_flight(n=4000).with_meta(name="big_old"),
            "big_new": full_flight(n=6000, rotors=6).with_meta(name="big_new")}


def no_exchange(src, dst, flags):
    raise OSError(errno.EINVAL, os.strerror(errno.EINVAL), str(src))


def say(line: str) -> None:
    os.write(1, (line + "\n").encode())


def child(mode: str, kill_at: int | None, names: list[str], dest: Path) -> None:
    if mode == "inplace":
        store._renameat2 = no_exchange
    calls = 0

    def checkpoint(step: str) -> None:
        nonlocal calls
        calls += 1
        if calls == kill_at:
            say(f"killed {step}")
            os.kill(os.getpid(), signal.SIGKILL)

    store._checkpoint = checkpoint
    try:
        i = 0
        while True:
            store.save_flight(FLIGHTS[names[i % len(names)]], dest)
            i += 1
            if kill_at is not None:
                break
        say("done")
    except BaseException as e:  # noqa: BLE001 - reported to the test, which fails on it
        say(f"error {e!r}")
        os._exit(1)
    os._exit(0)


def serve() -> None:
    for line in sys.stdin:
        cmd, mode, arg, *rest = line.split()
        pid = os.fork()
        if pid == 0:
            if cmd == "step":
                child(mode, int(arg), [rest[0]], Path(rest[1]))
            else:
                child(mode, None, ["big_new", "big_old"], Path(rest[0]))
        if cmd == "timed":
            time.sleep(float(arg))
            os.kill(pid, signal.SIGKILL)
        os.waitpid(pid, 0)
        say("end")


FLIGHTS = flights()
import pandas  # noqa: F401 - pyarrow imports it on first use: once here, not in every child

for _f in FLIGHTS.values():  # fill the schema caches once here too
    for _name, _s in _f.streams.items():
        store.validate_stream_columns(_name, _s.columns().keys(), where=_name)

if __name__ == "__main__":
    say(f"ready {len(os.listdir('/proc/self/task')) if os.path.isdir('/proc/self/task') else 1}")
    serve()
