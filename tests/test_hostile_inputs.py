"""Every command against hostile inputs: a one-line error and exit 1 or 2, never a traceback or a hang.

Inputs: an empty file, seeded random bytes, a truncated sample log, a folder of unrelated files,
/dev/null, a FIFO (watched: opening it for reading fails the test instead of hanging it), a binary
vehicle file, and output paths that cannot be written. Everything fails before any real work, so
the whole file runs in a few seconds.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from qlog.cli import main

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = ROOT / "sample_logs"
HOVER = SAMPLES / "hover" / "flight.bin"
HOVER_VEHICLE = SAMPLES / "hover" / "vehicle.toml"
DRAG = SAMPLES / "figure8_drag" / "flight.qlog"
DRAG_VEHICLE = SAMPLES / "figure8_drag" / "vehicle.toml"
EXPORTS = ("px4", "ardupilot", "betaflight", "c", "json")


def run(*args: object):
    return CliRunner().invoke(main, [str(a) for a in args])


def assert_refused(r, codes=(1, 2)) -> str:
    """Exit code in ``codes``, no traceback, and the error is one line (click's usage block has one Error: line)."""
    assert r.exit_code in codes, (r.exit_code, r.output, r.exception)
    assert "Traceback" not in r.stdout and "Traceback" not in r.stderr
    assert not isinstance(r.exception, Exception) or isinstance(r.exception, SystemExit), repr(r.exception)
    lines = [line for line in r.stderr.splitlines() if line.strip()]
    if lines and lines[-1].startswith("Error:"):  # click usage error: Usage / Try / Error
        assert r.exit_code == 2 and sum(line.startswith("Error:") for line in lines) == 1, r.stderr
        return lines[-1]
    assert len(lines) == 1 and lines[0].startswith("qlog: error: "), r.stderr
    return lines[0]


@pytest.fixture(scope="module")
def hostile(tmp_path_factory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("hostile")
    (d / "empty.bin").write_bytes(b"")
    (d / "random.bin").write_bytes(np.random.default_rng(20261218).bytes(4096))
    (d / "truncated.bin").write_bytes(HOVER.read_bytes()[:200])  # 12 records: a log, far too short
    (d / "folder").mkdir()
    (d / "folder" / "notes.txt").write_text("not a log\n")
    (d / "folder" / "noise.dat").write_bytes(np.random.default_rng(1).bytes(512))
    (d / "empty_folder").mkdir()
    (d / "vehicle.bin").write_bytes(np.random.default_rng(2).bytes(300))
    (d / "afile").write_text("I am a file, not a folder\n")
    return {p.name: p for p in d.iterdir()} | {"/dev/null": Path("/dev/null")}


@pytest.fixture
def fifo(tmp_path):
    """A FIFO and an Event set if anything opens it for reading (which would block forever)."""
    path = tmp_path / "pipe.bin"
    os.mkfifo(path)
    opened, stop = threading.Event(), threading.Event()

    def watch() -> None:
        while not stop.is_set():
            try:
                fd = os.open(path, os.O_WRONLY | os.O_NONBLOCK)  # ENXIO while nobody reads
            except OSError:
                time.sleep(0.005)
                continue
            opened.set()
            os.close(fd)  # the reader sees end of file instead of hanging

    th = threading.Thread(target=watch, daemon=True)
    th.start()
    yield path, opened
    stop.set()
    th.join()


def source_commands(src: Path, out: Path) -> dict[str, list[object]]:
    """Each command that reads a flight source, with its other arguments valid."""
    cmds = {
        "import": ["import", src, "-o", out / "x.qlog"],
        "info": ["info", src],
        "spectrogram": ["spectrogram", src, "--vehicle", HOVER_VEHICLE, "--png", out / "s.png"],
        "fit": ["fit", src, "--vehicle", HOVER_VEHICLE, "--model", "linear", "-o", out / "m.json"],
        "gap": ["gap", src, "--vehicle", HOVER_VEHICLE, "-o", out / "gap"],
        "view": ["view", src, "--vehicle", HOVER_VEHICLE, "-o", out / "v.rrd"],
    }
    for target in EXPORTS:
        cmds[f"notch-{target}"] = ["notch", src, "--vehicle", HOVER_VEHICLE, "--export", target, "-o", out / f"n_{target}"]
    return cmds


SOURCE_COMMANDS = sorted(source_commands(Path("x"), Path("o")))


@pytest.mark.parametrize("source", ["empty.bin", "random.bin", "folder", "empty_folder", "/dev/null", "afile"])
@pytest.mark.parametrize("cmd", SOURCE_COMMANDS)
def test_bad_source_is_one_line(hostile, tmp_path, cmd, source):
    line = assert_refused(run(*source_commands(hostile[source], tmp_path)[cmd]))
    assert Path(source).name in line
    assert not any(tmp_path.iterdir()), "nothing is written for a source that cannot be read"


@pytest.mark.parametrize("cmd", SOURCE_COMMANDS)
def test_fifo_source_is_refused_without_opening_it(fifo, tmp_path, cmd):
    path, opened = fifo
    line = assert_refused(run(*source_commands(path, tmp_path)[cmd]), codes=(1,))
    assert "named pipe" in line and not opened.is_set()


def test_info_on_a_folder_lists_a_fifo_as_skipped_without_opening_it(fifo, tmp_path):
    _, opened = fifo
    (tmp_path / "hover.bin").write_bytes(HOVER.read_bytes()[:30000])
    r = run("info", tmp_path, "--vehicle", HOVER_VEHICLE, "--json")
    assert r.exit_code == 0, r.output
    rows = {Path(row["path"]).name: row for row in map(json.loads, r.stdout.splitlines())}
    assert rows["hover.bin"]["status"] == "complete" and rows["pipe.bin"]["status"] == "skipped"
    assert "named pipe" in rows["pipe.bin"]["reason"] and not opened.is_set()


@pytest.mark.parametrize("cmd", SOURCE_COMMANDS)
def test_truncated_sample_log_is_read_or_refused_in_one_line(hostile, tmp_path, cmd):
    r = run(*source_commands(hostile["truncated.bin"], tmp_path)[cmd])
    if r.exit_code == 0:  # a truncated log is data: info, import and view read what it holds
        assert cmd in ("import", "info", "view") and "Traceback" not in r.output
        assert cmd != "info" or "(truncated)" in r.stderr
    else:
        assert_refused(r, codes=(1,))


def test_nonexistent_source_is_a_usage_error(tmp_path):
    for args in source_commands(tmp_path / "missing.bin", tmp_path).values():
        assert "does not exist" in assert_refused(run(*args), codes=(2,))


def vehicle_commands(vehicle: Path, out: Path) -> dict[str, list[object]]:
    return {
        "import": ["import", HOVER, "--vehicle", vehicle, "-o", out / "x.qlog"],
        "info": ["info", HOVER, "--vehicle", vehicle],
        "simulate": ["simulate", "--scenario", "hover", "--duration", "0.5", "--vehicle", vehicle, "-o", out / "sim"],
        "spectrogram": ["spectrogram", HOVER, "--vehicle", vehicle],
        "notch": ["notch", HOVER, "--vehicle", vehicle],
        "fit": ["fit", DRAG, "--vehicle", vehicle, "--model", "linear"],
        "gap": ["gap", DRAG, "--vehicle", vehicle],
        "view": ["view", HOVER, "--vehicle", vehicle, "-o", out / "v.rrd"],
    }


@pytest.mark.parametrize("cmd", sorted(vehicle_commands(Path("v"), Path("o"))))
def test_bad_vehicle_file_is_one_line_naming_it(hostile, fifo, tmp_path, cmd):
    line = assert_refused(run(*vehicle_commands(hostile["vehicle.bin"], tmp_path)[cmd]), codes=(1,))
    assert "vehicle.bin" in line and "expected UTF-8 TOML text" in line
    path, opened = fifo
    line = assert_refused(run(*vehicle_commands(path, tmp_path)[cmd]), codes=(1,))
    assert "pipe.bin" in line and not opened.is_set()
    assert not any(p.name != "pipe.bin" for p in tmp_path.iterdir())


@pytest.mark.parametrize("model", ["empty.bin", "random.bin", "folder", "/dev/null"])
def test_bad_model_file_for_export_and_apply(hostile, tmp_path, model):
    assert_refused(run("export", hostile[model], "--c", tmp_path / "c"))
    assert_refused(run("fit", DRAG, "--vehicle", DRAG_VEHICLE, "--apply", hostile[model]))


def test_fifo_model_file_is_not_opened(fifo, tmp_path):
    path, opened = fifo
    assert "named pipe" in assert_refused(run("export", path, "--c", tmp_path / "c"), codes=(1,))
    assert "named pipe" in assert_refused(run("fit", DRAG, "--vehicle", DRAG_VEHICLE, "--apply", path), codes=(1,))
    assert not opened.is_set()


def output_commands(out: Path, model: Path) -> dict[str, list[object]]:
    """Each output option of each command, pointed at ``out`` (file or folder as the option needs)."""
    cmds = {
        "import -o": ["import", HOVER, "--vehicle", HOVER_VEHICLE, "-o", out],
        "simulate -o": ["simulate", "--scenario", "hover", "--duration", "0.5", "-o", out],
        "spectrogram --png": ["spectrogram", HOVER, "--vehicle", HOVER_VEHICLE, "--png", out],
        "spectrogram --rerun": ["spectrogram", HOVER, "--vehicle", HOVER_VEHICLE, "--rerun", out],
        "notch --rerun": ["notch", HOVER, "--vehicle", HOVER_VEHICLE, "--rerun", out],
        "fit -o": ["fit", DRAG, "--vehicle", DRAG_VEHICLE, "--model", "linear", "-o", out],
        "fit --png": ["fit", DRAG, "--vehicle", DRAG_VEHICLE, "--model", "linear", "--png", out],
        "fit --rerun": ["fit", DRAG, "--vehicle", DRAG_VEHICLE, "--model", "linear", "--rerun", out],
        "export --c": ["export", model, "--c", out],
        "gap -o": ["gap", DRAG, "--vehicle", DRAG_VEHICLE, "-o", out],
        "gap --rerun": ["gap", DRAG, "--vehicle", DRAG_VEHICLE, "--rerun", out],
        "view -o": ["view", HOVER, "--vehicle", HOVER_VEHICLE, "-o", out],
        "demo -o": ["demo", "-o", out],
    }
    for target in EXPORTS:
        cmds[f"notch --export {target}"] = ["notch", HOVER, "--vehicle", HOVER_VEHICLE, "--export", target, "-o", out]
    return cmds


OUTPUT_COMMANDS = sorted(output_commands(Path("o"), Path("m")))


@pytest.fixture(scope="module")
def model_json(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("model") / "m.json"
    r = run("fit", DRAG, "--vehicle", DRAG_VEHICLE, "--model", "linear", "-o", out)
    assert r.exit_code == 0, r.output
    return out


@pytest.mark.parametrize("cmd", OUTPUT_COMMANDS)
def test_unwritable_output_is_one_line_exit_2(hostile, model_json, tmp_path, monkeypatch, cmd):
    blocker = hostile["afile"]
    before = blocker.read_bytes()
    cases = {
        "under a file": (blocker / "out.x", "afile is a file, not a folder"),
        "name too long": (tmp_path / ("n" * 300), "300 bytes long"),
    }
    for what, (out, msg) in cases.items():
        line = assert_refused(run(*output_commands(out, model_json)[cmd]), codes=(2,))
        assert msg in line and "cannot write" in line, (what, line)
    # the OS refuses to create anything in the folder (root ignores chmod, so the refusal is simulated)

    def denied(*args, **kwargs):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(tempfile, "mkstemp", denied)
    line = assert_refused(run(*output_commands(tmp_path / "new" / "out.x", model_json)[cmd]), codes=(2,))
    assert "Permission denied" in line
    monkeypatch.undo()
    assert blocker.read_bytes() == before and not any(tmp_path.iterdir())


@pytest.mark.parametrize("cmd", OUTPUT_COMMANDS)
def test_output_of_the_wrong_kind_is_one_line(hostile, model_json, cmd):
    """A folder where a file is written (or a file where a folder is) is refused, and stays as it was."""
    folder_out = cmd in ("export --c", "gap -o", "notch --export c", "import -o", "demo -o", "simulate -o")
    target = hostile["afile"] if folder_out else hostile["folder"]
    line = assert_refused(run(*output_commands(target, model_json)[cmd]), codes=(2,))
    assert ("a folder is needed" if folder_out else "a file is needed") in line
    assert hostile["afile"].read_text() == "I am a file, not a folder\n"
    assert sorted(p.name for p in hostile["folder"].iterdir()) == ["noise.dat", "notes.txt"]


@pytest.fixture(scope="module")
def tiny_log(tmp_path_factory) -> Path:
    """The first 0.5 s of the hover log: enough for notch and view, fast."""
    p = tmp_path_factory.mktemp("tiny") / "tiny.bin"
    p.write_bytes(HOVER.read_bytes()[:30000])
    return p


@pytest.mark.parametrize("cmd", ["notch", "view", "fit", "import"])
def test_failed_write_keeps_the_existing_output(tiny_log, tmp_path, monkeypatch, cmd):
    """The write itself fails (after every check passed): exit 2, one line, the previous output intact."""
    from qlog.io import load
    from qlog.io.store import save_flight
    out = tmp_path / {"notch": "n.params", "view": "v.rrd", "fit": "m.json", "import": "x.qlog"}[cmd]
    args = {"notch": ["notch", tiny_log, "--vehicle", HOVER_VEHICLE, "--export", "px4", "-o", out],
            "view": ["view", tiny_log, "--vehicle", HOVER_VEHICLE, "-o", out],
            "fit": ["fit", DRAG, "--vehicle", DRAG_VEHICLE, "--model", "linear", "-o", out],
            "import": ["import", tiny_log, "--vehicle", HOVER_VEHICLE, "-o", out]}[cmd]
    if cmd == "import":
        save_flight(load(tiny_log, vehicle=HOVER_VEHICLE), out)
        before = sorted((p.name, p.read_bytes()) for p in out.iterdir())
    else:
        out.write_bytes(b"previous output\n")
    real_replace = os.replace

    def full(src, dst):
        if Path(dst).resolve().parent == tmp_path.resolve() or Path(src).resolve().parent == tmp_path.resolve():
            raise OSError(28, "No space left on device")
        return real_replace(src, dst)

    monkeypatch.setattr(os, "replace", full)
    if cmd == "import":  # the store exchanges an existing flight with renameat2, not os.replace
        import qlog.io.store as store

        def no_space(src, dst, flags):
            raise OSError(28, "No space left on device", str(src))

        monkeypatch.setattr(store, "_renameat2", no_space)
    line = assert_refused(run(*args), codes=(2,))
    monkeypatch.undo()
    assert "No space left on device" in line and out.name in line
    if cmd == "import":
        assert sorted((p.name, p.read_bytes()) for p in out.iterdir()) == before
        assert len(load(out).imu.t_s) > 0
        assert sorted(p.name for p in tmp_path.iterdir()) == [out.name]
    else:
        assert out.read_bytes() == b"previous output\n"
        assert [p.name for p in tmp_path.iterdir()] == [out.name], "no temporary file is left behind"


def test_unexpected_exception_is_one_line_exit_3(monkeypatch, tmp_path):
    import qlog.app.pipeline

    def boom(*args, **kwargs):
        raise RuntimeError("injected\nfailure")

    monkeypatch.setattr(qlog.app.pipeline, "describe", boom)
    r = run("info", DRAG)
    assert r.exit_code == 3 and "Traceback" not in r.output
    expected = "qlog: internal error: RuntimeError: injected failure (rerun with --debug for the traceback)"
    assert r.stderr.splitlines() == [expected]
    for args in (["--debug", "info", DRAG], ["info", DRAG, "--debug"]):
        r = run(*args)
        assert isinstance(r.exception, RuntimeError) and r.exc_info[2] is not None
        assert "internal error" not in r.stderr


def test_interrupt_and_closed_pipe_are_quiet(monkeypatch):
    import qlog.app.pipeline

    for exc, code in ((KeyboardInterrupt, 130), (BrokenPipeError, 1)):
        def stop(*args, exc=exc, **kwargs):
            raise exc()

        monkeypatch.setattr(qlog.app.pipeline, "describe", stop)
        r = run("info", DRAG)
        assert r.exit_code == code and r.stdout == "" and r.stderr == ""


def test_console_entry_point_exit_codes(hostile, tmp_path):
    """``python -m qlog`` (click standalone mode) exits with the codes the guard chooses."""
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    inject = ("import sys, qlog.app.pipeline as p\n"
              "def boom(*a, **k): raise RuntimeError('injected')\n"
              "p.describe = boom\n"
              "from qlog.cli import main\nmain()\n")
    cases = [([sys.executable, "-m", "qlog", "view", HOVER, "-o", hostile["afile"] / "v.rrd"], 2, "qlog: error: "),
             ([sys.executable, "-c", inject, "info", DRAG], 3, "qlog: internal error: RuntimeError: injected"),
             ([sys.executable, "-c", inject, "info", DRAG, "--debug"], 1, "Traceback")]
    for argv, code, start in cases:
        p = subprocess.run([str(a) for a in argv], capture_output=True, text=True, env=env, cwd=tmp_path,
                           timeout=60, check=False)
        assert p.returncode == code, (argv, p.returncode, p.stderr)
        if start == "Traceback":
            assert p.stderr.startswith("Traceback") and "RuntimeError: injected" in p.stderr
        else:
            assert len(p.stderr.splitlines()) == 1 and p.stderr.startswith(start), p.stderr


@pytest.mark.parametrize("args", [
    ["simulate", "--scenario", "hover", "-o", "{tmp}/s", "--duration", "nan"],
    ["simulate", "--scenario", "hover", "-o", "{tmp}/s", "--duration", "0"],
    ["simulate", "--scenario", "hover", "-o", "{tmp}/s", "--duration", "inf"],
    ["simulate", "--scenario", "hover", "-o", "{tmp}/s", "--imu-rate", "1e12"],
    ["simulate", "--scenario", "hover", "-o", "{tmp}/s", "--odom-rate", "1e9"],
    ["simulate", "--scenario", "hover", "-o", "{tmp}/s", "--seed", "-1"],
    ["info", HOVER, "--gyro-scale", "nan"],
    ["spectrogram", HOVER, "--window", "nan"],
    ["notch", HOVER, "--q", "nan"],
    ["notch", HOVER, "--rpm-smoothing", "inf"],
    ["notch", HOVER, "--optimize", "--phase-budget", "inf"],
    ["fit", DRAG, "--holdout", "nan"],
    ["gap", DRAG, "--vehicle", DRAG_VEHICLE, "--holdout", "nan"],
    ["import", DRAG, DRAG, "-o", "{tmp}/x.qlog", "--align", "inf"],
], ids=lambda a: " ".join(str(x) for x in a[:1] + a[-2:]))
def test_numbers_out_of_range_or_not_finite_are_usage_errors(tmp_path, args):
    line = assert_refused(run(*[str(a).replace("{tmp}", str(tmp_path)) for a in args]), codes=(2,))
    assert "finite" in line or "range" in line
    assert not any(tmp_path.iterdir())


def test_spectrogram_window_longer_than_the_log_is_refused_before_allocating_it():
    line = assert_refused(run("spectrogram", HOVER, "--vehicle", HOVER_VEHICLE, "--window", "1e6"), codes=(1,))
    assert "longer than IMU stream 'imu' (10 s)" in line
