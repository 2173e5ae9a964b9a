"""Tag measurements of the EKF: per-corner reprojection (default) or the multi-tag PnP pose.

Corner model: a corner ``X`` (world) of a mapped tag projects to
``uv = pi(R_cam_imu (R_world_imu^T (X - p_world_imu)) + p_cam_imu)`` through ``T_imu_cam`` and the
OpenCV plumb_bob camera model ``pi``. Each corner's pixel noise is ``pixel_sigma_px`` inflated
with range and with the viewing angle of the tag. The four corners of a tag also share one
error that no per-corner noise describes: a scale error of the whole quad (the printed size,
and the edges of a blurred, low-contrast tag fitted a little inside or outside the true ones:
quads 0.7 % small on the simulated turbid runs, 0.03 % in clear water). It moves the range,
not the reprojection residual, so it enters as a correlated term of the tag's 8 x 8 noise,
``sigma_s^2 j j^T`` with ``j = d(uv)/d(scale)``. Tags are gated one by one (chi-square, 8 dof)
so one bad tag cannot pull the state, then the whole frame is gated and applied as one update,
iterated (IEKF) when the correction is large (after an outage).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from calibration_store.schema import CameraCalibration, TagMap
from core.geometry import Pose, log_so3, skew
from fusion.ekf import INFO_FORM_MIN_ROWS, chi2_gate, ekf_update
from fusion.state import DIM, P_SL, TH_SL, NominalState, difference, inject, reset_covariance
from fusion.tag_geometry import NEXT_CORNER, tag_geometry, tag_map_sigmas

log = logging.getLogger(__name__)

_ZERO3 = np.zeros(3)
_ZERO6 = np.zeros(6)


@dataclass(frozen=True)
class CornerNoise:
    """Pixel noise of one corner: ``sigma = base * (1 + range_m / range_ref_m) / sqrt(max(cos, cos_min))``.

    ``cos`` is the cosine between the tag's normal and the ray to the camera (1 face-on). The
    tag's shared scale error (see the module docstring) has the 1-sigma
    ``sqrt(scale_sigma^2 + (edge_px * edge_margin_ref / max(margin, 5) / side_px)^2)``: the
    print's own tolerance, and an edge offset that grows as the decode's decision margin (the
    tag's contrast) falls, relative to the tag's side in pixels.
    """

    base_px: float = 1.0
    range_ref_m: float = 4.0
    cos_min: float = 0.2
    scale_sigma: float = 0.002
    edge_px: float = 0.25
    edge_margin_ref: float = 30.0


@dataclass(frozen=True)
class CornerObservations:
    """Corners of the mapped tags in one frame: four per tag (TL, TR, BR, BL), tag after tag.

    Attributes
    ----------
    obj_world : numpy.ndarray (N, 3)   corner positions in world, m
    img_px : numpy.ndarray (N, 2)      measured pixels (OpenCV convention)
    normal_world : numpy.ndarray (N, 3)  the tag's face normal, per corner
    margin : numpy.ndarray (N / 4,)    each tag's decision margin (inf when unknown)
    map_sigma : numpy.ndarray (N / 4, 6) or None  each tag's pose 1-sigma in the map (position m,
                                       orientation rad, world axes; zeros when the map has none)
    """

    obj_world: np.ndarray
    img_px: np.ndarray
    normal_world: np.ndarray
    margin: np.ndarray | None = None
    map_sigma: np.ndarray | None = None

    @property
    def n(self) -> int:
        return int(self.obj_world.shape[0])


def corner_observations(detections: Sequence, tagmap: TagMap) -> CornerObservations:
    """Match detections (``.id``, ``.corners_px`` (4, 2) TL,TR,BR,BL) to the tag map; unknown ids dropped."""
    geometry = tag_geometry(tagmap)
    sigmas = tag_map_sigmas(tagmap)
    obj, img, nrm, ids, margin = [], [], [], [], []
    for d in detections:
        g = geometry.get(int(d.id))
        if g is None or int(d.id) in ids:
            continue
        ids.append(int(d.id))
        obj.append(g[0])
        nrm.append(g[1])
        img.append(np.asarray(d.corners_px, float).reshape(4, 2))
        margin.append(float(getattr(d, "decision_margin", np.inf)))
    if not obj:
        return CornerObservations(np.zeros((0, 3)), np.zeros((0, 2)), np.zeros((0, 3)), np.zeros(0))
    map_sigma = None
    if sigmas:
        map_sigma = np.array([sigmas.get(i, _ZERO6) for i in ids])
    return CornerObservations(np.concatenate(obj), np.concatenate(img), np.concatenate(nrm),
                              np.array(margin), map_sigma)


def predict_corners(
    x: NominalState, T_imu_cam: Pose, camera: CameraCalibration, obj_world: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Predicted pixels and their Jacobian.

    Returns
    -------
    uv : numpy.ndarray (N, 2)
    H : numpy.ndarray (2N, DIM)
        d(uv) / d(error state); only the position and attitude blocks are non-zero.
    p_cam : numpy.ndarray (N, 3)
        The corners in the camera frame, m.
    """
    R_wi = x.R_world_imu
    R_ci = T_imu_cam.R.T
    p_imu = (obj_world - x.p_world_imu) @ R_wi  # rows: R_wi^T (X - p)
    p_cam = (p_imu - T_imu_cam.t) @ R_ci.T
    n = obj_world.shape[0]
    # Jacobian of the camera model w.r.t. the point in cam (tvec block at rvec = 0).
    uv, J = cv2.projectPoints(p_cam.reshape(-1, 1, 3), _ZERO3, _ZERO3, camera.K, camera.dist)
    J_pc = J[:, 3:6].reshape(n, 2, 3)
    H = np.zeros((2 * n, DIM))
    A = np.einsum("nij,jk->nik", J_pc, R_ci)  # d uv / d p_imu, (N, 2, 3)
    H[:, P_SL] = (A @ (-R_wi.T)).reshape(2 * n, 3)
    # d p_imu / d dtheta = [p_imu]x  (right perturbation of R_world_imu)
    Sk = np.zeros((n, 3, 3))
    Sk[:, 0, 1], Sk[:, 0, 2] = -p_imu[:, 2], p_imu[:, 1]
    Sk[:, 1, 0], Sk[:, 1, 2] = p_imu[:, 2], -p_imu[:, 0]
    Sk[:, 2, 0], Sk[:, 2, 1] = -p_imu[:, 1], p_imu[:, 0]
    H[:, TH_SL] = (A @ Sk).reshape(2 * n, 3)
    return uv.reshape(n, 2), H, p_cam


