"""A surveyed map's per-tag sigmas enter each tag's corner noise as the map's own error."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from calibration_store.schema import TagMap
from core.geometry import Pose, exp_so3
from fusion.benchmark import _bench_setup
from fusion.state import NominalState
from fusion.update_tags import CornerNoise, corner_observations, predict_corners, tag_noise_blocks


class _D:
    def __init__(self, i, c):
        self.id, self.corners_px = i, c


def _obs(tagmap, x, camera, T_imu_cam):
    obj = np.concatenate([t.corners_world() for t in tagmap.tags])
    uv, H, p_cam = predict_corners(x, T_imu_cam, camera, obj)
    obs = corner_observations([_D(t.id, uv.reshape(-1, 4, 2)[i]) for i, t in enumerate(tagmap.tags)], tagmap)
    return obs, H


def test_map_sigma_adds_the_corners_response_to_the_tags_own_pose_error():
    camera, tagmap, ext, T_world_cam = _bench_setup()
    x = NominalState.from_pose(T_world_cam @ ext.T_imu_cam.inverse())
    sp, so = np.array([0.01, 0.02, 0.005]), np.array([0.02, 0.01, 0.03])
    sig_map = TagMap(tags=tuple(replace(t, sigma_position_m=tuple(sp), sigma_orientation_rad=tuple(so))
                                for t in tagmap.tags))
    obs0, H = _obs(tagmap, x, camera, ext.T_imu_cam)
    obs1, _ = _obs(sig_map, x, camera, ext.T_imu_cam)
    assert obs0.map_sigma is None and obs1.map_sigma.shape == (len(tagmap.tags), 6)
    sig = np.full(obs0.n, 0.5)
    noise = CornerNoise(0.5, scale_sigma=0.0, edge_px=0.0)
    added = tag_noise_blocks(obs1, H, sig, noise) - tag_noise_blocks(obs0, H, sig, noise)
    # the same from finite differences: move / turn tag 0 in the map and reproject its corners
    t0 = tagmap.tags[0]
    eps = 1e-6

    def uv_of(T_world_tag: Pose) -> np.ndarray:
        corners = replace(t0, T_world_tag=T_world_tag).corners_world()
        return predict_corners(x, ext.T_imu_cam, camera, corners)[0]

    base = uv_of(t0.T_world_tag).reshape(-1)
    J = np.zeros((8, 6))
    for k in range(3):
        d = np.zeros(3)
        d[k] = eps
        J[:, k] = (uv_of(Pose(t0.T_world_tag.R, t0.T_world_tag.t + d)).reshape(-1) - base) / eps
        c = t0.corners_world().mean(axis=0)
        R = exp_so3(d)  # a turn about the world axis k, about the tag's centre
        turned = Pose(R @ t0.T_world_tag.R, c + R @ (t0.T_world_tag.t - c))
        J[:, 3 + k] = (uv_of(turned).reshape(-1) - base) / eps
    expect = J @ np.diag(np.concatenate([sp, so]) ** 2) @ J.T
    np.testing.assert_allclose(added[0], expect, rtol=1e-3, atol=1e-6 * np.abs(expect).max())
