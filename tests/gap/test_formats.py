"""qlog gap through the importers (SD log, saved flight, MCAP), the report's JSON shape,
vehicle.fitted.toml (which the simulator and qlog gap both understand) and the PNGs."""

import json
from functools import cache

import numpy as np

import qlog
from qlog.app.modelling import gap
from qlog.app.render import gap_text
from qlog.gap import run_gap
from qlog.io.ros.writers import write_mcap
from qlog.sim import simulate
from qlog.vehicle import load_vehicle

ROT = {"torque_bias": {"torque": [0.002, -0.002, 0.001]}, "imu_offset": {"position": [0.05, -0.04, 0.06]}}
DRAG = {"linear_drag": {"d": [0.4, 0.4, 0.1]}}


@cache
def sim(key):
    effects = {"rot": ROT, "drag": DRAG}[key]
    return simulate("figure8", effects=effects, duration_s=15.0, imu_rate_hz=1000, seed=7)


def names(rep):
    return sorted(e.name for e in rep.effects)


def test_sd_log_rotational_channel_and_accelerometer(tmp_path):
    sim("rot").save(tmp_path, "sdlog")
    flight = qlog.load(tmp_path / "flight.bin", vehicle=tmp_path / "vehicle.toml")
    assert not flight.has("odometry")
    rep = run_gap(flight, tmp_path / "vehicle.toml", out_dir=tmp_path / "out")
    assert names(rep) == ["imu_offset", "torque_bias"], gap_text(rep.to_dict())
    d = rep.to_dict()
    assert d["gap"]["translational"] is None
    assert d["gap"]["rotational"]["after"] < 0.5 * d["gap"]["rotational"]["before"]
    by = {e["name"]: e for e in d["effects"]}
    assert np.allclose(by["torque_bias"]["parameters"]["torque"], ROT["torque_bias"]["torque"], atol=2e-4)
    assert np.allclose(by["imu_offset"]["parameters"]["position"], ROT["imu_offset"]["position"], rtol=0.2)
    assert by["imu_offset"]["channel"] == "specific_force"
    for n in ("linear_drag", "quadratic_drag", "force_bias", "time_offset"):
        assert n in d["not_identifiable"]
        assert "odometry" in d["not_identifiable_why"][n]
    assert d["open_loop"]["before"]["attitude_reference"] == "gyro integration"
    assert d["open_loop"]["after"]["att_deg_median"] < d["open_loop"]["before"]["att_deg_median"]


def test_saved_flight_json_shape_fitted_vehicle_and_pngs(tmp_path):
    res = sim("drag")
    res.save(tmp_path, "flight")
    flight = qlog.load(tmp_path / "flight.qlog")
    out = tmp_path / "out"
    d = json.loads(json.dumps(gap(flight, load_vehicle(tmp_path / "vehicle.toml"), out_dir=out, png=True),
                              allow_nan=False))
    assert list(d)[:5] == ["effects", "gap", "unexplained", "not_identifiable", "vehicle_fitted"]
    (e,) = d["effects"]
    assert set(e) >= {"name", "parameters", "ci95", "channel", "gap_before", "gap_after"}
    assert e["name"] == "linear_drag" and e["channel"] == "translational"
    assert len(e["parameters"]["d"]) == 3 and len(e["ci95"]["d"]) == 3
    assert set(d["gap"]) == {"translational", "rotational"}
    assert set(d["gap"]["translational"]) == {"before", "after"}
    assert d["unexplained"]["translational"] in ("noise-like", "structured")
    assert all(isinstance(n, str) for n in d["not_identifiable"])
    assert d["vehicle_fitted"] == str(out / "vehicle.fitted.toml")
    fitted = load_vehicle(out / "vehicle.fitted.toml")
    assert np.allclose(fitted.effects["linear_drag"]["d"], e["parameters"]["d"])
    for name in ("gap_residuals.png", "gap_openloop.png", "gap_ladder.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not list(out.glob(".*tmp*"))

    again = run_gap(flight, out / "vehicle.fitted.toml")
    assert again.effects == (), gap_text(again.to_dict())
    assert again.to_dict()["base_effects"] == {"linear_drag": fitted.effects["linear_drag"]}
    assert again.gap["translational"].before < 0.5 * d["gap"]["translational"]["before"]

    resim = simulate("figure8", vehicle=fitted, duration_s=6.0, imu_rate_hz=500, seed=1)
    assert resim.truth["vehicle_effects"]["linear_drag"] == fitted.effects["linear_drag"]


def test_mcap_with_odometry(tmp_path):
    res = sim("drag")
    path = tmp_path / "flight.mcap"
    write_mcap(res.flight, path)
    flight = qlog.load(path)
    assert flight.has("odometry") and flight.has("motors"), f"the MCAP importer lost streams: {sorted(flight.streams)}"
    rep = run_gap(flight, res.vehicle)
    assert names(rep) == ["linear_drag"], gap_text(rep.to_dict())
    assert np.allclose(rep.effects[0].parameters["d"], DRAG["linear_drag"]["d"], rtol=0.2, atol=0.03)
