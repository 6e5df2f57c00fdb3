import json
import os
import shutil

import numpy as np
import pytest

import qlog
from qlog.errors import Issue, SchemaError
from qlog.flight import Battery, Flight, FlightMeta, Imu, Motors, Odometry, Reference, Source, Thrust
from qlog.io.store import load_flight, save_flight
from qlog.rotations import normalize


def full_flight(n=50, rotors=4):
    rng = np.random.default_rng(3)
    t = np.cumsum(rng.uniform(0.001, 0.002, n))
    v3 = lambda: rng.normal(size=(n, 3))
    streams = {
        "imu": Imu(t, gyro_b_rad_s=v3(), accel_b_m_s2=v3(), attrs={"role": "raw"}),
        "imu_2": Imu(t[::2], gyro_b_rad_s=v3()[::2]),
        "motors": Motors(t, rpm=rng.uniform(0, 9000, (n, rotors)), command_norm=rng.uniform(0, 1, (n, rotors)),
                         attrs={"rpm_source": "measured"}),
        "odometry": Odometry(t, pos_w_m=v3(), vel_w_m_s=v3(), q_wb=normalize(rng.normal(size=(n, 4))),
                             rate_b_rad_s=v3(), attrs={"vel_derived": True}),
        "thrust": Thrust(t, thrust_n=rng.uniform(0, 20, n), thrust_norm=rng.uniform(0, 1, n)),
        "battery": Battery(t, voltage_v=rng.uniform(14, 16, n)),
        "reference": Reference(t, pos_w_m=v3(), vel_w_m_s=v3(), accel_w_m_s2=v3(), yaw_rad=rng.normal(size=n)),
    }
    meta = FlightMeta(t0_ns=1_234_567_890_123, clock="unix", name="f",
                      sources=(Source("a.bin", "ab" * 32, "sdlog", "qlog.io.sdlog", "0.1.0"),),
                      report={"status": "complete", "streams": {}}, issues=(Issue("gap", "a gap", "imu"),),
                      params={"IMU_GYRO_DNF_EN": 1, "name": "x"}, segments=((0.0, 1.0),))
    return Flight(meta, streams)


def assert_flights_equal(a, b):
    assert a.meta == b.meta
    assert set(a.streams) == set(b.streams)
    for k, s in a.streams.items():
        o = b.streams[k]
        assert type(s) is type(o) and dict(s.attrs) == dict(o.attrs)
        np.testing.assert_array_equal(s.t_s, o.t_s)
        for f in s.field_names():
            x, y = getattr(s, f), getattr(o, f)
            assert (x is None) == (y is None), f
            if x is not None:
                np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize("rotors", [4, 6, 8])
def test_round_trip_every_stream(tmp_path, rotors):
    f = full_flight(rotors=rotors)
    save_flight(f, tmp_path / "x.qlog")
    assert_flights_equal(f, load_flight(tmp_path / "x.qlog"))
    assert_flights_equal(f, qlog.load(tmp_path / "x.qlog"))


def test_manifest_contents(tmp_path):
    save_flight(full_flight(), tmp_path / "x.qlog")
    m = json.loads((tmp_path / "x.qlog" / "manifest.json").read_text())
    assert m["schema"] == "qlog.flight" and m["streams"]["motors"]["width"] == 4
    assert m["sources"][0]["sha256"] == "ab" * 32
    import pyarrow.parquet as pq
    cols = pq.read_table(tmp_path / "x.qlog" / "odometry.parquet").column_names
    assert cols[:4] == ["t", "pos_x", "pos_y", "pos_z"] and "qw" in cols


def test_overwrite_is_atomic_and_leaves_no_temp(tmp_path):
    f = full_flight()
    save_flight(f, tmp_path / "x.qlog")
    g = f.with_streams(imu_2=None)
    save_flight(g, tmp_path / "x.qlog")
    assert_flights_equal(g, load_flight(tmp_path / "x.qlog"))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.qlog"]


def test_interrupted_save_does_not_load(tmp_path, monkeypatch):
    f = full_flight()
    from qlog.io import store

    def boom(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(store.json, "dump", boom)
    with pytest.raises(KeyboardInterrupt):
        save_flight(f, tmp_path / "x.qlog")
    assert not (tmp_path / "x.qlog").exists()
    assert list(tmp_path.iterdir()) == []


def test_refuses_to_overwrite_non_flight(tmp_path):
    (tmp_path / "x.qlog").mkdir()
    (tmp_path / "x.qlog" / "precious.txt").write_text("keep me")
    with pytest.raises(qlog.QlogError, match="refusing to overwrite"):
        save_flight(full_flight(), tmp_path / "x.qlog")
    assert (tmp_path / "x.qlog" / "precious.txt").read_text() == "keep me"


def test_damaged_flight_is_schema_error(tmp_path):
    save_flight(full_flight(), tmp_path / "x.qlog")
    d = tmp_path / "x.qlog"
    shutil.copytree(d, tmp_path / "y.qlog")
    with open(d / "imu.parquet", "r+b") as fh:
        fh.seek(100)
        fh.write(b"\x00\xff")
    with pytest.raises(SchemaError, match="SHA-256"):
        load_flight(d)
    os.remove(tmp_path / "y.qlog" / "motors.parquet")
    with pytest.raises(SchemaError, match="missing"):
        load_flight(tmp_path / "y.qlog")
    os.remove(tmp_path / "y.qlog" / "manifest.json")
    with pytest.raises(SchemaError, match="no manifest.json"):
        load_flight(tmp_path / "y.qlog")


def test_foreign_columns_rejected(tmp_path):
    import pyarrow as pa
    import pyarrow.parquet as pq

    from qlog.io.store import _sha256

    save_flight(full_flight(), tmp_path / "x.qlog")
    d = tmp_path / "x.qlog"
    t = pq.read_table(d / "battery.parquet").append_column("warp", pa.array(np.zeros(50)))
    pq.write_table(t, d / "battery.parquet")
    m = json.loads((d / "manifest.json").read_text())
    m["streams"]["battery"]["sha256"] = _sha256(d / "battery.parquet")
    (d / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(SchemaError, match="'warp' is not in the battery schema"):
        load_flight(d)


def test_nan_parameter_saves_as_null(tmp_path):
    f = full_flight().with_meta(params={"IMU_GYRO_CUTOFF": float("nan"), "MC_ROLL_P": 6.5})
    save_flight(f, tmp_path / "x.qlog")
    assert load_flight(tmp_path / "x.qlog").meta.params == {"IMU_GYRO_CUTOFF": None, "MC_ROLL_P": 6.5}
