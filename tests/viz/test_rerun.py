"""Rerun output: write .rrd files, read them back with Rerun's own reader (rerun.chunk) and check them."""

from __future__ import annotations

import socket
from pathlib import Path

import numpy as np
import pytest
from rerun.chunk import RrdReader

import qlog
from qlog.errors import FormatError, OutputError
from qlog.rotations import to_euler_zyx, to_xyzw
from qlog.viz import rerun_log
from qlog.viz.rerun_log import (
    log_flight,
    log_gap,
    log_model_prediction,
    log_notch_responses,
    log_spectrogram,
    log_spectrogram_result,
    new_recording,
    recording_id_for,
    view_flight,
    write_recording,
)
from qlog.viz.rerun_recording import MAX_ROWS_PER_CHUNK, decimate_index

SAMPLE_LOGS = Path(__file__).resolve().parents[2] / "sample_logs"
SCENE = ("world", "world/path", "world/reference", "world/reference/setpoint", "world/vehicle",
         "world/vehicle/arms", "world/vehicle/heading", "world/vehicle/rotors", "world/vehicle/thrust")
SERIES = ("imu/gyro_b_rad_s", "imu/accel_b_m_s2", "motors/rpm", "motors_true/rpm", "odometry/pos_w_m",
          "odometry/vel_w_m_s", "odometry/rate_b_rad_s", "odometry/euler_deg", "reference/pos_w_m",
          "reference/vel_w_m_s", "reference/accel_w_m_s2", "reference/yaw_rad")


class Rrd:
    """What an .rrd holds, read with rerun.chunk.RrdReader: stores, chunks, rows per entity."""

    def __init__(self, path: Path) -> None:
        reader = RrdReader(path)
        self.recordings, self.blueprints = reader.recordings(), reader.blueprints()
        self.chunks = list(reader.stream())
        self.blueprint_chunks = list(reader.stream(store=self.blueprints[0])) if self.blueprints else []
        self.rows: dict[str, int] = {}
        for c in self.chunks:
            e = c.entity_path.strip("/")
            if not e.startswith("__"):
                self.rows[e] = self.rows.get(e, 0) + (0 if c.is_static else c.num_rows)

    def column(self, entity: str, component: str, static: bool = False) -> tuple[np.ndarray, list]:
        """(time ns (N,), values (N rows as python lists)) of one component, sorted by time."""
        t, v = [], []
        for c in self.chunks:
            if c.entity_path.strip("/") != entity or c.is_static != static:
                continue
            rb = c.to_record_batch()
            if component not in rb.schema.names:
                continue
            v += rb.column(component).to_pylist()
            t += [0] * rb.num_rows if static else rb.column("time").cast("int64").to_pylist()
        order = np.argsort(t, kind="stable")
        return np.asarray(t)[order], [v[i] for i in order]

    def blueprint_values(self, suffix: str) -> list:
        out = []
        for c in self.blueprint_chunks:
            rb = c.to_record_batch()
            for name in rb.schema.names:
                if name.endswith(suffix):
                    out += [x for row in rb.column(name).to_pylist() for x in (row if isinstance(row, list) else [row])]
        return out


@pytest.fixture(scope="module")
def sim():
    from qlog.sim import simulate
    return simulate("figure8", duration_s=5, seed=0)


@pytest.fixture(scope="module")
def written(sim, tmp_path_factory):
    path = tmp_path_factory.mktemp("rrd") / "flight.rrd"
    summary = write_recording(path, log_flight(sim.flight, vehicle=sim.vehicle))
    return path, summary, Rrd(path)


