"""One camera pose from every tag seen in a frame: a single PnP over all their corners.

``estimate_camera_pose`` solves for ``T_cam_world`` from the (id-matched) tag
corners and the tag map, with OpenCV's distortion model handling undistortion:
- two or more tags: SQPnP (globally optimal, any point layout), then
  Levenberg-Marquardt refinement;
- three or more tags that do not agree (the joint solution misses their corners by pixels): the
  one tag without which the others agree (a false decode of a mapped id, common with the small
  families such as tag16h5, or a tag moved since the survey) is left out and the pose solved again;
- one tag: IPPE-square gives the two solutions of a planar square; the one with
  the lower reprojection error wins, and their error ratio says how ambiguous
  the choice was (a tag seen nearly face-on flips between them). A ratio alone does not
  resolve a far tag: both solutions can fit within the pixel noise, with the wrong one a
  metre off (``TagPoseResult.resolved``).

The covariance is the Gauss-Newton one, ``sigma_px^2 (J^T J)^-1``, from the
reprojection Jacobian at the solution.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from calibration_store.schema import CameraCalibration, TagMap
from core.geometry import Pose, skew
from fusion.detect import Detection
from fusion.ekf import spd_inverse
from fusion.tag_geometry import tag_geometry

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TagPoseResult:
    """A tag-based camera pose.

    Attributes
    ----------
    T_world_cam : Pose
    tag_ids : tuple[int, ...]
        Tags used (seen and in the map).
    reproj_rms_px : float
        RMS reprojection error over all used corners, px.
    cov_cam : numpy.ndarray (6, 6)
        Covariance of the pose error [dtheta, dp] of ``T_world_cam``, rotation
        on the right (camera frame, rad) and position in world (m), for
        ``sigma_px`` pixel noise.
    ambiguity : float
        For a single tag: error(best) / error(second) of IPPE's two solutions
        (near 1: ambiguous). 0 for multi-tag solutions.
    alt_reproj_rms_px : float
        For a single tag: the reprojection RMS of IPPE's other solution, px (inf when there is
        none, and for multi-tag solutions).
    alt_T_world_cam : Pose or None
        For a single tag: IPPE's other solution (None when there is none, and for multi-tag
        solutions): a prediction may tell the two apart where the pixels cannot.
    rejected_ids : tuple[int, ...]
        Mapped tags seen but left out as outliers of the joint solution.
    residuals_px : numpy.ndarray (4 n, 2) or None
        The used corners' residuals, detected minus projected, px (``tag_ids``' order).
    """

    T_world_cam: Pose
    tag_ids: tuple[int, ...]
    reproj_rms_px: float
    cov_cam: np.ndarray
    ambiguity: float = 0.0
    rejected_ids: tuple[int, ...] = ()
    residuals_px: np.ndarray | None = None
    alt_reproj_rms_px: float = math.inf
    alt_T_world_cam: Pose | None = None

    @property
    def n_tags(self) -> int:
        return len(self.tag_ids)

    def resolved(self, max_ambiguity: float, sigma_px: float, probability: float) -> bool:
        """True for several tags, or for one whose IPPE choice is safe: the error ratio at most
        ``max_ambiguity``, and the other solution's misfit beyond what ``sigma_px`` of corner
        noise explains at ``probability`` (its 8 residuals less 6 dof: chi-square with 2 dof,
        whose quantile is ``-2 ln(1 - p)``).

        The ratio alone is not enough: on the simulated turbid recordings about 10 % of the single
        tags with a ratio below 0.3 chose the wrong solution (20 cm to 2.5 m off), nearly all of
        them far tags whose two solutions both fit within 0.3 px; with the other solution at
        least 0.4 px off, 0-1 of 180-470 a recording were."""
        if self.n_tags != 1:
            return self.n_tags > 1
        if self.ambiguity > max_ambiguity:
            return False
        return 8.0 * self.alt_reproj_rms_px**2 >= sigma_px**2 * -2.0 * math.log1p(-probability)

    @property
    def position_sigma_m(self) -> np.ndarray:
        return np.sqrt(np.clip(np.diag(self.cov_cam)[3:], 0.0, None))


def _correspondences(
    detections: Sequence[Detection], tagmap: TagMap
) -> tuple[np.ndarray, np.ndarray, tuple[int, ...]]:
    geometry = tag_geometry(tagmap)
    obj, img, ids = [], [], []
    for d in detections:
        g = geometry.get(d.id)
        if g is None:
            continue
        obj.append(g[0])
        img.append(d.corners_px)
        ids.append(d.id)
    if not ids:
        return np.zeros((0, 3)), np.zeros((0, 2)), ()
    return np.concatenate(obj), np.concatenate(img), tuple(ids)


def _project(obj, img, rvec, tvec, camera: CameraCalibration) -> tuple[float, np.ndarray, np.ndarray]:
    """(reprojection RMS px, d(uv) / d(rvec, tvec, ...) of the projection, the residuals detected
    minus projected (N, 2)), from one projection: the outlier check and the covariance share it
    when no tag is dropped."""
    proj, J = cv2.projectPoints(obj, rvec, tvec, camera.K, camera.dist)
    d = img - proj.reshape(-1, 2)
    return _rms_of_residuals(d), J, d


def _rms_of(proj: np.ndarray, img: np.ndarray) -> float:
    return _rms_of_residuals(proj.reshape(-1, 2) - img)


def _rms_of_residuals(d: np.ndarray) -> float:
    # np.mean's number (the sum over the count) without its overhead: this runs at every frame
    return float(np.sqrt((d * d).sum(axis=1).sum() / d.shape[0]))


def _fit(obj, img, rvec, tvec, camera: CameraCalibration, sigma_px: float,
         projection: tuple[float, np.ndarray, np.ndarray] | None = None
         ) -> tuple[float, np.ndarray, np.ndarray]:
    """(reprojection RMS px, covariance of [dtheta (cam frame), p_world_cam] from the reprojection
    Jacobian, the residuals), from one projection (``projection``: ``_project``'s at this
    solution, when made)."""
    rms, J, res = projection if projection is not None else _project(obj, img, rvec, tvec, camera)
    J = J[:, :6]  # d(uv) / d(rvec, tvec) of T_cam_world
    JtJ = J.T @ J
    try:
        cov_rt = sigma_px**2 * spd_inverse(JtJ)
    except np.linalg.LinAlgError:  # a degenerate view: no information on some direction
        return rms, np.eye(6) * 1e6, res
    # Map (rvec, tvec) of T_cam_world to (dtheta_cam, p_world_cam) of T_world_cam. With the left
    # Jacobian Jl of SO(3), R_cw(r + dr) = exp(Jl dr) R_cw(r), so R_world_cam gains exp(-Jl dr) on
    # the right (dtheta = -Jl dr) and p_world_cam = -R_cw^T t moves by -R_wc [t]x Jl dr - R_wc dt.
    r = rvec.ravel()
    R_wc = cv2.Rodrigues(r)[0].T
    Jl = left_jacobian(r)
    A = np.zeros((6, 6))
    A[:3, :3] = -Jl
    A[3:, :3] = -R_wc @ skew(tvec.ravel()) @ Jl
    A[3:, 3:] = -R_wc
    return rms, A @ cov_rt @ A.T, res


def left_jacobian(r: np.ndarray) -> np.ndarray:
    """Left Jacobian of SO(3) at rotation vector ``r``: ``Exp(r + dr) ~ Exp(Jl dr) Exp(r)``."""
    theta = float(np.linalg.norm(r))
    K = skew(r)
    if theta < 1e-6:
        return np.eye(3) + 0.5 * K
    return (np.eye(3) + (1.0 - np.cos(theta)) / theta**2 * K
            + (theta - np.sin(theta)) / theta**3 * (K @ K))


def _rms(obj, img, rvec, tvec, camera: CameraCalibration) -> float:
    proj, _ = cv2.projectPoints(obj, rvec, tvec, camera.K, camera.dist)
    return _rms_of(proj, img)


def _solve(obj, img, camera: CameraCalibration):
    ok, rvec, tvec = cv2.solvePnP(obj, img, camera.K, camera.dist, flags=cv2.SOLVEPNP_SQPNP)
    if not ok:
        return None
    return cv2.solvePnPRefineLM(obj, img, camera.K, camera.dist, rvec, tvec)


def _outlier_tag(obj, img, n_tags: int, camera: CameraCalibration, outlier_px: float) -> int | None:
    """The tag without which the others agree (RMS within ``outlier_px``), when the joint solution
    does not: leave-one-out, since a least-squares fit spreads one bad tag's error over all."""
    best, best_rms = None, outlier_px
    for k in range(n_tags):
        keep = np.ones(4 * n_tags, bool)
        keep[4 * k:4 * k + 4] = False
        sol = _solve(obj[keep], img[keep], camera)
        if sol is None:
            continue
        rms = _rms(obj[keep], img[keep], *sol, camera)
        if rms < best_rms:
            best, best_rms = k, rms
    return best


