"""Rotations and rigid transforms, in the conventions of DESIGN.md, stated once here.

Conventions
-----------
- Quaternions are Hamilton, scalar first: ``q_wxyz = [w, x, y, z]``.
- ``q_a_b`` / ``R_a_b`` rotate coordinates of frame b into frame a: ``v_a = R_a_b v_b``.
- ``T_a_b`` is the pose of frame b in frame a: ``p_a = T_a_b p_b``.
- Rotation vectors (``rotvec``) are axis * angle (rad); ``exp_so3`` / ``log_so3`` map
  between them and rotation matrices.
- Error-state attitude perturbations are on the right (local frame):
  ``R_true = R_est exp([dtheta]x)`` (Sola 2017, eq. 175).

Small hand-written numpy: these run in the EKF's inner loop, where scipy's
``Rotation`` object costs ~10x more per call.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = [
    "Pose",
    "skew",
    "exp_so3",
    "log_so3",
    "quat_mul",
    "quat_conj",
    "quat_normalize",
    "quat_to_rotmat",
    "rotmat_to_quat",
    "quat_from_rotvec",
    "quat_to_rotvec",
    "rotmat_to_rpy",
    "rpy_to_rotmat",
    "rotation_angle",
]


def skew(v: np.ndarray) -> np.ndarray:
    """[v]x, the (3, 3) cross-product matrix: ``skew(a) @ b == cross(a, b)``."""
    x, y, z = np.asarray(v, dtype=float).tolist()
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def exp_so3_rows(x: float, y: float, z: float) -> tuple:
    """Rodrigues on floats: the rotation matrix of rotation vector (x, y, z) rad, row-major (9,)
    (``exp_so3``'s numbers, without the array: the IMU step runs on floats)."""
    t2 = x * x + y * y + z * z
    if not math.isfinite(t2):
        return (math.nan,) * 9  # as numpy would: a broken state is caught downstream
    if t2 < 1e-16:
        a, b = 1.0, 0.5  # sin(t)/t and (1 - cos t)/t^2 to second order
    else:
        t = math.sqrt(t2)
        a, b = math.sin(t) / t, (1.0 - math.cos(t)) / t2
    xx, yy, zz, xy, xz, yz = x * x, y * y, z * z, x * y, x * z, y * z
    return (1.0 - b * (yy + zz), b * xy - a * z, b * xz + a * y,
            b * xy + a * z, 1.0 - b * (xx + zz), b * yz - a * x,
            b * xz - a * y, b * yz + a * x, 1.0 - b * (xx + yy))


def exp_so3(rotvec: np.ndarray) -> np.ndarray:
    """Rodrigues: rotation vector (3,) rad -> rotation matrix (3, 3)."""
    x, y, z = np.asarray(rotvec, dtype=float).tolist()
    return np.array(exp_so3_rows(x, y, z)).reshape(3, 3)


def log_so3(R: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) -> rotation vector (3,) rad, angle in [0, pi]."""
    return quat_to_rotvec(rotmat_to_quat(R))


def quat_normalize(q: np.ndarray) -> np.ndarray:
    """Unit quaternion with w >= 0 (one of the two equal signs, chosen for stable output)."""
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q)
    return -q if q[0] < 0 else q


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a * b of wxyz quaternions (``q_a_c = q_a_b * q_b_c``)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def quat_conj(q: np.ndarray) -> np.ndarray:
    """Conjugate (inverse of a unit quaternion)."""
    return np.array([q[0], -q[1], -q[2], -q[3]])


def quat_to_rotmat(q: np.ndarray) -> np.ndarray:
    """Unit wxyz quaternion -> rotation matrix (3, 3)."""
    return np.array(quat_to_rotmat_rows(q)).reshape(3, 3)


def quat_to_rotmat_rows(q) -> tuple[float, ...]:
    """``quat_to_rotmat`` as 9 Python floats, row-major (for arithmetic on floats)."""
    # On Python floats: called several times per IMU sample, where numpy scalars cost more
    # than the arithmetic.
    w, x, y, z = q.tolist() if isinstance(q, np.ndarray) else (float(v) for v in q)
    n2 = w * w + x * x + y * y + z * z
    if not (math.isfinite(n2) and n2 > 0.0):
        return (math.nan,) * 9  # as numpy would: a broken state is caught downstream
    n = 1.0 / math.sqrt(n2)
    w, x, y, z = w * n, x * n, y * n, z * n
    return (1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y))


def rotmat_to_quat(R: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) -> unit wxyz quaternion with w >= 0 (Shepperd's method)."""
    R = np.asarray(R, dtype=float)
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = [(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s]
    return quat_normalize(np.array(q))


def quat_from_rotvec(rotvec: np.ndarray) -> np.ndarray:
    """Rotation vector (3,) rad -> unit wxyz quaternion."""
    rotvec = np.asarray(rotvec, dtype=float)
    theta = float(np.linalg.norm(rotvec))
    if theta < 1e-12:
        return quat_normalize(np.array([1.0, *(0.5 * rotvec)]))
    half = 0.5 * theta
    return np.array([np.cos(half), *(np.sin(half) / theta * rotvec)])


def quat_to_rotvec(q: np.ndarray) -> np.ndarray:
    """Unit wxyz quaternion -> rotation vector (3,) rad, angle in [0, pi]."""
    q = quat_normalize(q)
    v = q[1:]
    s = float(np.linalg.norm(v))
    if s < 1e-12:
        return 2.0 * v
    angle = 2.0 * np.arctan2(s, q[0])
    return angle / s * v


def rotation_angle(R: np.ndarray) -> float:
    """Angle (rad) of a rotation matrix, in [0, pi]; the geodesic distance to identity."""
    c = (np.trace(R) - 1.0) / 2.0
    return float(np.arccos(np.clip(c, -1.0, 1.0)))


def rotmat_to_rpy(R: np.ndarray) -> np.ndarray:
    """Roll, pitch, yaw (rad) of ``R = Rz(yaw) Ry(pitch) Rx(roll)`` (aerospace ZYX)."""
    pitch = np.arcsin(np.clip(-R[2, 0], -1.0, 1.0))
    roll = np.arctan2(R[2, 1], R[2, 2])
    yaw = np.arctan2(R[1, 0], R[0, 0])
    return np.array([roll, pitch, yaw])


def rpy_to_rotmat(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Inverse of ``rotmat_to_rpy``: ``Rz(yaw) @ Ry(pitch) @ Rx(roll)``."""
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    Rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    Ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    Rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    return Rz @ Ry @ Rx


@dataclass(frozen=True, eq=False)  # arrays: compare with to_dict() or matrix()
class Pose:
    """Rigid transform ``T_a_b``: ``p_a = R @ p_b + t``.

    Attributes
    ----------
    R : numpy.ndarray (3, 3)
        Rotation ``R_a_b``.
    t : numpy.ndarray (3,)
        Position of b's origin in a, metres.
    """

    R: np.ndarray
    t: np.ndarray

    @staticmethod
    def identity() -> Pose:
        return Pose(np.eye(3), np.zeros(3))

    @staticmethod
    def from_quat(q_wxyz, t) -> Pose:
        return Pose(quat_to_rotmat(np.asarray(q_wxyz, float)), np.asarray(t, float).copy())

    @staticmethod
    def from_matrix(M: np.ndarray) -> Pose:
        M = np.asarray(M, float)
        return Pose(M[:3, :3].copy(), M[:3, 3].copy())

    @staticmethod
    def from_dict(d: dict) -> Pose:
        """From DESIGN.md's ``{"position": [x, y, z], "orientation_wxyz": [w, x, y, z]}``."""
        return Pose.from_quat(d["orientation_wxyz"], d["position"])

    @property
    def q_wxyz(self) -> np.ndarray:
        return rotmat_to_quat(self.R)

    def matrix(self) -> np.ndarray:
        M = np.eye(4)
        M[:3, :3] = self.R
        M[:3, 3] = self.t
        return M

    def inverse(self) -> Pose:
        Rt = self.R.T
        return Pose(Rt, -Rt @ self.t)

    def __matmul__(self, other: Pose) -> Pose:
        """Composition: ``T_a_b @ T_b_c = T_a_c``."""
        return Pose(self.R @ other.R, self.R @ other.t + self.t)

    def apply(self, pts: np.ndarray) -> np.ndarray:
        """Map points (3,) or (N, 3) from frame b to frame a."""
        pts = np.asarray(pts, float)
        return pts @ self.R.T + self.t

    def to_dict(self) -> dict:
        return {"position": [float(v) for v in self.t],
                "orientation_wxyz": [float(v) for v in self.q_wxyz]}
