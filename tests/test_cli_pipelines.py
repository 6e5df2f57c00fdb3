"""The pipeline commands through click: exit codes, --json on stdout, files written."""

import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from qlog.cli import main

SAMPLES = Path(__file__).resolve().parents[1] / "sample_logs"
HOVER = [str(SAMPLES / "hover" / "flight.bin"), "--vehicle", str(SAMPLES / "hover" / "vehicle.toml")]
DRAG = [str(SAMPLES / "figure8_drag" / "flight.qlog"), "--vehicle", str(SAMPLES / "figure8_drag" / "vehicle.toml")]


def run(*args):
    r = CliRunner().invoke(main, [str(a) for a in args])
    return r, (json.loads(r.stdout) if r.exit_code == 0 and "--json" in args else None)


def test_spectrogram_json_png_and_rerun(tmp_path):
    r, d = run("spectrogram", *HOVER, "--axis", "accel_x", "--png", tmp_path / "s.png", "--rerun", tmp_path / "s.rrd",
               "--json")
    assert r.exit_code == 0, r.output
    assert list(d["axes"]) == ["accel_x"] and d["lines"]["available"]
    assert (tmp_path / "s.png").stat().st_size > 10_000 and (tmp_path / "s.rrd").exists()


@pytest.mark.parametrize("target,name", [("px4", "n.params"), ("ardupilot", "n.param"), ("betaflight", "n.txt"),
                                         ("json", "n.json"), ("c", "c_out")])
def test_notch_exports(tmp_path, target, name):
    r, d = run("notch", *HOVER, "--export", target, "-o", tmp_path / name, "--json")
    assert r.exit_code == 0, r.output
    assert set(d["variance"]) >= {"raw", "static", "dynamic"}
    assert all(Path(f).exists() for f in d["exported"]["files"])


def test_notch_export_needs_output():
    r, _ = run("notch", *HOVER, "--export", "px4")
    assert r.exit_code == 2


def test_fit_export_and_apply(tmp_path):
    r, d = run("fit", *DRAG, "--model", "linear", "-o", tmp_path / "m.json", "--json")
    assert r.exit_code == 0, r.output
    assert d["target"] == "accel" and len(d["holdout"]["rms_after"]) == 3
    r, e = run("export", tmp_path / "m.json", "--c", tmp_path / "c", "--json")
    assert r.exit_code == 0 and any(f.endswith(".h") for f in e["files"])
    r, a = run("fit", *DRAG, "--apply", tmp_path / "m.json", "--json")
    assert r.exit_code == 0, r.output
    assert a["all"]["rms_after"][0] < a["all"]["rms_before"][0]


def test_gap_json_shape(tmp_path):
    r, d = run("gap", *DRAG, "-o", tmp_path / "g", "--json")
    assert r.exit_code == 0, r.output
    assert set(d) >= {"effects", "gap", "unexplained", "not_identifiable", "vehicle_fitted"}
    assert [e["name"] for e in d["effects"]] == ["linear_drag"]
    assert Path(d["vehicle_fitted"]).exists()


def test_gap_needs_vehicle():
    r, _ = run("gap", str(SAMPLES / "figure8_drag" / "flight.qlog"))
    assert r.exit_code == 2 and "--vehicle" in r.output


def test_view_writes_rrd(tmp_path):
    r, d = run("view", *HOVER, "-o", tmp_path / "v.rrd", "--json")
    assert r.exit_code == 0, r.output
    assert Path(d["path"]).stat().st_size == d["bytes"] > 0