def test_flight_entity_paths_rows_and_stores(sim, written):
    path, summary, rrd = written
    f = sim.flight
    assert set(rrd.rows) == {f"flight/{e}" for e in SCENE + SERIES + ("info",)}
    assert rrd.rows == summary["entities"]
    for stream, fields in (("imu", ("gyro_b_rad_s", "accel_b_m_s2")), ("motors", ("rpm",)),
                           ("odometry", ("pos_w_m", "vel_w_m_s", "euler_deg")), ("reference", ("pos_w_m",))):
        for fld in fields:
            assert rrd.rows[f"flight/{stream}/{fld}"] == len(f.streams[stream])
    n_scene = len(decimate_index(f.odometry.t_s, 50.0))
    assert 240 <= n_scene <= 260 and rrd.rows["flight/world/vehicle"] == n_scene
    assert rrd.rows["flight/world/vehicle/rotors"] == len(decimate_index(f.motors.t_s, 50.0))
    assert rrd.rows["flight/world/path"] == 0 and rrd.rows["flight/world/vehicle/arms"] == 0
    [store] = rrd.recordings
    assert (store.application_id, store.recording_id) == ("qlog", recording_id_for(f))
    assert [b.application_id for b in rrd.blueprints] == ["qlog"]
    assert summary["bytes"] == path.stat().st_size > 100_000
    assert not list(path.parent.glob(".*.tmp"))


def test_time_ranges_follow_the_flight(sim, written):
    _, _, rrd = written
    f = sim.flight
    t, _ = rrd.column("flight/imu/gyro_b_rad_s", "Scalars:scalars")
    assert t.size == len(f.imu)
    np.testing.assert_allclose(t * 1e-9, f.imu.t_s, atol=2e-9)
    t, _ = rrd.column("flight/world/vehicle", "Transform3D:translation")
    assert f.odometry.t_s[0] - 1e-9 <= t[0] * 1e-9 and t[-1] * 1e-9 <= f.odometry.t_s[-1] + 1e-9
    assert np.all(np.diff(t) > 0)
    t, _ = rrd.column("flight/reference/pos_w_m", "Scalars:scalars")
    np.testing.assert_allclose([t[0] * 1e-9, t[-1] * 1e-9], f.reference.t_s[[0, -1]], atol=2e-9)


def test_values_match_the_flight(sim, written):
    _, _, rrd = written
    f = sim.flight
    _, gyro = rrd.column("flight/imu/gyro_b_rad_s", "Scalars:scalars")
    for i in (0, 1234, len(f.imu) - 1):
        np.testing.assert_array_equal(gyro[i], f.imu.gyro_b_rad_s[i])
    _, rpm = rrd.column("flight/motors/rpm", "Scalars:scalars")
    np.testing.assert_array_equal(rpm[4321], f.motors.rpm[4321])
    _, euler = rrd.column("flight/odometry/euler_deg", "Scalars:scalars")
    np.testing.assert_allclose(euler[100][:2], np.degrees(to_euler_zyx(f.odometry.q_wb[100]))[:2], atol=1e-9)
    idx = decimate_index(f.odometry.t_s, 50.0)
    _, pos = rrd.column("flight/world/vehicle", "Transform3D:translation")
    _, quat = rrd.column("flight/world/vehicle", "Transform3D:quaternion")
    np.testing.assert_allclose(pos[17][0], f.odometry.pos_w_m[idx[17]], atol=1e-6)
    np.testing.assert_allclose(quat[17][0], to_xyzw(f.odometry.q_wb[idx[17]]), atol=1e-6)
    _, strips = rrd.column("flight/world/path", "LineStrips3D:strips", static=True)
    np.testing.assert_allclose(np.asarray(strips[0][0]), f.odometry.pos_w_m, atol=1e-6)
    _, colours = rrd.column("flight/world/vehicle/rotors", "Ellipsoids3D:colors")
    assert len(colours[0]) == 4 and len({tuple(c) for c in colours}) > 10
    _, thrust = rrd.column("flight/world/vehicle/thrust", "Arrows3D:vectors")
    z = np.array([v[0][2] for v in thrust])
    assert np.all(z > 0) and 0.2 < np.median(z) < 1.0


