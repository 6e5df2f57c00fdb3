import errno
import json
import os
import platform
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import qlog
from qlog.errors import Issue, OutputError, SchemaError
from qlog.flight import Battery, Flight, FlightMeta, Imu, Motors, Odometry, Reference, Source, Thrust
from qlog.io import store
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
                      sources=(Source("a.bin", "ab" * 32, "sdlog", "qlog.io.sdlog.reader", "0.1.0"),),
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
    with pytest.raises(OutputError, match="is not a saved qlog flight .*refusing to overwrite"):
        save_flight(full_flight(), tmp_path / "x.qlog")
    assert os.listdir(tmp_path / "x.qlog") == ["precious.txt"]
    assert (tmp_path / "x.qlog" / "precious.txt").read_text() == "keep me"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.qlog"]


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


# --- overwriting, refusing, cleaning up (issue 12) ---

def _dead_pid() -> int:
    """The PID of a process that has exited and been reaped."""
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def _temp(dest, pid, host=None, age_s=0.0, kind="tmp"):
    host = host or store._HOST
    p = dest.parent / f".{dest.name}.{pid}@{host}.{int(time.time() - age_s)}-abcdef.{kind}"
    p.mkdir()
    (p / "imu.parquet").write_bytes(b"partial")
    return p


def _no_exchange(src, dst, flags):
    raise OSError(errno.EINVAL, "Invalid argument", str(src))


def test_refuses_a_regular_file(tmp_path):
    (tmp_path / "x.qlog").write_text("a user's file")
    with pytest.raises(OutputError, match="is a file, not a saved qlog flight; refusing") as e:
        save_flight(full_flight(), tmp_path / "x.qlog")
    assert e.value.exit_code == 2
    assert (tmp_path / "x.qlog").read_text() == "a user's file"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.qlog"]


def test_empty_folder_is_replaced(tmp_path):
    (tmp_path / "x.qlog").mkdir()
    save_flight(full_flight(), tmp_path / "x.qlog")
    assert_flights_equal(full_flight(), load_flight(tmp_path / "x.qlog"))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.qlog"]


@pytest.mark.parametrize("where", ["parent_is_file", "name_too_long", "permission"])
def test_os_errors_are_output_errors_and_leave_nothing(tmp_path, monkeypatch, where):
    (tmp_path / "file.txt").write_text("x")
    dest = {"parent_is_file": tmp_path / "file.txt" / "x.qlog", "permission": tmp_path / "a" / "b" / "x.qlog",
            "name_too_long": tmp_path / ("n" * 300 + ".qlog")}[where]
    if where == "permission":  # root ignores folder modes: refuse the temporary folder instead
        real_mkdir = os.mkdir

        def mkdir(p, *a, **k):
            if Path(p).name.startswith(".x.qlog."):
                raise PermissionError(errno.EACCES, "Permission denied", str(p))
            return real_mkdir(p, *a, **k)

        monkeypatch.setattr(os, "mkdir", mkdir)
    with pytest.raises(OutputError, match=r"cannot write .*: (Not a directory|File exists|File name too long|"
                                          r"Permission denied)") as e:
        save_flight(full_flight(), dest)
    assert e.value.exit_code == 2 and "\n" not in str(e.value)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file.txt"]


@pytest.mark.skipif(os.name != "posix", reason="elsewhere a temporary's owner is judged by its age only")
def test_stale_temporaries_removed_live_ones_kept(tmp_path):
    dest = tmp_path / "x.qlog"
    save_flight(full_flight(), dest)
    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        dead = _temp(dest, _dead_pid())
        old_live = _temp(dest, sleeper.pid, age_s=store.STALE_AFTER_S + 60)
        foreign_old = _temp(dest, 1, host="000000", age_s=store.STALE_AFTER_S + 60)
        keep = [_temp(dest, sleeper.pid), _temp(dest, os.getpid()), _temp(dest, 1, host="000000"),
                _temp(tmp_path / "y.qlog", _dead_pid())]
        (tmp_path / ".x.qlog.abcdefgh.tmp").mkdir()  # not this scheme's name: not ours to judge
        keep.append(tmp_path / ".x.qlog.abcdefgh.tmp")
        load_flight(dest)  # loading never deletes
        assert dead.exists() and old_live.exists()
        save_flight(full_flight().with_meta(name="g"), dest)
    finally:
        sleeper.kill()
        sleeper.wait()
    assert not dead.exists() and not old_live.exists() and not foreign_old.exists()
    assert all(p.exists() for p in keep)
    assert load_flight(dest).meta.name == "g"


