"""Multi-tag and single-tag PnP on exactly projected corners (an oracle independent of rendering)."""

from dataclasses import replace

import cv2
import numpy as np

from calibration_store.schema import CameraCalibration, Tag, TagMap
from core.geometry import Pose, exp_so3, rotation_angle, rpy_to_rotmat
from fusion.detect import Detection
from fusion.tag_pose import estimate_camera_pose


def floor_map(n=4, spacing=0.4, size=0.124) -> TagMap:
    tags = [Tag(i, size, Pose(np.eye(3), np.array([(i % 2) * spacing, (i // 2) * spacing, 0.0])))
            for i in range(n)]
    return TagMap(tags=tuple(tags))


def looking_down(x, y, z) -> Pose:
    # camera z (optical axis) along world -z, camera x along world x, camera y along world -y
    R = np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]])
    return Pose(R @ exp_so3(np.array([0.05, -0.03, 0.2])), np.array([x, y, z]))


def project(tagmap, camera, T_world_cam, noise_px=0.0, rng=None):
    T_cam_world = T_world_cam.inverse()
    rvec = cv2.Rodrigues(T_cam_world.R)[0]
    dets = []
    for tag in tagmap.tags:
        pts, _ = cv2.projectPoints(tag.corners_world(), rvec, T_cam_world.t, camera.K, camera.dist)
        pts = pts.reshape(4, 2)
        if rng is not None:
            pts = pts + rng.normal(0, noise_px, pts.shape)
        dets.append(Detection(tag.id, pts, pts.mean(axis=0), 0, 100.0))
    return dets


def test_multi_tag_exact():
    cam, tm = CameraCalibration(), floor_map()
    truth = looking_down(0.2, 0.2, 1.5)
    res = estimate_camera_pose(project(tm, cam, truth), tm, cam)
    assert res is not None and res.n_tags == 4
    assert np.linalg.norm(res.T_world_cam.t - truth.t) < 1e-6
    assert rotation_angle(res.T_world_cam.R.T @ truth.R) < 1e-6
    assert res.reproj_rms_px < 1e-6


def test_multi_tag_noise_within_covariance():
    cam, tm = CameraCalibration(), floor_map()
    truth = looking_down(0.25, 0.1, 1.2)
    rng = np.random.default_rng(1)
    errs, sig = [], None
    for _ in range(200):
        res = estimate_camera_pose(project(tm, cam, truth, 0.5, rng), tm, cam, sigma_px=0.5)
        errs.append(res.T_world_cam.t - truth.t)
        sig = res.position_sigma_m
    errs = np.array(errs)
    # the empirical spread agrees with the Gauss-Newton covariance within 30 %
    assert np.all(np.abs(errs.std(axis=0) / sig - 1.0) < 0.3)
    assert np.sqrt((errs**2).sum(axis=1).mean()) < 0.02


def test_single_tag_tilted_view():
    cam, tm = CameraCalibration(), floor_map(1)
    T = Pose(rpy_to_rotmat(np.pi + 0.5, 0.1, 0.3), np.array([0.0, -0.6, 0.9]))
    res = estimate_camera_pose(project(tm, cam, T), tm, cam)
    assert res is not None and res.n_tags == 1
    assert np.linalg.norm(res.T_world_cam.t - T.t) < 1e-5
    assert res.ambiguity < 0.5


def test_unknown_tags_ignored():
    cam, tm = CameraCalibration(), floor_map(2)
    dets = project(tm, cam, looking_down(0.2, 0.0, 1.0))
    stray = Detection(99, dets[0].corners_px + 50, dets[0].center_px + 50, 0, 80.0)
    res = estimate_camera_pose([*dets, stray], tm, cam)
    assert res.tag_ids == (0, 1)
    assert estimate_camera_pose([stray], tm, cam) is None


def test_covariance_mapping_matches_finite_differences():
    """The analytic (rvec, tvec) -> (dtheta_cam, p_world_cam) Jacobian against small steps."""
    from fusion.tag_pose import _fit

    cam, tm = CameraCalibration(), floor_map()
    obj = np.concatenate([t.corners_world() for t in tm.tags])
    oblique = Pose(rpy_to_rotmat(2.5, -0.4, 1.0), np.array([0.1, -2, 1]))
    for T_world_cam in (looking_down(0.2, 0.2, 1.5), oblique):
        T = T_world_cam.inverse()
        rvec, tvec = cv2.Rodrigues(T.R)[0], T.t.reshape(3, 1)
        _, J = cv2.projectPoints(obj, rvec, tvec, cam.K, cam.dist)
        cov_rt = 0.25 * np.linalg.inv(J[:, :6].T @ J[:, :6])
        x0 = np.concatenate([rvec.ravel(), tvec.ravel()])
        A = np.zeros((6, 6))
        for i in range(6):
            dx = np.zeros(6)
            dx[i] = 1e-6
            R0, R1 = cv2.Rodrigues(x0[:3])[0], cv2.Rodrigues(x0[:3] + dx[:3])[0]
            dR = R0 @ R1.T  # R_world_cam0^T R_world_cam1
            A[:3, i] = np.array([dR[2, 1] - dR[1, 2], dR[0, 2] - dR[2, 0], dR[1, 0] - dR[0, 1]]) / 2e-6
            A[3:, i] = (-R1.T @ (x0[3:] + dx[3:]) + R0.T @ x0[3:]) / 1e-6
        ref = A @ cov_rt @ A.T
        _, got, _ = _fit(obj, np.zeros((len(obj), 2)), rvec, tvec, cam, 0.5)
        assert np.abs(got - ref).max() < 1e-4 * np.abs(ref).max()


def test_a_false_decode_of_a_mapped_id_is_left_out():
    cam, tm = CameraCalibration(), floor_map(n=6)
    truth = looking_down(0.3, 0.4, 1.5)
    rng = np.random.default_rng(9)
    dets = project(tm, cam, truth, noise_px=0.2, rng=rng)
    clean = estimate_camera_pose(dets, tm, cam)
    assert clean.rejected_ids == ()
    # id 4 decoded on some texture 80 px away from where tag 4 is
    fake = Detection(4, dets[4].corners_px + [80.0, -35.0], dets[4].center_px + [80.0, -35.0], 1, 8.0)
    res = estimate_camera_pose(dets[:4] + [fake] + dets[5:], tm, cam)
    assert res.rejected_ids == (4,) and 4 not in res.tag_ids and res.n_tags == 5
    assert np.linalg.norm(res.T_world_cam.t - truth.t) < 0.005
    assert res.reproj_rms_px < 1.0


def test_a_far_tag_whose_other_solution_fits_within_the_noise_is_not_resolved():
    """A far tag seen nearly face-on: both IPPE solutions fit 0.3 px corners, and a ratio below
    0.3 picks the wrong one (a metre off) more often than not. ``resolved`` refuses every such
    pick, since the other solution misfits by no more than the noise; a near tilted tag, whose
    wrong solution misses by pixels, is resolved every time."""
    cam, tm = CameraCalibration(), floor_map(1, size=0.1)
    rng = np.random.default_rng(0)

    def picks(dist, tilt):
        T = Pose(rpy_to_rotmat(np.pi + tilt, 0.05, 0.3),
                 np.array([0.0, -dist * np.sin(tilt), dist * np.cos(tilt)]))
        out = []
        for _ in range(300):
            res = estimate_camera_pose(project(tm, cam, T, 0.3, rng), tm, cam, sigma_px=0.5)
            if res is not None and res.ambiguity <= 0.3:
                out.append((np.linalg.norm(res.T_world_cam.t - T.t) > 0.2, res.resolved(0.3, 0.5, 0.95)))
        return out

    far = picks(2.5, 0.15)
    assert sum(wrong for wrong, _ in far) >= 5  # the ratio alone lets wrong picks through
    assert not any(resolved for wrong, resolved in far if wrong)
    near = picks(1.0, 0.5)
    assert len(near) > 250 and all(resolved and not wrong for wrong, resolved in near)
    # several tags need no IPPE choice; a ratio above the bound is never resolved
    several = estimate_camera_pose(project(floor_map(), cam, looking_down(0.2, 0.2, 1.5)), floor_map(), cam)
    assert several.resolved(0.3, 0.5, 0.95)
    assert not replace(near_pose(cam, tm), ambiguity=0.5).resolved(0.3, 0.5, 0.95)


def near_pose(cam, tm):
    T = Pose(rpy_to_rotmat(np.pi + 0.5, 0.05, 0.3), np.array([0.0, -0.48, 0.88]))
    return estimate_camera_pose(project(tm, cam, T), tm, cam)