def test_blueprint_lays_out_3d_beside_tabs(written):
    _, _, rrd = written
    views = rrd.blueprint_values("ViewBlueprint:class_identifier")
    origins = rrd.blueprint_values("ViewBlueprint:space_origin")
    names = rrd.blueprint_values("ContainerBlueprint:display_name")
    assert views.count("3D") == 1 and "flight/world" in origins
    assert {"IMU", "Rotors", "Motion"} <= set(names)
    assert "TextDocument" in views and views.count("TimeSeries") >= 6
    assert ["flight/imu/gyro_b_rad_s"] in [q if isinstance(q, list) else [q] for q in
                                           _contents(rrd)]


def _contents(rrd: Rrd) -> list:
    out = []
    for c in rrd.blueprint_chunks:
        rb = c.to_record_batch()
        if "ViewContents:query" in rb.schema.names:
            out += rb.column("ViewContents:query").to_pylist()
    return out


def test_pipeline_parts_round_trip(tmp_path):
    rng = np.random.default_rng(1)
    rec = new_recording(recording_id="parts")
    f_hz, t_s = np.linspace(0, 1000, 101), np.arange(40) * 0.25
    lines = {1: np.stack([np.full(40, 110.0), np.full(40, 220.0)], 1), 2: np.full((40, 2), 900.0)}
    aliased = {1: np.zeros((40, 2), bool), 2: np.c_[np.zeros(40, bool), np.r_[np.zeros(20, bool), np.ones(20, bool)]]}
    log_spectrogram(rec, f_hz, t_s, rng.normal(-40, 5, (40, 101)), lines, aliased, axis="gyro x")
    log_notch_responses(rec, f_hz[1:], {"px4 110 Hz": -np.linspace(0, 30, 100)}, {"px4 110 Hz": np.zeros(100)})
    t = np.arange(300) * 0.01
    meas, pred, std = rng.normal(size=(300, 3)), rng.normal(size=(300, 3)), np.full((300, 3), 0.5)
    log_model_prediction(rec, t, meas, pred, std, name="ssgpr")
    effects = [{"name": "linear_drag", "d": [0.4, 0.4, 0.1], "t_s": 1.5}, {"name": "ground_effect", "score": 0.25}]
    log_gap(rec, t, meas, 0.5 * meas, effects)
    summary = write_recording(tmp_path / "parts.rrd", rec)
    rrd = Rrd(tmp_path / "parts.rrd")
    assert summary["parts"] == {"spectrogram": ["spectrogram/gyro_x"], "notch": ["notch"], "model": ["model/ssgpr"],
                                "gap": ["gap"]}
    _, fmt = rrd.column("spectrogram/gyro_x/image", "Image:format", static=True)
    width, height = fmt[0][0]["width"], fmt[0][0]["height"]
    assert height == 101 and width >= 1.5 * 101 and width % 40 == 0
    _, strips = rrd.column("spectrogram/gyro_x/lines", "LineStrips2D:strips", static=True)
    _, folded = rrd.column("spectrogram/gyro_x/lines_aliased", "LineStrips2D:strips", static=True)
    assert len(strips[0]) == 4 and len(folded[0]) == 1
    y_110 = np.asarray(strips[0][0])[:, 1]
    np.testing.assert_allclose(y_110, (100 - 110 / 10) + 0.5)
    assert rrd.rows["spectrogram/gyro_x/cursor"] == 40 and rrd.rows["spectrogram/gyro_x/harmonics/motor_2"] == 40
    _, mag = rrd.column("notch/px4_110_Hz/magnitude_db", "BarChart:values", static=True)
    assert mag
    _, model_x = rrd.column("model/ssgpr/x", "Scalars:scalars")
    assert len(model_x) == 300
    np.testing.assert_allclose(model_x[7], [meas[7, 0], pred[7, 0], pred[7, 0] + 1.0, pred[7, 0] - 1.0])
    _, gap_z = rrd.column("gap/z", "Scalars:scalars")
    np.testing.assert_allclose(gap_z[9], [meas[9, 2], 0.5 * meas[9, 2]])
    t_log, text = rrd.column("gap/log", "TextLog:text")
    assert len(text) == 2 and text[1][0].startswith("linear_drag") and t_log[1] == 1_500_000_000
    _, doc = rrd.column("gap/effects", "TextDocument:text", static=True)
    assert all(w in doc[0][0] for w in ("linear_drag", "ground_effect", "RMS before"))
    names = rrd.blueprint_values("display_name")
    assert {"Spectrogram", "Filters", "Models", "Gap"} <= set(names)
    assert "3D" not in rrd.blueprint_values("ViewBlueprint:class_identifier")


