"""A light truth harness for the EKF tests: analytic trajectory, IMU samples, projected tag corners."""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from calibration_store.schema import CameraCalibration, Extrinsics, Tag, TagMap
from core.geometry import Pose, rpy_to_rotmat
from fusion.tag_pose import estimate_camera_pose

G = 9.80665
R_FACE_MINUS_Y = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])  # tag z = world -y


def wall_tagmap(y: float = 2.5, size: float = 0.16) -> TagMap:
    """A 4x3 grid of tags on the wall y = ``y``, facing -y (towards the origin)."""
    tags = []
    i = 0
    for z in (-0.6, 0.0, 0.6):
        for x in (-0.9, -0.3, 0.3, 0.9):
            tags.append(Tag(i, size, Pose(R_FACE_MINUS_Y, np.array([x, y, z]))))
            i += 1
    return TagMap(tags=tuple(tags))


@dataclass(frozen=True)
class Sample:
    """Duck-typed IMU sample (the filter needs t_ns, accel, gyro; quat_wxyz optional)."""

    t_ns: int
    accel: np.ndarray
    gyro: np.ndarray
    quat_wxyz: np.ndarray | None = None
    calib: object = None


@dataclass(frozen=True)
class Det:
    id: int
    corners_px: np.ndarray


class Trajectory:
    """IMU pose: sines in position and roll/pitch/yaw (yaw about +90 deg: imu x looks at the wall)."""

    def __init__(self, scale: float = 1.0):
        self.s = scale
        self.A = np.array([0.5, 0.3, 0.2]) * scale
        self.w = np.array([0.4, 0.3, 0.5])
        self.ph = np.array([0.0, 1.0, 0.0])
        self.Ar = np.array([0.10, 0.10, 0.30]) * scale
        self.wr = np.array([0.7, 0.5, 0.35])
        self.phr = np.array([0.0, 0.5, 0.0])
        self.r0 = np.array([0.0, 0.0, math.pi / 2])

    def pva(self, t: float):
        arg = self.w * t + self.ph
        return (self.A * np.sin(arg), self.A * self.w * np.cos(arg), -self.A * self.w**2 * np.sin(arg))

    def rpy(self, t: float):
        arg = self.wr * t + self.phr
        return self.r0 + self.Ar * np.sin(arg), self.Ar * self.wr * np.cos(arg)

    def R(self, t: float) -> np.ndarray:
        return rpy_to_rotmat(*self.rpy(t)[0])

    def omega_imu(self, t: float) -> np.ndarray:
        (r, p, _), (dr, dp, dy) = self.rpy(t)
        return np.array([dr - dy * math.sin(p),
                         dp * math.cos(r) + dy * math.sin(r) * math.cos(p),
                         -dp * math.sin(r) + dy * math.cos(r) * math.cos(p)])

    def T_world_imu(self, t: float) -> Pose:
        return Pose(self.R(t), self.pva(t)[0])

    def specific_force(self, t: float) -> np.ndarray:
        a = self.pva(t)[2]
        return self.R(t).T @ (a - np.array([0.0, 0.0, -G]))


@dataclass
class Scenario:
    duration_s: float = 20.0
    imu_hz: float = 100.0
    cam_hz: float = 30.0
    latency_s: float = 0.030
    pixel_sigma: float = 0.5
    gyro_bias: tuple = (0.004, -0.003, 0.002)
    accel_bias: tuple = (0.03, -0.02, 0.04)
    accel_noise: float = 150e-6 * G  # density
    gyro_noise: float = math.radians(0.014)
    outages: tuple = ()  # (start_s, end_s) with no tag detections
    motion_scale: float = 1.0
    seed: int = 0
    with_quat: bool = False
    accel_gain_error: tuple | None = None  # M (3 x 3 nested): the reading is (I + M) f + bias
    gyro_gain_error: tuple | None = None  # the same for the gyroscope: (I + M) omega + bias


def make_events(sc: Scenario, camera: CameraCalibration | None = None, tagmap: TagMap | None = None,
                extrinsics: Extrinsics | None = None):
    """Events in arrival order: ("imu", Sample) and ("frame", t_ns, detections, tag_pose, T_world_cam_true).

    Frames arrive ``latency_s`` after their exposure (after the IMU samples up to then).
    """
    camera = camera or CameraCalibration()
    tagmap = tagmap or wall_tagmap()
    ext = extrinsics or Extrinsics()
    rng = np.random.default_rng(sc.seed)
    traj = Trajectory(sc.motion_scale)
    bg, ba = np.array(sc.gyro_bias), np.array(sc.accel_bias)
    S = np.eye(3) + (np.array(sc.accel_gain_error, float) if sc.accel_gain_error is not None else 0.0)
    S_g = np.eye(3) + (np.array(sc.gyro_gain_error, float) if sc.gyro_gain_error is not None else 0.0)
    dt = 1.0 / sc.imu_hz
    imu = []
    for k in range(int(sc.duration_s * sc.imu_hz) + 1):
        t = k * dt
        gyro = S_g @ traj.omega_imu(t) + bg + rng.normal(0, sc.gyro_noise / math.sqrt(dt), 3)
        acc = S @ traj.specific_force(t) + ba + rng.normal(0, sc.accel_noise / math.sqrt(dt), 3)
        q = None
        if sc.with_quat:
            from core.geometry import rotmat_to_quat
            R_E_world = rpy_to_rotmat(0.0, 0.0, 0.7)  # chip's earth frame: yaw off by 0.7 rad
            q = rotmat_to_quat(R_E_world @ traj.R(t))
        imu.append((int(round(t * 1e9)), Sample(int(round(t * 1e9)), acc, gyro, q)))
    frames = []
    obj_all = {tag.id: tag.corners_world() for tag in tagmap.tags}
    for k in range(1, int(sc.duration_s * sc.cam_hz)):
        t = k / sc.cam_hz + 0.0013  # not on the IMU grid
        T_world_cam = traj.T_world_imu(t) @ ext.T_imu_cam
        T_cam_world = T_world_cam.inverse()
        dets = []
        if not any(a <= t < b for a, b in sc.outages):
            for tid, X in obj_all.items():
                p_cam = T_cam_world.apply(X)
                if np.any(p_cam[:, 2] < 0.2):
                    continue
                uv, _ = cv2.projectPoints(X, cv2.Rodrigues(T_cam_world.R)[0], T_cam_world.t, camera.K,
                                          camera.dist)
                uv = uv.reshape(4, 2)
                if np.any(uv < 5) or np.any(uv[:, 0] > camera.image_size[0] - 5) or \
                        np.any(uv[:, 1] > camera.image_size[1] - 5):
                    continue
                dets.append(Det(tid, uv + rng.normal(0, sc.pixel_sigma, (4, 2))))
        tp = estimate_camera_pose(dets, tagmap, camera, sigma_px=sc.pixel_sigma) if dets else None
        frames.append((int(round(t * 1e9)), dets, tp, T_world_cam))
    events = []
    fi = 0
    for t_ns, s in imu:
        while fi < len(frames) and frames[fi][0] + sc.latency_s * 1e9 <= t_ns:
            events.append(("frame", *frames[fi]))
            fi += 1
        events.append(("imu", s))
    return events, traj, camera, tagmap, ext


def run_filter(filt, events):
    """Feed events; returns per-frame (t_ns, FrameUpdate, T_world_cam_true)."""
    out = []
    for ev in events:
        if ev[0] == "imu":
            filt.add_imu(ev[1])
        else:
            _, t_ns, dets, tp, T_true = ev
            out.append((t_ns, filt.add_frame(t_ns, dets, tp), T_true))
    return out
