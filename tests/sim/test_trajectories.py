import numpy as np
import pytest

from qlog.sim import SCENARIOS
from qlog.sim.trajectories import HOVER_POS_W_M, smoothstep_jet, warp_jet


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_derivatives_are_consistent(name):
    traj = SCENARIOS[name]()
    h = 1e-3
    t = np.arange(0.0, traj.duration_s, h)
    r = traj.sample(t)
    pairs = [(r.pos_w_m, r.vel_w_m_s), (r.vel_w_m_s, r.accel_w_m_s2), (r.accel_w_m_s2, r.jerk_w_m_s3),
             (r.yaw_rad, r.yaw_rate_rad_s), (r.yaw_rate_rad_s, r.yaw_accel_rad_s2)]
    for x, dx in pairs:
        fd = (x[2:] - x[:-2]) / (2 * h)
        np.testing.assert_allclose(fd, dx[1:-1], atol=1e-4)


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_starts_and_ends_in_hover(name):
    traj = SCENARIOS[name]()
    assert 20.0 <= traj.duration_s <= 40.0
    r = traj.sample(np.array([0.0, 1.0, traj.duration_s]))
    np.testing.assert_allclose(r.pos_w_m[:2], [HOVER_POS_W_M] * 2)
    for a in (r.vel_w_m_s, r.accel_w_m_s2, r.jerk_w_m_s3, r.yaw_rate_rad_s, r.yaw_accel_rad_s2):
        np.testing.assert_allclose(a, 0.0, atol=1e-12)


def test_duration_override_and_speeds():
    assert SCENARIOS["figure8"](12.0).duration_s == 12.0
    speed = {}
    for name in ("figure8", "fast_figure8", "dash"):
        traj = SCENARIOS[name]()
        r = traj.sample(np.arange(0.0, traj.duration_s, 0.01))
        speed[name] = np.linalg.norm(r.vel_w_m_s, axis=1).max()
        assert np.linalg.norm(r.accel_w_m_s2, axis=1).max() < 8.0  # flyable: tilt below ~40 deg
    assert 2.0 < speed["figure8"] < 5.0
    assert 6.0 < speed["fast_figure8"] < 10.0
    assert speed["dash"] == pytest.approx(6.0)
    with pytest.raises(ValueError):
        SCENARIOS["figure8"](3.0)


def test_figure8_moves_altitude_and_yaw():
    traj = SCENARIOS["figure8"]()
    r = traj.sample(np.arange(0.0, traj.duration_s, 0.01))
    assert np.ptp(r.pos_w_m[:, 2]) > 0.5 and np.ptp(r.yaw_rad) > 0.5


def test_smoothstep_and_warp():
    t = np.linspace(-1, 3, 4001)
    s = smoothstep_jet(t, 0.0, 2.0)
    assert s[0, 0] == 0.0 and s[0, -1] == 1.0 and np.all(np.diff(s[0]) >= 0)
    w = warp_jet(t, 0.0, 3.0, 1.0)
    # speed ramps up to 1 over [0, 1], holds, and ramps down to 0 at t = 3
    assert w[1][np.searchsorted(t, 1.5)] == pytest.approx(1.0)
    assert w[0][-1] == pytest.approx(2.0)  # 3 s of travel minus two half-ramps