def test_spectrogram_result_of_a_flight(sim, tmp_path):
    from qlog.vibration.spectrogram import compute_spectrogram
    result = compute_spectrogram(sim.flight, axes=("gyro_x", "accel_z"))
    rec = log_spectrogram_result(new_recording(sim.flight), result)
    write_recording(tmp_path / "s.rrd", rec)
    rrd = Rrd(tmp_path / "s.rrd")
    n_t, n_motors = result.spectrogram.t_s.size, result.lines.n_motors
    for axis in ("gyro_x", "accel_z"):
        assert rrd.rows[f"spectrogram/{axis}/cursor"] == n_t
        assert sum(e.startswith(f"spectrogram/{axis}/harmonics/") for e in rrd.rows) == n_motors
        _, fmt = rrd.column(f"spectrogram/{axis}/image", "Image:format", static=True)
        assert fmt[0][0]["height"] == result.spectrogram.f_hz.size
    _, h = rrd.column("spectrogram/gyro_x/harmonics/motor_1", "Scalars:scalars")
    np.testing.assert_allclose(h[3], result.lines.f_hz[3, 0, :])


def test_append_adds_a_part_and_replaces_it_on_rewrite(sim, tmp_path):
    path = tmp_path / "view.rrd"
    write_recording(path, log_flight(sim.flight, vehicle=sim.vehicle))
    for _ in range(2):
        rec = new_recording(sim.flight)
        log_spectrogram(rec, np.linspace(0, 1000, 51), np.arange(8.0), np.zeros((8, 51)), axis="gyro_z")
        summary = write_recording(path, rec, append=True)
    rrd = Rrd(path)
    assert rrd.rows["flight/imu/gyro_b_rad_s"] == len(sim.flight.imu)
    assert rrd.rows["spectrogram/gyro_z/cursor"] == 8
    assert summary["parts"] == {"flight": ["flight"], "spectrogram": ["spectrogram/gyro_z"]}
    assert {"3D", "2D"} <= set(rrd.blueprint_values("ViewBlueprint:class_identifier"))


def test_append_refuses_other_files(sim, tmp_path):
    junk = tmp_path / "junk.rrd"
    junk.write_bytes(b"not a recording")
    rec = log_flight(sim.flight.window(0.0, 0.5))
    with pytest.raises(FormatError, match="junk.rrd.*not a readable Rerun recording"):
        write_recording(junk, rec, append=True)
    other = tmp_path / "other.rrd"
    write_recording(other, log_flight(sim.flight.window(0.0, 0.5), new_recording(recording_id="another")))
    with pytest.raises(FormatError, match="another flight"):
        write_recording(other, log_flight(sim.flight.window(0.0, 0.5)), append=True)
    assert junk.read_bytes() == b"not a recording"