def corner_sigmas(x: NominalState, T_imu_cam: Pose, obs: CornerObservations, p_cam: np.ndarray,
                  noise: CornerNoise) -> np.ndarray:
    """Per-corner pixel sigma (N,), px, from range and viewing angle."""
    p_world_cam = x.p_world_imu + x.R_world_imu @ T_imu_cam.t
    ray = p_world_cam - obs.obj_world
    rng = np.sqrt((ray * ray).sum(axis=1))  # np.linalg.norm's number, without its overhead
    cosv = np.abs((ray * obs.normal_world).sum(axis=1)) / np.maximum(rng, 1e-9)
    return noise.base_px * (1.0 + rng / noise.range_ref_m) / np.sqrt(np.maximum(cosv, noise.cos_min))


def tag_noise_blocks(obs: CornerObservations, H: np.ndarray, sig: np.ndarray,
                     noise: CornerNoise) -> np.ndarray:
    """Each tag's 8 x 8 pixel noise (T, 8, 8): the corners' own ``sig**2`` on the diagonal plus the
    shared scale term ``sigma_s^2 j j^T`` (module docstring).

    ``j`` follows from the position block of ``H``: the corners move with the scale as the IMU
    would move the other way, ``d(uv)/ds = -H_p (X - X_centre)``.
    """
    n_t = obs.n // 4
    X = obs.obj_world.reshape(n_t, 4, 3)
    dX = X - X.sum(axis=1, keepdims=True) / 4  # (T, 4, 3); np.mean's number, without its overhead
    Hp = H[:, P_SL].reshape(n_t, 4, 2, 3)
    j = -np.einsum("tcij,tcj->tci", Hp, dX).reshape(n_t, 8)
    img = obs.img_px.reshape(n_t, 4, 2)
    # mean edge length, px (np.linalg.norm and np.mean's numbers: sqrt of the summed squares, sum / 4)
    edge_vec = img[:, NEXT_CORNER] - img
    side = np.sqrt((edge_vec * edge_vec).sum(axis=2)).sum(axis=1) / 4
    margin = obs.margin if obs.margin is not None and len(obs.margin) == n_t else np.full(n_t, np.inf)
    edge = noise.edge_px * noise.edge_margin_ref / np.maximum(margin, 5.0)
    s2 = noise.scale_sigma**2 + (edge / np.maximum(side, 1.0)) ** 2
    blocks = s2[:, None, None] * j[:, :, None] * j[:, None, :]
    k8 = np.arange(8)
    blocks[:, k8, k8] += np.repeat(sig.reshape(n_t, 4) ** 2, 2, axis=1)
    if obs.map_sigma is not None and np.any(obs.map_sigma):
        # The map's own error (a surveyed map's sigmas): moving the tag by dX moves its corners as
        # moving the camera by -dX would, d(uv)/dX = -H_p; turning it by dtheta about its centre
        # moves corner c by -[X_c - X_centre]x dtheta, so d(uv)/dtheta = H_p [X_c - X_centre]x.
        Sk = np.zeros((n_t, 4, 3, 3))
        Sk[..., 0, 1], Sk[..., 0, 2], Sk[..., 1, 2] = -dX[..., 2], dX[..., 1], -dX[..., 0]
        Sk[..., 1, 0], Sk[..., 2, 0], Sk[..., 2, 1] = dX[..., 2], -dX[..., 1], dX[..., 0]
        J_rot = np.einsum("tcij,tcjk->tcik", Hp, Sk).reshape(n_t, 8, 3)
        J_pos = Hp.reshape(n_t, 8, 3)
        s_p = obs.map_sigma[:, None, :3] ** 2
        s_o = obs.map_sigma[:, None, 3:] ** 2
        blocks += np.einsum("tik,tjk->tij", J_pos * s_p, J_pos)
        blocks += np.einsum("tik,tjk->tij", J_rot * s_o, J_rot)
    return blocks


