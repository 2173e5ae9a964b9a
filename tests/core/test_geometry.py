"""Rotation and pose helpers against scipy's independent implementation."""

import numpy as np
from scipy.spatial.transform import Rotation

from core import geometry as g


def random_rotvecs(n=50, seed=0):
    rng = np.random.default_rng(seed)
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1)[:, None] * rng.uniform(0, np.pi - 1e-3, n)[:, None]


def test_exp_log_match_scipy():
    for rv in random_rotvecs():
        R = g.exp_so3(rv)
        np.testing.assert_allclose(R, Rotation.from_rotvec(rv).as_matrix(), atol=1e-12)
        np.testing.assert_allclose(g.log_so3(R), rv, atol=1e-9)


def test_quaternion_roundtrip_and_product():
    a, b = random_rotvecs(2, seed=3)
    qa, qb = g.quat_from_rotvec(a), g.quat_from_rotvec(b)
    np.testing.assert_allclose(g.quat_to_rotmat(qa), Rotation.from_rotvec(a).as_matrix(), atol=1e-12)
    sc = Rotation.from_rotvec(a) * Rotation.from_rotvec(b)
    np.testing.assert_allclose(g.quat_to_rotmat(g.quat_mul(qa, qb)), sc.as_matrix(), atol=1e-12)
    w = sc.as_quat(scalar_first=True)
    np.testing.assert_allclose(g.rotmat_to_quat(sc.as_matrix()), w if w[0] >= 0 else -w, atol=1e-12)


def test_small_angles_are_stable():
    rv = np.array([1e-10, -2e-10, 3e-10])
    np.testing.assert_allclose(g.quat_to_rotvec(g.quat_from_rotvec(rv)), rv, atol=1e-15)
    assert g.rotation_angle(np.eye(3)) == 0.0


def test_rpy_zyx():
    r, p, y = 0.3, -0.4, 2.0
    R = g.rpy_to_rotmat(r, p, y)
    np.testing.assert_allclose(R, Rotation.from_euler("ZYX", [y, p, r]).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(g.rotmat_to_rpy(R), [r, p, y], atol=1e-12)


def test_pose_compose_inverse_apply():
    A = g.Pose(g.exp_so3(np.array([0.1, 0.2, 0.3])), np.array([1.0, 2.0, 3.0]))
    B = g.Pose(g.exp_so3(np.array([-0.5, 0.0, 0.7])), np.array([0.0, -1.0, 0.5]))
    p = np.array([0.3, 0.4, 0.5])
    np.testing.assert_allclose((A @ B).apply(p), A.apply(B.apply(p)))
    np.testing.assert_allclose((A @ A.inverse()).matrix(), np.eye(4), atol=1e-12)
    C = g.Pose.from_dict(A.to_dict())
    np.testing.assert_allclose(C.matrix(), A.matrix(), atol=1e-12)