def test_failed_write_keeps_the_old_file(sim, tmp_path, monkeypatch):
    path = tmp_path / "keep.rrd"
    path.write_bytes(b"old")

    def fail(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(rerun_log.os, "replace", fail)
    with pytest.raises(OutputError, match="cannot write .*keep.rrd: disk full"):
        write_recording(path, log_flight(sim.flight.window(0.0, 1.0)))
    assert path.read_bytes() == b"old" and list(tmp_path.iterdir()) == [path]


def test_long_series_are_sent_in_blocks(tmp_path):
    rec = new_recording(recording_id="blocks")
    n = MAX_ROWS_PER_CHUNK + 10
    rec.send_scalars("s", np.arange(n) * 1e-3, np.arange(n, dtype=float), ["s"])
    write_recording(tmp_path / "b.rrd", rec)
    rrd = Rrd(tmp_path / "b.rrd")
    assert rrd.rows["s"] == n
    assert sum(1 for c in rrd.chunks if c.entity_path == "/s" and not c.is_static) >= 2


def test_arguments(sim, tmp_path, monkeypatch):
    rec = log_flight(sim.flight.window(0.0, 1.0))
    with pytest.raises(ValueError, match="path"):
        write_recording(None, rec)
    with pytest.raises(ValueError, match="notch"):
        log_flight(sim.flight, notch={"gyro_b_rad_s": np.zeros((3, 3))})
    with pytest.raises(ValueError, match="psd_db"):
        log_spectrogram(rec, np.arange(5.0), np.arange(3.0), np.zeros((5, 3)))
    served = {}
    monkeypatch.setattr(rerun_log.rr, "serve_web_viewer", lambda **kw: served.update(kw))
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    summary = write_recording(tmp_path / "w.rrd", rec, web=True, grpc_port=port, web_port=0, open_browser=False)
    rec.stream.disconnect()
    assert served == {"web_port": 0, "open_browser": False, "connect_to": summary["web_url"]}
    assert str(port) in summary["web_url"] and Rrd(tmp_path / "w.rrd").rows["flight/imu/gyro_b_rad_s"] == 2000


def test_notch_filtered_and_residual_series(sim, tmp_path):
    f = sim.flight.window(0.0, 1.0)
    filt = {"gyro_b_rad_s": 0.5 * f.imu.gyro_b_rad_s}
    residual = (f.odometry.t_s, np.ones((len(f.odometry), 3)))
    summary = write_recording(tmp_path / "n.rrd", log_flight(f, notch=filt, residual=residual))
    rrd = Rrd(tmp_path / "n.rrd")
    assert rrd.rows["flight/imu_notch/gyro_b_rad_s"] == len(f.imu) and "flight/imu_notch/accel_b_m_s2" not in rrd.rows
    _, g = rrd.column("flight/imu_notch/gyro_b_rad_s", "Scalars:scalars")
    np.testing.assert_array_equal(g[5], 0.5 * f.imu.gyro_b_rad_s[5])
    assert rrd.rows["flight/residual/accel_m_s2"] == len(f.odometry) == summary["entities"]["flight/residual/accel_m_s2"]
    assert ["flight/imu/gyro_b_rad_s", "flight/imu_notch/gyro_b_rad_s"] in _contents(rrd)


def _sample_logs(tmp_path_factory, sim) -> list[tuple[Path, Path]]:
    logs = sorted((p, p.parent / "vehicle.toml") for p in SAMPLE_LOGS.glob("*/flight.bin")
                  if (p.parent / "vehicle.toml").exists())
    if logs:
        return logs
    d = tmp_path_factory.mktemp("sample")
    sim.save(d, "sdlog")
    return [(d / "flight.bin", d / "vehicle.toml")]


def test_view_flight_on_each_sample_log(sim, tmp_path_factory):
    for log, vehicle in _sample_logs(tmp_path_factory, sim):
        flight = qlog.load(log, vehicle=vehicle)
        out = tmp_path_factory.mktemp("view") / "flight.rrd"
        summary = view_flight(flight, out, vehicle=vehicle)
        rrd = Rrd(out)
        assert summary["path"] == str(out) and summary["bytes"] == out.stat().st_size, log
        assert rrd.rows["flight/imu/gyro_b_rad_s"] == len(flight.imu), log
        if flight.has("motors"):
            assert rrd.rows["flight/motors/rpm"] == len(flight.motors), log
            assert rrd.rows["flight/world/vehicle/rotors"] > 0, log
        assert rrd.blueprints and "3D" in rrd.blueprint_values("ViewBlueprint:class_identifier"), log
