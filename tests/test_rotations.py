import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from qlog import rotations as rot

quats = st.lists(st.floats(-1, 1, allow_nan=False), min_size=4, max_size=4).filter(
    lambda q: np.linalg.norm(q) > 0.1)


def test_rotate_matches_scipy():
    rng = np.random.default_rng(0)
    q = rot.normalize(rng.normal(size=(200, 4)))
    v = rng.normal(size=(200, 3))
    ref = Rotation.from_quat(rot.to_xyzw(q))
    np.testing.assert_allclose(rot.rotate(q, v), ref.apply(v), atol=1e-12)
    np.testing.assert_allclose(rot.to_matrix(q), ref.as_matrix(), atol=1e-12)


@settings(max_examples=200, deadline=None)
@given(quats)
def test_matrix_and_log_round_trip(q):
    q = rot.normalize(np.array(q))

    def same_rotation(a, b):  # q and -q are one rotation (w = 0 has no canonical sign)
        assert min(np.abs(a - b).max(), np.abs(a + b).max()) < 1e-9

    same_rotation(rot.from_matrix(rot.to_matrix(q)), q)
    same_rotation(rot.normalize(rot.exp(rot.log(q))), q)
    assert rot.from_matrix(rot.to_matrix(q))[0] >= 0


def test_frame_changes():
    np.testing.assert_allclose(rot.rotate(rot.Q_ENU_NED, [1.0, 2.0, 3.0]), [2.0, 1.0, -3.0], atol=1e-15)
    np.testing.assert_allclose(rot.ned_to_enu([1.0, 2.0, 3.0]), [2.0, 1.0, -3.0])
    np.testing.assert_allclose(rot.frd_to_flu([1.0, 2.0, 3.0]), [1.0, -2.0, -3.0])
    # A NED/FRD attitude of identity (nose north, level) is yaw +90 deg in ENU/FLU.
    q = rot.q_ned_frd_to_enu_flu(np.array([1.0, 0, 0, 0]))
    np.testing.assert_allclose(rot.rotate(q, [1.0, 0, 0]), [0.0, 1.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(rot.rotate(q, [0, 0, 1.0]), [0.0, 0.0, 1.0], atol=1e-12)


def test_slerp_midpoint_and_ends():
    q0 = np.array([1.0, 0, 0, 0])
    q1 = rot.exp(np.array([0, 0, np.pi / 2]))
    out = rot.slerp(np.array([-1.0, 0.0, 0.5, 1.0, 2.0]), np.array([0.0, 1.0]), np.stack([q0, q1]))
    np.testing.assert_allclose(rot.log(out[2]), [0, 0, np.pi / 4], atol=1e-12)
    np.testing.assert_allclose(out[0], q0)
    np.testing.assert_allclose(out[-1], q1, atol=1e-12)


def test_euler_round_trip():
    rng = np.random.default_rng(1)
    ypr = rng.uniform([-3, -1.4, -3], [3, 1.4, 3], size=(50, 3))
    q = rot.from_euler_zyx(ypr[:, 0], ypr[:, 1], ypr[:, 2])
    rpy = rot.to_euler_zyx(q)
    np.testing.assert_allclose(rpy[:, ::-1], ypr, atol=1e-10)