@dataclass(frozen=True)
class TagUpdate:
    """Outcome of one frame's tag update.

    Attributes
    ----------
    accepted : bool
    reason : str              "ok", "no_corners", "behind_camera", "gate", "all_tags_gated", "numerical"
    x, P                      posterior (the prior when rejected)
    n_tags, n_corners : int   used in the update (after per-tag gating)
    n_rejected_tags : int     tags dropped by the per-tag gate
    innovation_rms_px : float RMS of the prior pixel residual over the used corners
    mahalanobis : float       sqrt of the frame NIS (prior)
    gate : float              sqrt of the chi-square gate for the frame's dof
    y : numpy.ndarray (2N,)   prior residual, px
    iterations : int
    tag_nis : numpy.ndarray (T,)  per-tag NIS (8 dof) before the per-tag gate, of every tag in front
                              of the camera (``fusion.consistency``)
    used : numpy.ndarray (T,) bool or None  which of the observed tags the accepted update used
    """

    accepted: bool
    reason: str
    x: NominalState
    P: np.ndarray
    n_tags: int = 0
    n_corners: int = 0
    n_rejected_tags: int = 0
    innovation_rms_px: float = float("nan")
    mahalanobis: float = float("nan")
    gate: float = float("nan")
    y: np.ndarray | None = None
    iterations: int = 0
    tag_nis: np.ndarray | None = None
    used: np.ndarray | None = None


