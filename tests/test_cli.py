import json
import re
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from qlog.cli import main
from qlog.flight import Flight, FlightMeta, Imu, Motors
from qlog.io.store import save_flight

ROOT = Path(__file__).resolve().parents[1]


def small_flight():
    t = np.arange(100) * 0.002
    return Flight(FlightMeta(name="s"), {
        "imu": Imu(t, gyro_b_rad_s=np.zeros((100, 3)), accel_b_m_s2=np.tile([0, 0, 9.81], (100, 1))),
        "motors": Motors(t, rpm=np.full((100, 4), 6000.0), attrs={"rpm_source": "commanded"})})


def run(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


@pytest.mark.parametrize("cmd", ["import", "info", "simulate", "demo"])
def test_help_has_example(cmd):
    r = run(cmd, "--help")
    assert r.exit_code == 0 and "Example:" in r.output and "qlog " + cmd in r.output


def test_info_json_and_text(tmp_path):
    save_flight(small_flight(), tmp_path / "a.qlog")
    r = run("info", tmp_path / "a.qlog", "--json")
    assert r.exit_code == 0
    d = json.loads(r.stdout)
    assert d["streams"]["imu"]["rows"] == 100 and d["streams"]["imu"]["rate_hz"] == pytest.approx(500.0)
    r = run("info", tmp_path / "a.qlog")
    assert r.exit_code == 0 and r.stdout == "" and "imu" in r.stderr


def test_info_folder_one_object_per_line(tmp_path):
    save_flight(small_flight(), tmp_path / "a.qlog")
    save_flight(small_flight(), tmp_path / "sub" / "b.qlog")
    (tmp_path / "notes.txt").write_text("not a log")
    r = run("info", tmp_path, "--json")
    assert r.exit_code == 0, r.output
    rows = [json.loads(line) for line in r.stdout.splitlines()]
    by = {Path(x["path"]).name: x for x in rows}
    assert set(by) == {"a.qlog", "b.qlog", "notes.txt"}
    assert by["notes.txt"]["status"] == "skipped" and by["a.qlog"]["status"] == "complete"


def test_info_folder_exit_1_when_a_log_cannot_be_read(tmp_path):
    save_flight(small_flight(), tmp_path / "a.qlog")
    save_flight(small_flight(), tmp_path / "b.qlog")
    (tmp_path / "b.qlog" / "imu.parquet").write_bytes(b"garbage")
    r = run("info", tmp_path, "--json")
    assert r.exit_code == 1
    rows = {Path(x["path"]).name: x for x in map(json.loads, r.stdout.splitlines())}
    assert rows["a.qlog"]["status"] == "complete" and rows["b.qlog"]["status"] == "error"


def test_bad_data_is_one_line_exit_1(tmp_path):
    p = tmp_path / "junk.bin"
    p.write_bytes(bytes(range(256)) * 10)
    r = run("info", p)
    assert r.exit_code == 1
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("qlog: error:") and "junk.bin" in lines[0]
    assert "Traceback" not in r.output
    r = run("info", p, "--debug")
    assert r.exit_code == 1 and r.exception is not None


def test_bad_usage_exit_2(tmp_path):
    assert run("info").exit_code == 2
    assert run("info", tmp_path / "missing").exit_code == 2
    assert run("import", tmp_path).exit_code == 2  # -o missing
    assert run("info", tmp_path, "--map", "imu").exit_code == 2
    assert run("simulate", "--scenario", "nope", "-o", tmp_path / "x").exit_code == 2
    assert run("simulate", "--scenario", "hover", "--effect", "warp:x=1", "-o", tmp_path / "x").exit_code == 2


def test_import_from_saved_flight_round_trips(tmp_path):
    save_flight(small_flight(), tmp_path / "a.qlog")
    r = run("import", tmp_path / "a.qlog", "-o", tmp_path / "b.qlog", "--json")
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["output"] == str(tmp_path / "b.qlog")
    assert (tmp_path / "b.qlog" / "manifest.json").exists()


def test_ci_runs_exactly_the_readme_test_command():
    readme = (ROOT / "README.md").read_text()
    ci = (ROOT / ".ci" / "run").read_text()
    cmd = [line for line in ci.splitlines() if line and not line.startswith(("#", "set ", "cd "))]
    assert len(cmd) == 1
    assert cmd[0] in re.findall(r"```sh\n(.*?)\n```", readme, re.DOTALL)
