"""qlog.export.notch: PX4 / ArduPilot / Betaflight / JSON notch exports in each firmware's terms.

Ranges below are typed in from the firmware documentation (PX4 imu_gyro_parameters.yaml, ArduPilot
HarmonicNotchFilter.cpp @Range, Betaflight 4.5 CLI reference), not taken from the module.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import pytest

from qlog.errors import OutputError
from qlog.export import exporter
from qlog.export.notch import NotchSettings, export_notch, notch_document

ROOT = Path(__file__).resolve().parents[2]

PX4_DOC = {  # name: (MAV_PARAM_TYPE, min, max)
    "IMU_GYRO_DNF_EN": (6, 0, 3), "IMU_GYRO_DNF_BW": (9, 5, 30), "IMU_GYRO_DNF_HMC": (6, 1, 7),
    "IMU_GYRO_DNF_MIN": (9, 0, math.inf), "IMU_GYRO_NF0_FRQ": (9, 0, 1000), "IMU_GYRO_NF0_BW": (9, 0, 100),
    "IMU_GYRO_NF1_FRQ": (9, 0, 1000), "IMU_GYRO_NF1_BW": (9, 0, 100),
}
AP_DOC = {"ENABLE": (0, 1), "MODE": (0, 5), "FREQ": (10, 495), "BW": (5, 250), "ATT": (5, 50),
          "HMNCS": (0, 65535), "REF": (0, 1), "OPTS": (0, 127), "FM_RAT": (0.1, 1.0)}
BF_DOC = {"rpm_filter_harmonics": (0, 3), "rpm_filter_q": (250, 3000), "rpm_filter_min_hz": (30, 200),
          "rpm_filter_fade_range_hz": (0, 1000), "rpm_filter_lpf_hz": (100, 500), "motor_poles": (4, 255),
          "gyro_notch1_hz": (0, 1000), "gyro_notch1_cutoff": (0, 1000),
          "gyro_notch2_hz": (0, 1000), "gyro_notch2_cutoff": (0, 1000)}


def _settings(**kw) -> NotchSettings:
    base = {"fs_hz": 2000.0, "q": 5.0, "harmonics": 6, "n_motors": 4, "rotor_hz_median": 112.0, "min_hz": 60.0,
            "rpm_smoothing_tau_s": 0.002, "source": "test"}
    base.update(kw)
    return NotchSettings(**base)


def _read_qgc(path: Path) -> dict[str, tuple[float, int]]:
    out = {}
    for line in path.read_text().splitlines():
        if line.startswith("#") or not line.strip():
            continue
        sysid, compid, name, value, mtype = line.split("\t")
        assert (sysid, compid) == ("1", "1")
        out[name] = (float(value), int(mtype))
    return out


def _read_ap(path: Path) -> dict[str, float]:
    out = {}
    for line in path.read_text().splitlines():
        if line.startswith("#"):
            continue
        name, value = line.split(",")
        out[name] = float(value)
    return out


def _read_bf(path: Path) -> tuple[dict[str, str], list[str]]:
    lines = [ln for ln in path.read_text().splitlines() if ln and not ln.startswith("#")]
    out = {}
    for ln in lines[:-1]:
        assert ln.startswith("set ") and " = " in ln, ln
        name, value = ln[4:].split(" = ")
        out[name] = value
    return out, lines


def _ardupilot_q(freq: float, bw: float) -> float:
    # NotchFilter::calculate_A_and_Q, retyped
    octaves = math.log2(freq / (freq - bw / 2.0)) * 2.0
    return math.sqrt(2.0 ** octaves) / (2.0 ** octaves - 1.0)


def test_px4_params_file_is_qgc_loadable_and_in_documented_ranges(tmp_path):
    p = export_notch(_settings(), "px4", tmp_path / "notch.params")
    text = p.read_text()
    assert "# Vehicle-Id Component-Id Name Value Type" in text
    params = _read_qgc(p)
    assert set(params) == {"IMU_GYRO_DNF_EN", "IMU_GYRO_DNF_BW", "IMU_GYRO_DNF_HMC", "IMU_GYRO_DNF_MIN"}
    for name, (value, mtype) in params.items():
        doc_type, lo, hi = PX4_DOC[name]
        assert mtype == doc_type and lo <= value <= hi, name
    assert params["IMU_GYRO_DNF_EN"][0] == 1  # bit 0: ESC RPM
    assert params["IMU_GYRO_DNF_HMC"][0] == 6
    assert params["IMU_GYRO_DNF_BW"][0] == pytest.approx(112.0 / 5.0, abs=0.05)  # BW = f1 / Q
    assert params["IMU_GYRO_DNF_MIN"][0] == 60.0
    assert "h6 30.0" in text  # the Q each harmonic ends up with at a fixed BW


def test_px4_bandwidth_clamped_and_harmonics_capped(tmp_path):
    p = export_notch(_settings(rotor_hz_median=300.0, harmonics=9), "px4", tmp_path / "a.params")
    params = _read_qgc(p)
    assert params["IMU_GYRO_DNF_BW"][0] == 30.0  # 300 / 5 = 60 Hz is above the documented 30 Hz
    assert params["IMU_GYRO_DNF_HMC"][0] == 7
    assert "harmonics 8..9 are not filtered" in p.read_text()


def test_px4_nsh_style_and_static_notches(tmp_path):
    s = _settings(mode="both", static_f0_hz=tuple(110.0 * k for k in range(1, 7)),
                  harmonic_energy_db=(10.0, 30.0, 20.0, 5.0, 1.0, 0.0))
    lines = [ln for ln in export_notch(s, "px4", tmp_path / "p.txt", style="nsh").read_text().splitlines()
             if not ln.startswith("#")]
    vals = {ln.split()[2]: float(ln.split()[3]) for ln in lines}
    assert all(ln.startswith("param set ") for ln in lines)
    assert vals["IMU_GYRO_NF0_FRQ"] == 220.0 and vals["IMU_GYRO_NF1_FRQ"] == 330.0  # the two strongest
    assert vals["IMU_GYRO_NF0_BW"] == 44.0 and vals["IMU_GYRO_NF1_BW"] == 66.0  # f0 / Q
    for name, v in vals.items():
        assert PX4_DOC[name][1] <= v <= PX4_DOC[name][2]


def test_ardupilot_param_file(tmp_path):
    p = export_notch(_settings(), "ardupilot", tmp_path / "notch.param")
    params = _read_ap(p)
    assert params["INS_HNTCH_ENABLE"] == 1 and params["INS_HNTCH_MODE"] == 3 and params["INS_HNTCH_REF"] == 1
    assert params["INS_HNTCH_HMNCS"] == 63  # harmonics 1..6
    assert int(params["INS_HNTCH_OPTS"]) & 2  # Multi-Source: one notch set per motor
    assert params["INS_HNTCH_FREQ"] == 60.0
    assert _ardupilot_q(params["INS_HNTCH_FREQ"], params["INS_HNTCH_BW"]) == pytest.approx(5.0, abs=0.01)
    for name, v in params.items():
        lo, hi = AP_DOC[name.removeprefix("INS_HNTCH_")]
        assert lo <= v <= hi, name


def test_ardupilot_static_and_triple(tmp_path):
    s = _settings(mode="both", static_f0_hz=(100.0, 200.0, 300.0), harmonics=3, composite_notches=3)
    params = _read_ap(export_notch(s, "ardupilot", tmp_path / "n.param"))
    assert params["INS_HNTC2_MODE"] == 0 and params["INS_HNTC2_REF"] == 0 and params["INS_HNTC2_FREQ"] == 100.0
    assert params["INS_HNTCH_HMNCS"] == 7
    assert int(params["INS_HNTCH_OPTS"]) & 16  # triple notch
    # ArduPilot divides BW by the composite count before deriving Q
    assert _ardupilot_q(100.0, params["INS_HNTC2_BW"] / 3) == pytest.approx(5.0, abs=0.01)


def test_betaflight_cli(tmp_path):
    s = _settings(harmonic_weights=(1.0, 0.0, 0.8, 1.0, 1.0, 1.0), rpm_smoothing_tau_s=0.001)
    values, lines = _read_bf(export_notch(s, "betaflight", tmp_path / "bf.txt"))
    assert lines[-1] == "save"
    assert values["rpm_filter_q"] == "500"  # Q 5 in hundredths
    assert values["dshot_bidir"] == "ON" and values["motor_poles"] == "14"
    assert values["rpm_filter_harmonics"] == "3"  # Betaflight's maximum
    assert values["rpm_filter_weights"] == "100,0,80"
    assert values["rpm_filter_min_hz"] == "60"
    assert values["rpm_filter_lpf_hz"] == str(round(1 / (2 * math.pi * 0.001)))  # 159 Hz
    for name, v in values.items():
        if name in BF_DOC:
            assert BF_DOC[name][0] <= int(v) <= BF_DOC[name][1], name
    assert all(0 <= int(w) <= 100 for w in values["rpm_filter_weights"].split(","))


def test_betaflight_clamps_to_allowed_ranges(tmp_path):
    values, _ = _read_bf(export_notch(_settings(q=50.0, min_hz=5.0), "betaflight", tmp_path / "bf.txt"))
    assert values["rpm_filter_q"] == "3000" and values["rpm_filter_min_hz"] == "30"


def _check(schema: dict, value, where: str = "$") -> None:
    """Enough of JSON Schema (type, const, enum, required, properties, items, bounds) for this file."""
    types = {"object": dict, "array": list, "string": str, "boolean": bool, "null": type(None),
             "integer": int, "number": (int, float)}
    if "const" in schema:
        assert value == schema["const"], where
    if "enum" in schema:
        assert value in schema["enum"], where
    if "type" in schema:
        allowed = schema["type"] if isinstance(schema["type"], list) else [schema["type"]]
        ok = any(isinstance(value, types[t]) and not (t in ("integer", "number") and isinstance(value, bool))
                 for t in allowed)
        assert ok, f"{where}: {value!r} is not {allowed}"
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        assert value >= schema.get("minimum", -math.inf) and value > schema.get("exclusiveMinimum", -math.inf), where
        assert value <= schema.get("maximum", math.inf), where
    if isinstance(value, dict):
        for key in schema.get("required", []):
            assert key in value, f"{where}: missing {key}"
        for key, sub in schema.get("properties", {}).items():
            if key in value:
                _check(sub, value[key], f"{where}.{key}")
        if isinstance(schema.get("additionalProperties"), dict):
            for key, v in value.items():
                if key not in schema.get("properties", {}):
                    _check(schema["additionalProperties"], v, f"{where}.{key}")
    if isinstance(value, list) and "items" in schema:
        for i, v in enumerate(value):
            _check(schema["items"], v, f"{where}[{i}]")


def test_json_export_matches_schema_and_round_trips(tmp_path):
    s = _settings(mode="both", fs_hz=1000.0, rotor_hz_median=150.0,
                  static_f0_hz=tuple(150.0 * k for k in range(1, 7)))
    doc = json.loads(export_notch(s, "json", tmp_path / "notch.json").read_text())
    schema = json.loads((ROOT / "schemas" / "notch.schema.json").read_text())
    _check(schema, doc)
    assert NotchSettings.from_dict(doc["settings"]) == s
    rows = {r["harmonic"]: r for r in doc["notches"]}
    assert not rows[3]["aliased"] and rows[4]["aliased"] and rows[4]["f_alias_hz"] == pytest.approx(400.0)
    assert rows[4]["px4_q"] is None and rows[4]["width_hz_betaflight_form"] is None
    # the Betaflight form at fixed Q is narrower than f/Q, and more so towards Nyquist
    assert rows[1]["width_hz_betaflight_form"] / rows[1]["width_hz_px4_form"] > \
        rows[3]["width_hz_betaflight_form"] / rows[3]["width_hz_px4_form"]
    assert doc["firmware"]["px4"]["params"] == notch_document(s)["firmware"]["px4"]["params"]


def test_writes_are_atomic(tmp_path, monkeypatch):
    dest = tmp_path / "notch.param"
    dest.write_text("old\n")

    def boom(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(OutputError, match="cannot write .*notch.param: disk full"):
        export_notch(_settings(), "ardupilot", dest)
    assert dest.read_text() == "old\n"
    assert [p.name for p in tmp_path.iterdir()] == ["notch.param"]  # no temporary left behind
    monkeypatch.undo()
    export_notch(_settings(), "ardupilot", dest)
    assert dest.read_text().startswith("# qlog")


def test_registry_entries(tmp_path):
    # one calling convention for every notch exporter: exporter(name).export(settings, out, target=name)
    for name in ("px4", "ardupilot", "betaflight", "notch_json"):
        (path,) = exporter(name).export(_settings(), tmp_path / name, target=name)
        assert path.stat().st_size > 0
    assert json.loads((tmp_path / "notch_json").read_text())["schema"] == "qlog.notch"
    assert "INS_HNTCH_MODE,3" in (tmp_path / "ardupilot").read_text()


def test_bad_settings_and_targets(tmp_path):
    with pytest.raises(ValueError, match="mode"):
        _settings(mode="sometimes")
    with pytest.raises(ValueError, match="static_f0_hz"):
        _settings(mode="static")
    with pytest.raises(ValueError, match="unknown notch settings"):
        NotchSettings.from_dict({"fs_hz": 2000.0, "qq": 5})
    with pytest.raises(ValueError, match="target"):
        export_notch(_settings(), "inav", tmp_path / "x")
    with pytest.raises(ValueError, match="harmonic_weights"):
        _settings(harmonic_weights=(1.0, 1.0))


def test_the_firmware_exporters_are_one_implementation():
    import qlog.export.notch as notch
    from qlog.export import exporter
    assert all(exporter(name) is notch for name in ("px4", "ardupilot", "betaflight", "notch_json"))
