"""One short end-to-end run: rendered simulated tank -> AprilTag detector -> tag pose -> PoseFilter."""

from __future__ import annotations

import math

import numpy as np

from core.geometry import rotation_angle
from drivers.sim import rig as sim_rig
from fusion.detect import DetectorOptions, TagDetector
from fusion.filter import FilterOptions, PoseFilter
from fusion.tag_pose import estimate_camera_pose


def test_short_tank_run_is_accurate_and_consistent():
    from core.samples import Frame

    rig = sim_rig.SimRig("tank", seed=5, duration_s=3.0)
    det = TagDetector(DetectorOptions())
    f = PoseFilter(rig.calibration.camera, rig.tagmap, rig.calibration.extrinsics, FilterOptions())
    pos, ang, nees, accepted, n = [], [], [], 0, 0
    for ev in rig.events():
        if not isinstance(ev, Frame):
            f.add_imu(ev)
            continue
        d = det.detect(ev.gray)
        up = f.add_frame(ev.t_ns, d, estimate_camera_pose(d, rig.tagmap, rig.calibration.camera))
        n += 1
        accepted += up.accepted
        e = up.estimate
        if e is None or ev.t_ns < rig.t0_ns + 1_000_000_000:
            continue
        err = e.T_world_cam.t - ev.T_world_cam_true.t
        pos.append(float(np.linalg.norm(err)))
        ang.append(math.degrees(rotation_angle(e.T_world_cam.R.T @ ev.T_world_cam_true.R)))
        R_wi = e.T_world_imu.R
        J = np.hstack([np.eye(3), -R_wi @ _skew(rig.calibration.extrinsics.T_imu_cam.t)])
        P6 = e.P[np.r_[0:3, 6:9]][:, np.r_[0:3, 6:9]]
        nees.append(float(err @ np.linalg.solve(J @ P6 @ J.T, err)))
    rig.close()
    assert accepted > 0.8 * n
    assert np.sqrt(np.mean(np.square(pos))) < 0.01
    assert np.sqrt(np.mean(np.square(ang))) < 0.3
    assert 0.2 < np.mean(nees) < 6.0
    assert f.status()["reinit_count"] == 0


def _skew(v):
    x, y, z = v
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