def estimate_camera_pose(
    detections: Sequence[Detection],
    tagmap: TagMap,
    camera: CameraCalibration,
    *,
    sigma_px: float = 1.0,
    outlier_px: float = 4.0,
) -> TagPoseResult | None:
    """``T_world_cam`` from all mapped tags in ``detections``, or None if none are mapped.

    With three or more tags whose joint solution misses their corners by more than ``outlier_px``
    RMS, the one tag without which the others agree within ``outlier_px`` is dropped and the pose
    solved again, one tag at a time while three are left; the dropped ids are in ``rejected_ids``.
    """
    obj, img, ids = _correspondences(detections, tagmap)
    if not ids:
        return None
    rejected: list[int] = []
    ambiguity, alt_rms, alt_pose = 0.0, math.inf, None
    projection = None  # the joint solution's (RMS, Jacobian), when the outlier check made it
    if len(ids) == 1:
        # IPPE-square needs the tag's own frame: solve there, then move to world.
        tag = tagmap.by_id()[ids[0]]
        n, rvecs, tvecs, errs = cv2.solvePnPGeneric(
            tag.corners_local(), img, camera.K, camera.dist, flags=cv2.SOLVEPNP_IPPE_SQUARE
        )
        if n == 0:
            return None
        errs = np.asarray(errs).ravel()
        order = np.argsort(errs)
        best = order[0]
        if n > 1:
            alt_rms = float(errs[order[1]])
            ambiguity = float(errs[best] / max(alt_rms, 1e-12))
            alt = Pose(cv2.Rodrigues(rvecs[order[1]])[0], tvecs[order[1]].ravel())
            alt_pose = (alt @ tag.T_world_tag.inverse()).inverse()
        T_cam_tag = Pose(cv2.Rodrigues(rvecs[best])[0], tvecs[best].ravel())
        T_cam_world = T_cam_tag @ tag.T_world_tag.inverse()
        rvec = cv2.Rodrigues(T_cam_world.R)[0]
        tvec = T_cam_world.t.reshape(3, 1)
    else:
        while True:
            sol = _solve(obj, img, camera)
            if sol is None:
                return None
            rvec, tvec = sol
            bad = projection = None
            if len(ids) >= 3:
                projection = _project(obj, img, rvec, tvec, camera)
                if projection[0] > outlier_px:
                    bad = _outlier_tag(obj, img, len(ids), camera, outlier_px)
            if bad is None:
                break
            rejected.append(ids[bad])
            keep = np.ones(len(ids) * 4, bool)
            keep[4 * bad:4 * bad + 4] = False
            obj, img, ids = obj[keep], img[keep], ids[:bad] + ids[bad + 1:]
        if rejected:
            log.debug("tags %s left out of the pose: their corners miss the others' solution", rejected)
    R_cw = cv2.Rodrigues(rvec)[0]
    t_cw = tvec.ravel()
    if np.all((R_cw @ obj.T)[2] + t_cw[2] <= 0):
        return None  # every point behind the camera: a degenerate solution
    rms, cov, residuals = _fit(obj, img, rvec, tvec, camera, sigma_px, projection)
    return TagPoseResult(T_world_cam=Pose(R_cw, t_cw).inverse(), tag_ids=ids, reproj_rms_px=rms,
                         cov_cam=cov, ambiguity=ambiguity, rejected_ids=tuple(rejected),
                         residuals_px=residuals, alt_reproj_rms_px=alt_rms, alt_T_world_cam=alt_pose)