def tag_corner_update(
    x: NominalState,
    P: np.ndarray,
    obs: CornerObservations,
    camera: CameraCalibration,
    T_imu_cam: Pose,
    noise: CornerNoise,
    gate_probability: float = 0.9999,
    max_iterations: int = 3,
    iterate_threshold: float = 1e-3,
) -> TagUpdate:
    """Per-corner reprojection update with per-tag and per-frame chi-square gating.

    References
    ----------
    Bell & Cathey 1993 (iterated EKF as Gauss-Newton); Sola 2017 sec. 6 (error-state update).
    """
    if obs.n == 0:
        return TagUpdate(False, "no_corners", x, P)
    uv, H, p_cam = predict_corners(x, T_imu_cam, camera, obs.obj_world)
    n_all = obs.n // 4  # corners come in fours, tag after tag
    # A tag counts only if all its corners are well in front of the camera.
    keep = (p_cam[:, 2].reshape(n_all, 4) > 0.05).all(axis=1)  # (T,) per tag
    if not keep.any():
        return TagUpdate(False, "behind_camera", x, P)
    sig = corner_sigmas(x, T_imu_cam, obs, p_cam, noise)
    r_all = (obs.img_px - uv).reshape(-1)
    # Per-tag gate: each tag's 8 x 8 innovation covariance (rows u, v of its 4 corners), in one batch.
    front = np.flatnonzero(keep)
    Hb = H.reshape(n_all, 8, DIM)[front]
    Rb_all = tag_noise_blocks(obs, H, sig, noise)
    Sb = Hb @ P @ Hb.transpose(0, 2, 1) + Rb_all[front]
    rb = r_all.reshape(n_all, 8)[front]
    try:
        nis_b = np.einsum("ti,ti->t", rb, np.linalg.solve(Sb, rb[..., None])[..., 0])
    except np.linalg.LinAlgError:
        nis_b = np.full(len(front), np.inf)
    bad = nis_b > chi2_gate(8, gate_probability)
    n_rej = int(bad.sum())
    keep[front[bad]] = False
    if not keep.any():
        return TagUpdate(False, "all_tags_gated", x, P, n_rejected_tags=n_rej,
                         innovation_rms_px=float(np.sqrt(np.mean(r_all**2) * 2)), tag_nis=nis_b)
    corners = np.repeat(keep, 4)
    rows = np.repeat(keep, 8)
    H0, r0 = H[rows], r_all[rows]
    n_tags = int(keep.sum())
    Rb = Rb_all[keep]
    Rm = _block_diag(Rb)
    n_corners = 4 * n_tags
    rms = float(np.sqrt(np.sum(r0.reshape(-1, 2) ** 2, axis=1).sum() / n_corners))
    gate = chi2_gate(int(r0.size), gate_probability)
    try:
        # Only the information form (many rows) uses the inverse: the direct form factors S.
        Rm_inv = _block_diag_inverse(Rb) if r0.size > INFO_FORM_MIN_ROWS else None
        res = ekf_update(np.zeros(DIM), P, H0, r0, Rm, R_inv=Rm_inv)
    except np.linalg.LinAlgError:
        return TagUpdate(False, "numerical", x, P, n_tags, n_corners, n_rej, rms, tag_nis=nis_b)
    if res.nis > gate:
        return TagUpdate(False, "gate", x, P, n_tags, n_corners, n_rej, rms, res.mahalanobis,
                         float(np.sqrt(gate)), r0, tag_nis=nis_b)
    dx, P_post, it = res.x, res.P, 1
    # Iterated EKF: relinearise at the updated state while the correction keeps moving.
    obj_k = img_k = None
    while it < max_iterations and _norm(dx[:9]) > iterate_threshold:
        if obj_k is None:
            obj_k, img_k = obs.obj_world[corners], obs.img_px[corners]
        xi = inject(x, dx)
        uv_i, H_i, _ = predict_corners(xi, T_imu_cam, camera, obj_k)
        r_i = (img_k - uv_i).reshape(-1)
        d_i = difference(xi, x)
        try:
            res_i = ekf_update(np.zeros(DIM), P, H_i, r_i + H_i @ d_i, Rm, R_inv=Rm_inv)
        except np.linalg.LinAlgError:
            break
        step = np.linalg.norm(res_i.x[:9] - dx[:9])
        dx, P_post, it = res_i.x, res_i.P, it + 1
        if step < iterate_threshold:
            break
    x_post = inject(x, dx)
    P_post = reset_covariance(P_post, dx[TH_SL])
    return TagUpdate(True, "ok", x_post, P_post, n_tags, n_corners, n_rej, rms, res.mahalanobis,
                     float(np.sqrt(gate)), r0, it, nis_b, used=keep)