def test_in_place_fallback(tmp_path, monkeypatch):
    """Where folders cannot be swapped, streams move into the flight folder and the manifest is replaced."""
    dest = tmp_path / "x.qlog"
    f, g = full_flight(), full_flight(n=70).with_streams(imu_2=None).with_meta(name="g")
    save_flight(f, dest)
    monkeypatch.setattr(store, "_renameat2", _no_exchange)
    save_flight(g, dest)
    assert_flights_equal(g, load_flight(dest))
    names = sorted(os.listdir(dest))
    assert len(names) == len(g.streams) + 1 and all(n.count(".") == 3 for n in names if n != "manifest.json")
    save_flight(f, dest)  # the files of the previous in-place save go too
    assert_flights_equal(f, load_flight(dest))
    assert len(os.listdir(dest)) == len(f.streams) + 1
    monkeypatch.undo()
    save_flight(g, dest)
    assert_flights_equal(g, load_flight(dest))
    assert sorted(os.listdir(dest)) == sorted([f"{k}.parquet" for k in g.streams] + ["manifest.json"])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.qlog"]


@pytest.mark.skipif(sys.platform != "linux", reason="renameat2 is Linux's")
@pytest.mark.parametrize("use_libc", [True, False])
def test_renameat2_exchanges_folders(tmp_path, use_libc):
    """Both ways in: glibc's renameat2 and the raw system call (for C libraries without the wrapper)."""
    if not use_libc and platform.machine().lower() not in store._SYS_RENAMEAT2:
        pytest.skip(f"no renameat2 system call number known for {platform.machine()}")
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    (tmp_path / "a" / "A").touch()
    call = store._renameat2_call(use_libc)
    assert call(os.fsencode(tmp_path / "a"), os.fsencode(tmp_path / "b"), store._RENAME_EXCHANGE) == 0
    assert os.listdir(tmp_path / "b") == ["A"] and os.listdir(tmp_path / "a") == []


def test_symlink_is_written_through(tmp_path):
    (tmp_path / "real").mkdir()
    (tmp_path / "link.qlog").symlink_to(tmp_path / "real" / "x.qlog")
    save_flight(full_flight(), tmp_path / "link.qlog")
    save_flight(full_flight().with_meta(name="g"), tmp_path / "link.qlog")
    assert (tmp_path / "link.qlog").is_symlink() and load_flight(tmp_path / "link.qlog").meta.name == "g"
    assert sorted(os.listdir(tmp_path / "real")) == ["x.qlog"]


def test_folder_replaced_during_save_is_swapped_back(tmp_path, monkeypatch):
    """Checked as a flight, then replaced by a user's folder before the swap: the folder is kept."""
    dest = tmp_path / "x.qlog"
    dest.mkdir()
    (dest / "precious.txt").write_text("keep me")
    monkeypatch.setattr(store, "_check_target", lambda target, shown: True)
    with pytest.raises(OutputError, match="replaced by something that is not a saved qlog flight"):
        save_flight(full_flight(), dest)
    assert os.listdir(dest) == ["precious.txt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.qlog"]


def test_folder_left_by_a_killed_in_place_save_is_replaced(tmp_path):
    dest = tmp_path / "x.qlog"
    dest.mkdir()
    (dest / f"imu.{_dead_pid()}@{store._HOST}.{int(time.time())}-abcdef.parquet").write_bytes(b"partial")
    save_flight(full_flight(), dest)
    assert_flights_equal(full_flight(), load_flight(dest))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.qlog"]


def test_manifest_naming_a_file_outside_is_schema_error(tmp_path):
    d = tmp_path / "x.qlog"
    save_flight(full_flight(), d)
    m = json.loads((d / "manifest.json").read_text())
    m["streams"]["imu"]["file"] = "../x.qlog/imu.parquet"
    (d / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(SchemaError, match="not a plain file name"):
        load_flight(d)


def test_folder_that_cannot_be_swapped_back_is_kept(tmp_path, monkeypatch):
    """The swap back fails too: the user's folder must not be deleted as a temporary."""
    dest = tmp_path / "x.qlog"
    dest.mkdir()
    (dest / "precious.txt").write_text("keep me")
    monkeypatch.setattr(store, "_check_target", lambda target, shown: True)
    real = store._renameat2
    calls = []

    def once(src, dst, flags):
        calls.append(src)
        if len(calls) > 1:
            raise OSError(errno.EIO, "Input/output error", str(src))
        real(src, dst, flags)

    monkeypatch.setattr(store, "_renameat2", once)
    with pytest.raises(OutputError, match="that folder is now at .*x.qlog.kept-"):
        save_flight(full_flight(), dest)
    kept = [p for p in tmp_path.iterdir() if ".kept-" in p.name]
    assert len(kept) == 1 and os.listdir(kept[0]) == ["precious.txt"]
    monkeypatch.undo()
    save_flight(full_flight(), dest)  # the clean-up of a later save leaves it alone too
    assert os.listdir(kept[0]) == ["precious.txt"]
