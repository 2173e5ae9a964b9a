"""The filter's micro-benchmark (``seapose bench --only ekf``): one propagation step and one
4-tag frame update, timed on this machine, beside filterpy's update on the same problem.

filterpy is the reference the EKF update is tested against; this is its only runtime use.
"""

from __future__ import annotations

import math
import time

import numpy as np

from calibration_store.schema import CameraCalibration, Extrinsics, TagMap
from core.geometry import Pose
from fusion.ekf import ekf_update
from fusion.noise import ImuNoise
from fusion.propagate import propagate
from fusion.state import DIM, NominalState
from fusion.update_tags import CornerNoise, corner_observations, tag_corner_update, tag_pose_update


def _bench_setup():
    from calibration_store.schema import Tag
    from core.geometry import rpy_to_rotmat

    camera = CameraCalibration()
    R_face = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])  # tag normal along -y (faces the camera)
    tags = tuple(Tag(i, 0.124, Pose(R_face, np.array([x, 2.0, z])))
                 for i, (x, z) in enumerate([(-0.3, 0.3), (0.3, 0.3), (-0.3, -0.3), (0.3, -0.3)]))
    tagmap = TagMap(tags=tags)
    ext = Extrinsics()
    R_world_cam = rpy_to_rotmat(-math.pi / 2, 0.0, 0.0)  # cam z along world +y
    T_world_cam = Pose(R_world_cam, np.zeros(3))
    return camera, tagmap, ext, T_world_cam


def _best_us(fn, n: int, blocks: int = 5) -> float:
    """Best-of-``blocks`` mean wall time of ``fn()`` in microseconds (robust to a busy machine)."""
    per = max(n // blocks, 1)
    best = float("inf")
    for _ in range(blocks):
        t0 = time.perf_counter()
        for _ in range(per):
            fn()
        best = min(best, (time.perf_counter() - t0) / per)
    return best * 1e6


def benchmark(n_prop: int = 2000, n_frames: int = 300) -> dict:
    """Cost of one propagation step and one 4-tag frame update on this machine, microseconds.

    Each figure is the best of five blocks' mean (as ``timeit`` advises), so other load on the
    machine inflates it less.

    Returns
    -------
    dict
        ``propagate_us``, ``frame_update_corners_4tags_us`` (16 corners: projection, per-tag and
        frame gating, update, IEKF check), ``frame_update_pose_us`` (PnP-pose update),
        ``ekf_update_us`` (our Joseph update, 32 x 15) and ``filterpy_update_us`` (filterpy's
        ``ExtendedKalmanFilter.update`` on the same problem).
    """
    import cv2
    from filterpy.kalman import ExtendedKalmanFilter

    from fusion.update_tags import predict_corners

    camera, tagmap, ext, T_world_cam = _bench_setup()
    rng = np.random.default_rng(0)
    T_world_imu = T_world_cam @ ext.T_imu_cam.inverse()
    x = NominalState.from_pose(T_world_imu)
    P = np.eye(DIM) * 1e-4
    noise = ImuNoise()
    a = np.array([0.1, 0.0, 9.81])
    w = np.array([0.01, 0.02, -0.01])
    prop_us = _best_us(lambda: propagate(x, P, a, w, 0.01, noise), n_prop)

    T_cam_world = T_world_cam.inverse()
    obj = np.concatenate([t.corners_world() for t in tagmap.tags])
    rvec = cv2.Rodrigues(T_cam_world.R)[0]
    uv, _ = cv2.projectPoints(obj, rvec, T_cam_world.t, camera.K, camera.dist)
    uv = uv.reshape(-1, 4, 2)

    class _D:
        def __init__(self, i, c):
            self.id, self.corners_px = i, c

    frames = [[_D(i, uv[i] + rng.normal(0, 0.5, (4, 2))) for i in range(4)] for _ in range(n_frames)]
    obs_list = [corner_observations(f, tagmap) for f in frames]
    cn = CornerNoise()
    P0 = np.eye(DIM) * 1e-4
    it = iter(range(10**9))
    corners_us = _best_us(lambda: tag_corner_update(x, P0, obs_list[next(it) % n_frames], camera,
                                                    ext.T_imu_cam, cn), n_frames)
    cov = np.eye(6) * 1e-5
    pose_us = _best_us(lambda: tag_pose_update(x, P0, T_world_cam, cov, ext.T_imu_cam), n_frames)
    _, H, _ = predict_corners(x, ext.T_imu_cam, camera, obj)
    r = rng.normal(0, 0.5, H.shape[0])
    Rm = np.eye(H.shape[0]) * 0.25
    ours_us = _best_us(lambda: ekf_update(np.zeros(DIM), P0, H, r, Rm), n_frames)
    kf = ExtendedKalmanFilter(DIM, H.shape[0])
    zero_h = np.zeros((H.shape[0], 1))

    def fp():
        kf.x = np.zeros((DIM, 1))
        kf.P = P0.copy()
        kf.update(r.reshape(-1, 1), lambda _x: H, lambda _x: zero_h, R=Rm)

    fp_us = _best_us(fp, n_frames)
    return {
        "propagate_us": round(prop_us, 1),
        "frame_update_corners_4tags_us": round(corners_us, 1),
        "frame_update_pose_us": round(pose_us, 1),
        "ekf_update_us": round(ours_us, 1),
        "filterpy_update_us": round(fp_us, 1),
    }