def _norm(v: np.ndarray) -> float:
    """``np.linalg.norm`` of a 1-D float vector (the same number: sqrt of its dot with itself)."""
    return math.sqrt(v.dot(v))


def _block_diag(blocks: np.ndarray) -> np.ndarray:
    """The dense (8T, 8T) block-diagonal matrix of ``blocks`` (T, 8, 8), in one assignment."""
    n = blocks.shape[0]
    out = np.zeros((n, 8, n, 8))
    i = np.arange(n)
    out[i, :, i, :] = blocks
    return out.reshape(8 * n, 8 * n)


def _block_diag_inverse(blocks: np.ndarray) -> np.ndarray:
    """The inverse of the block-diagonal matrix of ``blocks`` (T, 8, 8), as a dense (8T, 8T)."""
    return _block_diag(np.linalg.inv(blocks))


def tag_pose_update(
    x: NominalState,
    P: np.ndarray,
    T_world_cam_meas: Pose,
    cov_cam: np.ndarray,
    T_imu_cam: Pose,
    gate_probability: float = 0.9999,
    n_tags: int = 0,
) -> TagUpdate:
    """Update with a PnP camera pose and its covariance (``TagPoseResult.cov_cam``: [dtheta cam, p world]).

    Residual: ``[log(R_world_cam_est^T R_world_cam_meas), p_meas - p_est]``; with
    ``R_world_cam = R_world_imu exp(dtheta) R_imu_cam`` the attitude block is ``R_imu_cam^T`` and
    the camera position ``p_world_imu + R_world_imu t_imu_cam`` gives ``-R_world_imu [t]x``.
    """
    R_wi = x.R_world_imu
    R_wc = R_wi @ T_imu_cam.R
    p_wc = x.p_world_imu + R_wi @ T_imu_cam.t
    r = np.concatenate([log_so3(R_wc.T @ T_world_cam_meas.R), T_world_cam_meas.t - p_wc])
    H = np.zeros((6, DIM))
    H[0:3, TH_SL] = T_imu_cam.R.T
    H[3:6, P_SL] = np.eye(3)
    H[3:6, TH_SL] = -R_wi @ skew(T_imu_cam.t)
    gate = chi2_gate(6, gate_probability)
    try:
        res = ekf_update(np.zeros(DIM), P, H, r, cov_cam)
    except np.linalg.LinAlgError:
        return TagUpdate(False, "numerical", x, P, n_tags)
    if res.nis > gate:
        return TagUpdate(False, "gate", x, P, n_tags, 4 * n_tags, 0, float("nan"), res.mahalanobis,
                         float(np.sqrt(gate)), r)
    x_post = inject(x, res.x)
    return TagUpdate(True, "ok", x_post, reset_covariance(res.P, res.x[TH_SL]), n_tags, 4 * n_tags, 0,
                     float("nan"), res.mahalanobis, float(np.sqrt(gate)), r, 1)
