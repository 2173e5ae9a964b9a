"""Tag-field survey: a bundle adjustment of camera poses and tag poses over a recording's tag corners.

Input is plain data (``SurveyFrame``: a time, the detected tags' corners, and the BNO055's up
direction in the camera frame when the recording has an IMU), so this module knows nothing of
MCAP or drivers; ``app/commands/survey.py`` reads the recording.

Model. Each selected frame ``i`` has a camera pose ``T_world_cam_i``; each tag ``j`` a pose
``T_world_tag_j``. A corner ``c`` (tag frame, DESIGN.md order) of tag ``j`` seen in frame ``i``
projects to ``pi(T_world_cam_i^-1 T_world_tag_j c)`` through the OpenCV plumb_bob model; its
residual against the detected pixel is divided by the corner's sigma (a global pixel sigma,
estimated from the data, inflated with range and viewing angle as ``fusion.update_tags`` does).
Rotations are perturbed on the right (``R = R0 exp(w)``), positions additively in world.

Gauge. With anchors, the anchor tags are held at their mapped pose and every other tag is free
(mapped tags start from the map). Without anchors, every mapped tag gets a prior at its mapped
pose with a tape measure's sigma (3 cm, 2 deg): the world stays the hand-measured map's on
average, where one hand-measured tag held fixed would carry its own error to the whole map
(3 deg is 16 cm at 3 m).

Gravity. Where frames have the IMU's up direction, a prior ``R_world_cam^T R_grav_world^T e_z ~
up_cam`` ties every camera's tilt to one common vertical. ``R_grav_world`` (2 parameters: the
tilt of the map's world against gravity) is estimated too, so gravity stiffens the relative
tilts of the map (a floor against a wall, a long field) without fighting the anchors' gauge, and
the report says how far the anchors' world is from level.

Solver: Levenberg-Marquardt on the Huber cost (iteratively reweighted), each step solved through
the Schur complement on the tags (the cameras' 6 x 6 blocks eliminated), the sparse Jacobian by
finite differences with one perturbation per parameter slot (14 evaluations). scipy's sparse
``least_squares`` (trf/lsmr) was measured first and did not converge in time; see the README.
The 1-sigma of each tag comes from the Gauss-Newton covariance at the solution (the reduced tag
system inverted), scaled by the a posteriori variance factor and by the correlation of nearby
frames' residuals, plus a floor for what pixel statistics cannot see (``SurveyOptions``).

References
----------
Triggs, McLauchlan, Hartley, Fitzgibbon 2000, "Bundle adjustment - a modern synthesis"
(sec. 6.1 the Schur complement, sec. 9 gauge freedom); TagSLAM (Pfrommer & Daniilidis 2019).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np
import scipy.sparse as sp
from scipy.stats import chi2
from threadpoolctl import threadpool_limits

from calibration_store.schema import CameraCalibration, Tag, TagMap
from core.geometry import Pose, log_so3, rotation_angle
from fusion.tag_pose import estimate_camera_pose
from fusion.update_tags import CornerNoise

log = logging.getLogger(__name__)

Progress = Callable[[str, int, int], None]  # (stage, done, total)


class SurveyError(ValueError):
    """The survey cannot run on this input (no anchor seen, no mapped tag, unknown anchor...)."""


@dataclass(frozen=True)
class SurveyFrame:
    """One camera frame's tag corners.

    Attributes
    ----------
    t_ns : int
        Exposure time, ns.
    tags : dict[int, numpy.ndarray (4, 2)]
        Tag id -> TL, TR, BR, BL corners, px (OpenCV convention).
    up_cam : numpy.ndarray (3,) or None
        Unit vector "up" (against gravity) in the camera frame, from the IMU; None without one.
    """

    t_ns: int
    tags: dict[int, np.ndarray]
    up_cam: np.ndarray | None = None


@dataclass(frozen=True)
class SurveyOptions:
    """Settings of the survey (units in the names)."""

    # Frames in the adjustment (evenly spread over those with 2+ tags): on the survey scenario 450
    # gave the same tag errors as 900 (0.64 mm, 0.10 deg RMS) at a quarter of the solve time.
    max_frames: int = 450
    min_tags_per_frame: int = 2  # a frame with one tag says nothing of the map
    min_views: int = 6  # a tag seen in fewer selected frames is refused
    corner_noise: CornerNoise = field(default_factory=CornerNoise)
    huber_sigmas: float = 3.0  # the robust loss turns linear past this many sigmas
    gravity_sigma_rad: float = math.radians(1.0)  # one frame's up vector (BNO055 fused gravity)
    prior_sigma_position_m: float = 0.03  # the map's own accuracy, used only without anchors
    prior_sigma_orientation_rad: float = math.radians(2.0)
    inconsistent_rms_sigmas: float = 3.0  # refused past this many times the median tag's residual RMS
    # What the pixel statistics cannot see (the camera model's and the print's errors, corner biases
    # shared by nearby views), added in quadrature to each tag's 1-sigma. On the survey scenario
    # the formal sigma alone was 5-10 times smaller than the true error (NEES ~175 against 6).
    sigma_floor_position_m: float = 0.0003
    sigma_floor_orientation_rad: float = math.radians(0.05)
    moved_position_m: float = 0.01  # a tag further than this from its mapped pose has moved ...
    moved_orientation_rad: float = math.radians(1.0)  # ... or turned by more than this
    max_iterations: int = 30  # of Levenberg-Marquardt, per pass
    rel_tolerance: float = 1e-7  # stop when an iteration lowers the cost by less than this fraction

    def __post_init__(self) -> None:
        if self.max_frames < 2 or self.min_views < 2 or self.min_tags_per_frame < 2:
            raise ValueError("max_frames, min_views and min_tags_per_frame must be >= 2")
        for name in ("huber_sigmas", "gravity_sigma_rad", "prior_sigma_position_m",
                     "prior_sigma_orientation_rad", "inconsistent_rms_sigmas"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0")


@dataclass
class SurveyResult:
    """What a survey produced.

    Attributes
    ----------
    tagmap : TagMap
        The surveyed map (with per-tag sigmas), plus mapped tags it could not survey, unchanged.
    report : dict
        JSON-ready: per-tag observations, viewing-angle spread, residuals, moves, refusals.
    covariance : dict[int, numpy.ndarray (6, 6)]
        Per surveyed tag, the covariance of [rotation about world x, y, z (rad), position (m)].
    """

    tagmap: TagMap
    report: dict
    covariance: dict[int, np.ndarray]


# -- small vectorised geometry -------------------------------------------------------------------


def _exp_many(w: np.ndarray) -> np.ndarray:
    """Rodrigues for (N, 3) rotation vectors -> (N, 3, 3)."""
    t2 = np.einsum("ni,ni->n", w, w)
    t = np.sqrt(t2)
    small = t2 < 1e-16
    ts = np.where(small, 1.0, t)
    a = np.where(small, 1.0 - t2 / 6.0, np.sin(ts) / ts)
    b = np.where(small, 0.5 - t2 / 24.0, (1.0 - np.cos(ts)) / np.where(small, 1.0, t2))
    K = np.zeros((len(w), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -w[:, 2], w[:, 1], -w[:, 0]
    K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = w[:, 2], -w[:, 1], w[:, 0]
    return np.eye(3) + a[:, None, None] * K + b[:, None, None] * (K @ K)


def _project(camera: CameraCalibration, p_cam: np.ndarray) -> np.ndarray:
    """OpenCV plumb_bob (4, 5 or 8 coefficients) projection of (..., 3) camera points -> (..., 2) px."""
    z = np.maximum(p_cam[..., 2], 1e-3)  # a point behind the camera gets a large residual, not a NaN
    x, y = p_cam[..., 0] / z, p_cam[..., 1] / z
    d = np.zeros(8)
    d[: len(camera.dist)] = camera.dist
    k1, k2, p1, p2, k3, k4, k5, k6 = d
    r2 = x * x + y * y
    radial = (1 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1 + r2 * (k4 + r2 * (k5 + r2 * k6)))
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    K = camera.K
    return np.stack([K[0, 0] * xd + K[0, 1] * yd + K[0, 2], K[1, 1] * yd + K[1, 2]], axis=-1)


def _corners_local(size: float) -> np.ndarray:
    h = size / 2.0
    return np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])


def _tag_in_cam(corners_px: np.ndarray, size: float, camera: CameraCalibration) -> Pose | None:
    """``T_cam_tag`` of one tag from its corners (IPPE-square, the lower-error of its two solutions)."""
    n, rvecs, tvecs, errs = cv2.solvePnPGeneric(_corners_local(size), np.asarray(corners_px, float),
                                                camera.K, camera.dist, flags=cv2.SOLVEPNP_IPPE_SQUARE)
    if n == 0:
        return None
    best = int(np.argmin(np.asarray(errs).ravel()))
    return Pose(cv2.Rodrigues(rvecs[best])[0], tvecs[best].ravel())


# -- the problem ----------------------------------------------------------------------------------


class _Problem:
    """Parameters, residuals and Jacobian sparsity of one adjustment."""

    def __init__(self, camera: CameraCalibration, cams0: list[Pose], tags0: list[Pose], sizes: np.ndarray,
                 free_tag: np.ndarray, obs_cam: np.ndarray, obs_tag: np.ndarray, obs_px: np.ndarray,
                 up_cam: list[np.ndarray | None], prior_tag: np.ndarray | None,
                 opt: SurveyOptions):
        self.camera = camera
        self.opt = opt
        self.nc = len(cams0)
        self.R_cam0 = np.array([c.R for c in cams0])
        self.p_cam0 = np.array([c.t for c in cams0])
        self.R_tag0 = np.array([t.R for t in tags0])
        self.p_tag0 = np.array([t.t for t in tags0])
        self.free_tag = free_tag
        self.tag_col = np.full(len(tags0), -1)
        self.tag_col[free_tag] = np.arange(int(free_tag.sum()))
        self.nt = int(free_tag.sum())
        self.obs_cam, self.obs_tag, self.obs_px = obs_cam, obs_tag, obs_px
        self.local = np.array([_corners_local(s) for s in sizes])[obs_tag]  # (K, 4, 3)
        self.grav_frames = np.array([i for i, u in enumerate(up_cam) if u is not None], dtype=int)
        self.grav_up = (np.array([up_cam[i] for i in self.grav_frames]) if len(self.grav_frames)
                        else np.zeros((0, 3)))
        self.n_tilt = 2 if len(self.grav_frames) else 0
        self.prior_tags = (np.flatnonzero(prior_tag & free_tag) if prior_tag is not None
                           else np.zeros(0, dtype=int))
        self.n_params = 6 * self.nc + 6 * self.nt + self.n_tilt
        self.corner_sigma = np.ones((len(obs_cam), 4))

    # parameters -> poses
    def unpack(self, x: np.ndarray):
        c = x[: 6 * self.nc].reshape(-1, 6)
        t = x[6 * self.nc: 6 * (self.nc + self.nt)].reshape(-1, 6)
        R_cam = self.R_cam0 @ _exp_many(c[:, :3])
        p_cam = self.p_cam0 + c[:, 3:]
        R_tag = self.R_tag0.copy()
        p_tag = self.p_tag0.copy()
        if self.nt:
            R_tag[self.free_tag] = self.R_tag0[self.free_tag] @ _exp_many(t[:, :3])
            p_tag[self.free_tag] = self.p_tag0[self.free_tag] + t[:, 3:]
        tilt = np.zeros(3)
        if self.n_tilt:
            tilt[:2] = x[-2:]
        return R_cam, p_cam, R_tag, p_tag, tilt

    def reprojection(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(predicted - measured) px (K, 4, 2), and the corners in the camera frame (K, 4, 3)."""
        R_cam, p_cam, R_tag, p_tag, _ = self.unpack(x)
        oc, ot = self.obs_cam, self.obs_tag
        X = self.local @ R_tag[ot].transpose(0, 2, 1) + p_tag[ot][:, None, :]
        Xc = (X - p_cam[oc][:, None, :]) @ R_cam[oc]  # rows: R^T (X - p)
        return _project(self.camera, Xc) - self.obs_px, Xc

    def residuals(self, x: np.ndarray) -> np.ndarray:
        r, _ = self.reprojection(x)
        parts = [(r / self.corner_sigma[..., None]).ravel()]
        R_cam, _, _, _, tilt = self.unpack(x)
        if self.n_tilt:
            up_world = _exp_many(tilt[None])[0].T @ np.array([0.0, 0.0, 1.0])  # R_grav_world^T e_z
            pred = up_world @ R_cam[self.grav_frames]  # rows: R_world_cam^T up_world
            parts.append(((pred - self.grav_up) / self.opt.gravity_sigma_rad).ravel())
        if len(self.prior_tags):
            t = x[6 * self.nc: 6 * (self.nc + self.nt)].reshape(-1, 6)[self.tag_col[self.prior_tags]]
            parts.append(np.concatenate([t[:, :3] / self.opt.prior_sigma_orientation_rad,
                                         t[:, 3:] / self.opt.prior_sigma_position_m], axis=1).ravel())
        return np.concatenate(parts)

    def _pattern(self) -> None:
        """Which camera / free tag each residual row depends on (-1: none), for the Jacobian."""
        k = len(self.obs_cam)
        g = len(self.grav_frames)
        n_prior = 6 * len(self.prior_tags)
        self.n_rows = 8 * k + 3 * g + n_prior
        self.row_cam = np.concatenate([np.repeat(self.obs_cam, 8), np.repeat(self.grav_frames, 3),
                                       np.full(n_prior, -1)]).astype(int)
        tag_of_obs = self.tag_col[self.obs_tag]
        self.row_tag = np.concatenate([np.repeat(tag_of_obs, 8), np.full(3 * g, -1),
                                       np.repeat(self.tag_col[self.prior_tags], 6)]).astype(int)
        self.grav_rows = np.arange(8 * k, 8 * k + 3 * g)

    def jacobian(self, x: np.ndarray, f0: np.ndarray, step: float = 1e-6) -> sp.csr_matrix:
        """Sparse d residuals / d x by forward differences, 14 evaluations in all: a row depends on
        one camera and at most one tag, so the j-th parameter of every camera (or of every tag) is
        perturbed at once (the column colouring of Curtis, Powell and Reid 1974)."""
        if not hasattr(self, "row_cam"):
            self._pattern()
        rows, cols, vals = [], [], []
        rc = np.flatnonzero(self.row_cam >= 0)
        rt = np.flatnonzero(self.row_tag >= 0)
        for j in range(6):
            dx = np.zeros_like(x)
            dx[j: 6 * self.nc: 6] = step
            d = (self.residuals(x + dx) - f0) / step
            rows.append(rc)
            cols.append(6 * self.row_cam[rc] + j)
            vals.append(d[rc])
            if self.nt:
                dx = np.zeros_like(x)
                dx[6 * self.nc + j: 6 * (self.nc + self.nt): 6] = step
                d = (self.residuals(x + dx) - f0) / step
                rows.append(rt)
                cols.append(6 * self.nc + 6 * self.row_tag[rt] + j)
                vals.append(d[rt])
        for j in range(self.n_tilt):
            dx = np.zeros_like(x)
            dx[self.n_params - self.n_tilt + j] = step
            d = (self.residuals(x + dx) - f0) / step
            rows.append(self.grav_rows)
            cols.append(np.full(len(self.grav_rows), self.n_params - self.n_tilt + j))
            vals.append(d[self.grav_rows])
        return sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                             shape=(self.n_rows, self.n_params))

    def update_corner_sigma(self, x: np.ndarray, sigma_px: float) -> None:
        """Per-corner sigma: ``sigma_px`` inflated with range and viewing angle (``CornerNoise``)."""
        R_cam, p_cam, R_tag, p_tag, _ = self.unpack(x)
        oc, ot = self.obs_cam, self.obs_tag
        ray = p_cam[oc] - p_tag[ot]
        rng = np.linalg.norm(ray, axis=1)
        cosv = np.abs(np.einsum("ki,ki->k", ray, R_tag[ot][:, :, 2])) / np.maximum(rng, 1e-9)
        n = self.opt.corner_noise
        s = sigma_px * (1.0 + rng / n.range_ref_m) / np.sqrt(np.maximum(cosv, n.cos_min))
        self.corner_sigma = np.repeat(s[:, None], 4, axis=1)


# -- the survey ------------------------------------------------------------------------------------


def survey(frames: Sequence[SurveyFrame], prior: TagMap, camera: CameraCalibration, *,
           anchors: Sequence[int] | None = None, options: SurveyOptions | None = None,
           progress: Progress | None = None) -> SurveyResult:
    """Survey the tag field seen in ``frames``.

    Parameters
    ----------
    frames : sequence of SurveyFrame
        In time order.
    prior : TagMap
        The map in force (the recording's ``/tagmap``): anchors keep its poses, the other mapped
        tags start from them.
    camera : CameraCalibration
        Intrinsics of the frames.
    anchors : sequence of int or None
        Ids of mapped tags held fixed (the gauge). None or empty: the mapped poses are a soft
        prior (see the module docstring).
    progress : callable or None
        ``progress(stage, done, total)`` while it works.

    Raises
    ------
    SurveyError
        An anchor is not in the map or never seen, or no mapped tag is seen at all.
    """
    # One BLAS thread: the reduced systems are small, and on a loaded machine OpenBLAS's threads
    # made a 128 x 128 solve 50 times slower (34-90 ms against 0.7 ms, measured).
    with threadpool_limits(1):
        return _survey(frames, prior, camera, anchors, options or SurveyOptions(), progress)


def _survey(frames, prior: TagMap, camera: CameraCalibration, anchors, opt: SurveyOptions,
            progress) -> SurveyResult:
    wall0 = time.perf_counter()
    prior_by_id = prior.by_id()
    anchors = check_anchors(prior, anchors)
    seen_count: dict[int, int] = {}
    for f in frames:
        for tid in f.tags:
            seen_count[tid] = seen_count.get(tid, 0) + 1
    for a in anchors:
        if a not in seen_count:
            raise SurveyError(f"anchor tag {a} is never seen in the recording: it cannot fix the map")
    if not any(t in prior_by_id for t in seen_count):
        raise SurveyError("no tag of the recording's tag map is seen: nothing ties the survey to the world")
    default_size = float(np.median([t.size for t in prior.tags]))
    refused: dict[int, str] = {}

    # 1. initial poses: cameras by PnP on the tags known so far, new tags from the frame that
    #    first connects them (their first observation next to known tags).
    known: dict[int, Pose] = {t.id: t.T_world_tag for t in prior.tags}
    sizes = {t.id: t.size for t in prior.tags}
    cam0: list[Pose | None] = [None] * len(frames)
    failed: set[int] = set()
    changed = True
    while changed:  # a pass per ring of tags away from the map
        changed = False
        for i, f in enumerate(frames):
            if i in failed or all(t in known for t in f.tags):
                continue
            usable = [t for t in f.tags if t in known]
            if not usable:
                continue
            if cam0[i] is None:
                cam0[i] = _camera_from_tags(f, usable, known, sizes, camera)
                if cam0[i] is None:
                    failed.add(i)
                    continue
            for tid, px in f.tags.items():
                if tid in known:
                    continue
                T_cam_tag = _tag_in_cam(px, sizes.get(tid, default_size), camera)
                if T_cam_tag is None:
                    continue
                known[tid] = cam0[i] @ T_cam_tag
                sizes.setdefault(tid, default_size)
                changed = True
    for tid in seen_count:
        if tid not in known:
            refused[tid] = "never seen together with a tag tied to the map"

    # 2. frame selection: frames with 2+ initialised tags, evenly spread, topped up for rare tags;
    #    their cameras start from a PnP on the initial map
    eligible = [i for i, f in enumerate(frames) if i not in failed
                and sum(t in known for t in f.tags) >= opt.min_tags_per_frame]
    selected = []
    for n, i in enumerate(_select_frames(frames, eligible, opt)):
        if cam0[i] is None:
            cam0[i] = _camera_from_tags(frames[i], [t for t in frames[i].tags if t in known], known,
                                        sizes, camera)
        if cam0[i] is not None:
            selected.append(i)
        if progress and n % 20 == 0:
            progress("initialise cameras", n, len(eligible))
    views: dict[int, int] = {}
    for i in selected:
        for tid in frames[i].tags:
            if tid in known:
                views[tid] = views.get(tid, 0) + 1
    for tid in sorted(known):
        if tid in seen_count and views.get(tid, 0) < opt.min_views and tid not in anchors:
            refused.setdefault(tid, f"too few views: {views.get(tid, 0)} frames with another tag "
                                    f"(needs {opt.min_views})")
    if not selected:
        raise SurveyError(f"no frame shows {opt.min_tags_per_frame} or more tags: nothing to adjust")

    # 3. adjust; refuse the tags whose residuals stay inconsistent, and adjust again without them
    solved = None
    before = None
    for _round in range(4):
        in_ba = sorted(t for t in known if t in views and t not in refused)
        if not any(t in prior_by_id for t in in_ba):
            raise SurveyError("every mapped tag seen was refused: nothing ties the survey to the world")
        solved = _adjust(frames, selected, cam0, known, sizes, in_ba, prior_by_id, anchors, camera, opt,
                         progress)
        if before is None:
            before = solved["before"]
        worst = _inconsistent(solved, opt)
        worst = [t for t in worst if t not in anchors]
        if not worst:
            break
        for tid, rms in worst:
            refused[tid] = (f"inconsistent: its corner residuals are {rms:.1f} x the median tag's "
                            f"(limit {opt.inconsistent_rms_sigmas:g}); moved during the recording?")
        log.info("survey: refusing tag(s) %s as inconsistent, adjusting again", [t for t, _ in worst])
    report_tags, tagmap, cov = _results(frames, selected, solved, prior, prior_by_id, anchors, refused,
                                        seen_count, views, sizes, default_size, opt)
    report = {
        "anchors": anchors,
        "gauge": ("anchors held at their mapped pose" if anchors else
                  f"soft prior on every mapped tag ({opt.prior_sigma_position_m * 100:g} cm, "
                  f"{math.degrees(opt.prior_sigma_orientation_rad):g} deg): no anchor given"),
        "frames_total": len(frames),
        "frames_with_tags": sum(1 for f in frames if f.tags),
        "frames_adjusted": len(selected),
        "imu_gravity_frames": int(len(solved["problem"].grav_frames)),
        "sigma_px": solved["sigma_px"],
        "variance_factor": solved["variance_factor"],
        "frame_correlation": solved["frame_correlation"],
        "covariance_inflation": solved["covariance_inflation"],
        "reprojection_rms_px_before": before,
        "reprojection_rms_px_after": solved["rms_after"],
        "world_tilt_from_gravity_deg": solved["tilt_deg"],
        "solver": solved["solver"],
        "wall_s": round(time.perf_counter() - wall0, 3),
        "tags": report_tags,
        "refused": [{"id": t, "reason": r} for t, r in sorted(refused.items())],
        "moved": [{"id": t["id"], "moved_m": t["moved_m"], "turned_deg": t["turned_deg"]}
                  for t in report_tags if t.get("moved")],
    }
    return SurveyResult(tagmap=tagmap, report=report, covariance=cov)


def check_anchors(prior: TagMap, anchors: Sequence[int] | None) -> list[int]:
    """The sorted, distinct anchor ids; SurveyError naming one that is not in ``prior``."""
    ids = sorted({int(a) for a in (anchors or ())})
    mapped = prior.by_id()
    for a in ids:
        if a not in mapped:
            raise SurveyError(f"anchor tag {a} is not in the recording's tag map "
                              f"(mapped ids: {sorted(mapped) or 'none'})")
    return ids


def _camera_from_tags(f: SurveyFrame, usable: list[int], known: dict[int, Pose], sizes: dict[int, float],
                      camera: CameraCalibration) -> Pose | None:
    from fusion.detect import Detection

    tm = TagMap(tags=tuple(Tag(t, sizes[t], known[t]) for t in usable))
    dets = [Detection(t, np.asarray(f.tags[t], float), np.mean(f.tags[t], axis=0), 0, 100.0) for t in usable]
    res = estimate_camera_pose(dets, tm, camera)
    return None if res is None else res.T_world_cam


def _select_frames(frames: Sequence[SurveyFrame], eligible: list[int], opt: SurveyOptions) -> list[int]:
    """At most ``max_frames`` of ``eligible``, evenly spread, plus frames for tags left with few views."""
    if len(eligible) <= opt.max_frames:
        return eligible
    pick = set(np.asarray(eligible)[np.linspace(0, len(eligible) - 1, opt.max_frames).round().astype(int)]
               .tolist())
    views: dict[int, int] = {}
    for i in pick:
        for t in frames[i].tags:
            views[t] = views.get(t, 0) + 1
    by_tag: dict[int, list[int]] = {}
    for i in eligible:
        for t in frames[i].tags:
            by_tag.setdefault(t, []).append(i)
    want = 3 * opt.min_views
    for t, idx in by_tag.items():
        if views.get(t, 0) < want:
            extra = np.asarray(idx)[np.linspace(0, len(idx) - 1, min(want, len(idx))).round().astype(int)]
            pick.update(extra.tolist())
    return sorted(pick)


def _adjust(frames, selected, cam0, known, sizes, in_ba, prior_by_id, anchors, camera, opt, progress) -> dict:
    slot = {t: k for k, t in enumerate(in_ba)}
    obs_cam, obs_tag, obs_px = [], [], []
    for ci, i in enumerate(selected):
        for tid, px in frames[i].tags.items():
            if tid in slot:
                obs_cam.append(ci)
                obs_tag.append(slot[tid])
                obs_px.append(np.asarray(px, float))
    free = np.array([t not in anchors for t in in_ba])
    prior_tag = None if anchors else np.array([t in prior_by_id for t in in_ba])
    prob = _Problem(camera, [cam0[i] for i in selected], [known[t] for t in in_ba],
                    np.array([sizes[t] for t in in_ba]), free, np.array(obs_cam), np.array(obs_tag),
                    np.array(obs_px), [frames[i].up_cam for i in selected], prior_tag, opt)
    x = np.zeros(prob.n_params)
    r0, _ = prob.reprojection(x)
    rms_before = float(np.sqrt(np.mean(np.sum(r0**2, axis=-1))))
    sigma_px = 1.0
    passes = 2
    iterations = 0
    converged = False
    for p in range(passes):
        prob.update_corner_sigma(x, sigma_px)
        stage = f"adjust (pass {p + 1} of {passes})"
        tick = None if progress is None else (lambda k, s=stage: progress(s, k, opt.max_iterations))
        x, its, converged = _levenberg_marquardt(prob, x, opt, tick)
        iterations += its
        if p == passes - 1:
            break
        # The pixel sigma from the data: a robust spread of the corner residuals, normalised by
        # the range / angle inflation of each corner; the last pass runs with it.
        r, _ = prob.reprojection(x)
        z = (r / (prob.corner_sigma / sigma_px)[..., None]).ravel()
        sigma_px = max(0.02, float(1.4826 * np.median(np.abs(z - np.median(z)))))
    f = prob.residuals(x)
    w = _huber_weights(f, opt.huber_sigmas)
    J = sp.diags(np.sqrt(w)) @ prob.jacobian(x, f)
    m, n = len(f), prob.n_params
    variance_factor = float(np.sum(_huber_rho(f, opt.huber_sigmas)) / max(m - n, 1))
    H = (J.T @ J).tocsr()
    r, _ = prob.reprojection(x)
    rho = _lag1_correlation(r / prob.corner_sigma[..., None], prob.obs_tag)
    # Corner errors of nearby frames are alike (same geometry, same blur): n correlated views are
    # worth fewer independent ones; an AR(1) sequence's variance of the mean grows (1 + rho) / (1 - rho).
    inflation = (1.0 + rho) / (1.0 - rho)
    cov_rest = (np.linalg.pinv(_schur(H, 6 * prob.nc, 0.0)[0], hermitian=True)
                * max(variance_factor, 1.0) * inflation)
    R_cam, p_cam, R_tag, p_tag, tilt = prob.unpack(x)
    tilt_deg = (round(math.degrees(float(np.linalg.norm(tilt))), 4) if prob.n_tilt else None)
    return {
        "problem": prob, "x": x, "in_ba": in_ba, "slot": slot, "selected": selected,
        "residual_px": r, "sigma_px": round(sigma_px, 4), "variance_factor": round(variance_factor, 3),
        "frame_correlation": round(rho, 3), "covariance_inflation": round(inflation, 3),
        "rms_after": float(np.sqrt(np.mean(np.sum(r**2, axis=-1)))), "before": rms_before,
        "R_cam": R_cam, "p_cam": p_cam, "R_tag": R_tag, "p_tag": p_tag, "cov_rest": cov_rest,
        "tilt_deg": tilt_deg,
        "solver": {"method": "Levenberg-Marquardt, Schur complement on the tags, Huber IRLS",
                   "parameters": n, "residuals": m, "iterations": iterations,
                   "converged": bool(converged)},
    }


def _lag1_correlation(z: np.ndarray, obs_tag: np.ndarray) -> float:
    """Correlation of a tag's whitened corner residuals (K, 4, 2) between consecutive adjusted frames,
    pooled over tags (observations come in frame order), clipped to [0, 0.95]."""
    num = den = 0.0
    zf = z.reshape(len(z), -1)
    for k in np.unique(obs_tag):
        zk = zf[obs_tag == k]
        if len(zk) < 3:
            continue
        zk = zk - zk.mean(axis=0)
        num += float(np.sum(zk[1:] * zk[:-1]))
        den += float(np.sum(zk * zk))
    return float(np.clip(num / den, 0.0, 0.95)) if den > 0 else 0.0


def _huber_weights(f: np.ndarray, c: float) -> np.ndarray:
    a = np.abs(f)
    return np.where(a <= c, 1.0, c / np.maximum(a, 1e-300))


def _huber_rho(f: np.ndarray, c: float) -> np.ndarray:
    a = np.abs(f)
    return np.where(a <= c, f * f, 2.0 * c * a - c * c)


def _levenberg_marquardt(prob: _Problem, x: np.ndarray, opt: SurveyOptions,
                         tick) -> tuple[np.ndarray, int, bool]:
    """Minimise the Huber cost of ``prob.residuals`` from ``x``: Gauss-Newton steps on the
    iteratively reweighted problem, damped (Marquardt's diagonal scaling) until the cost falls.

    References
    ----------
    Triggs et al. 2000, sec. 4.3 (damping) and 6.1 (the reduced camera / structure system).
    """
    c = opt.huber_sigmas
    f = prob.residuals(x)
    cost = float(np.sum(_huber_rho(f, c)))
    lam = 1e-4
    nc6 = 6 * prob.nc
    it = 0
    for it in range(1, opt.max_iterations + 1):
        w = np.sqrt(_huber_weights(f, c))
        J = sp.diags(w) @ prob.jacobian(x, f)
        H = (J.T @ J).tocsr()
        g = J.T @ (w * f)
        while True:
            S, solve = _schur(H, nc6, lam)
            try:
                dx = solve(S, g)
            except np.linalg.LinAlgError:
                dx = None
            if dx is not None and np.all(np.isfinite(dx)):
                x_new = x + dx
                f_new = prob.residuals(x_new)
                cost_new = float(np.sum(_huber_rho(f_new, c)))
                if cost_new <= cost:
                    break
            lam *= 10.0
            if lam > 1e8:
                return x, it, True  # no step lowers the cost: at the minimum
        rel = (cost - cost_new) / max(cost, 1e-300)
        x, f, cost = x_new, f_new, cost_new
        lam = max(lam / 10.0, 1e-9)
        if tick is not None:
            tick(it)
        if rel < opt.rel_tolerance:
            return x, it, True
    return x, it, False


def _schur(H: sp.csr_matrix, n_cam: int, lam: float):
    """The reduced (tag) system of ``H`` damped by ``lam`` (Marquardt), and a solver of the whole
    system ``(H + lam diag H) dx = -g`` through it. ``H[:n_cam, :n_cam]`` is block-diagonal,
    one 6 x 6 block a camera."""
    d = H.diagonal()
    Hcc = H[:n_cam, :n_cam].tocoo()
    nc = n_cam // 6
    A = np.zeros((nc, 6, 6))
    A[Hcc.row // 6, Hcc.row % 6, Hcc.col % 6] = Hcc.data
    k6 = np.arange(6)
    A[:, k6, k6] += lam * d[:n_cam].reshape(nc, 6) + 1e-12 * (1.0 + d[:n_cam].reshape(nc, 6))
    Ainv = sp.block_diag(list(np.linalg.inv(A)), format="csr")
    B = H[:n_cam, n_cam:]
    C = H[n_cam:, n_cam:].toarray()
    C[np.diag_indices_from(C)] += lam * d[n_cam:]
    AinvB = Ainv @ B
    S = C - (B.T @ AinvB).toarray()

    def solve(S_, g):
        gc, gt = g[:n_cam], g[n_cam:]
        dt = np.linalg.solve(S_, -gt + AinvB.T @ gc) if len(gt) else np.zeros(0)
        dc = Ainv @ (-gc - B @ dt)
        return np.concatenate([dc, dt])

    return S, solve


def _inconsistent(solved: dict, opt: SurveyOptions) -> list[tuple[int, float]]:
    """Tags whose median view's whitened corner RMS exceeds the limit times the median tag's, the worst
    first (one round at a time drops only those well above it: a bad tag also raises its
    neighbours' residuals)."""
    prob: _Problem = solved["problem"]
    z = solved["residual_px"] / prob.corner_sigma[..., None]
    per_obs = np.mean(z.reshape(len(z), -1) ** 2, axis=1)
    rms = {}
    for tid, k in solved["slot"].items():
        sel = prob.obs_tag == k
        if np.any(sel):  # the median view: one bad detection (a corner off by pixels) is no reason
            rms[tid] = float(np.sqrt(np.median(per_obs[sel])))
    typical = float(np.median(list(rms.values()))) if rms else 1.0
    out = [(tid, v / typical) for tid, v in rms.items() if v > opt.inconsistent_rms_sigmas * typical]
    out.sort(key=lambda v: -v[1])
    if out:
        out = [v for v in out if v[1] > 0.5 * out[0][1]]
    return out


def _results(frames, selected, solved, prior: TagMap, prior_by_id, anchors, refused, seen_count, views,
             sizes, default_size, opt):
    prob: _Problem = solved["problem"]
    cov_rest = solved["cov_rest"]
    z = solved["residual_px"]
    rep0 = {}
    tags_out: list[Tag] = []
    report_tags = []
    cov_out: dict[int, np.ndarray] = {}
    cams_p = solved["p_cam"]
    for tid in sorted(set(seen_count) | set(prior_by_id)):
        entry: dict = {"id": tid, "mapped": tid in prior_by_id, "anchor": tid in anchors,
                       "frames_seen": seen_count.get(tid, 0), "frames_adjusted": views.get(tid, 0)}
        k = solved["slot"].get(tid)
        if k is None or tid in refused:
            entry["status"] = "refused" if tid in refused else "not seen"
            if tid in refused:
                entry["reason"] = refused[tid]
            if tid in prior_by_id:
                tags_out.append(prior_by_id[tid])  # kept as mapped: the survey says nothing new of it
                entry["kept_mapped_pose"] = True
            report_tags.append(entry)
            continue
        R, p = solved["R_tag"][k], solved["p_tag"][k]
        sel = prob.obs_tag == k
        err = z[sel]
        entry["status"] = "anchor" if tid in anchors else "surveyed"
        entry["observations"] = int(sel.sum())
        entry["reprojection_rms_px"] = round(float(np.sqrt(np.mean(np.sum(err**2, axis=-1)))), 4)
        # viewing directions (tag frame) of the adjusted frames: their spread and the mean obliquity
        d = (cams_p[prob.obs_cam[sel]] - p) @ R
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        entry["viewing_spread_deg"] = round(_max_pairwise_angle_deg(d), 2)
        off_normal = np.degrees(np.arccos(np.clip(d[:, 2], -1.0, 1.0)))
        entry["mean_view_off_normal_deg"] = round(float(np.mean(off_normal)), 2)
        if tid in anchors:
            C = np.zeros((6, 6))
        else:
            c = prob.tag_col[k]
            Cl = cov_rest[6 * c: 6 * c + 6, 6 * c: 6 * c + 6]
            A = np.zeros((6, 6))
            A[:3, :3] = R  # local (right) rotation -> world axes
            A[3:, 3:] = np.eye(3)
            C = A @ Cl @ A.T + np.diag([opt.sigma_floor_orientation_rad**2] * 3
                                       + [opt.sigma_floor_position_m**2] * 3)
        cov_out[tid] = C
        sig = np.sqrt(np.clip(np.diag(C), 0.0, None))
        size = sizes.get(tid, default_size)
        tags_out.append(Tag(tid, size, Pose(R, p), tuple(float(v) for v in sig[3:]),
                            tuple(float(v) for v in sig[:3])))
        # the whole 6 x 6 [rotation about world x, y, z (rad); position (m)], for a NEES of one's own
        entry["covariance"] = [[float(f"{v:.4g}") for v in row] for row in C]
        entry["sigma_position_m"] = [round(float(v), 6) for v in sig[3:]]
        entry["sigma_orientation_rad"] = [round(float(v), 7) for v in sig[:3]]
        if tid not in prior_by_id:
            entry["size_assumed_m"] = size
        else:
            T0 = prior_by_id[tid].T_world_tag
            dp = p - T0.t
            ang = rotation_angle(T0.R.T @ R)
            entry["moved_m"] = round(float(np.linalg.norm(dp)), 5)
            entry["moved_xyz_m"] = [round(float(v), 5) for v in dp]
            entry["turned_deg"] = round(math.degrees(ang), 3)
            sig_p = float(np.linalg.norm(sig[3:]))
            sig_r = float(np.linalg.norm(sig[:3]))
            entry["moved"] = bool(tid not in anchors and (
                (np.linalg.norm(dp) > opt.moved_position_m and np.linalg.norm(dp) > 3 * sig_p)
                or (ang > opt.moved_orientation_rad and ang > 3 * sig_r)))
        report_tags.append(entry)
    rep0.clear()
    tagmap = TagMap(family=prior.family, tags=tuple(sorted(tags_out, key=lambda t: t.id)))
    return report_tags, tagmap, cov_out


def _max_pairwise_angle_deg(d: np.ndarray) -> float:
    """Largest angle between two of the unit vectors ``d`` (N, 3), deg (on at most 300 of them)."""
    if len(d) < 2:
        return 0.0
    if len(d) > 300:
        d = d[np.linspace(0, len(d) - 1, 300).round().astype(int)]
    c = np.clip(d @ d.T, -1.0, 1.0)
    return float(np.degrees(np.arccos(c.min())))


def pose_errors(surveyed: TagMap, truth: TagMap, covariance: dict[int, np.ndarray] | None = None,
                anchors: Sequence[int] = ()) -> dict:
    """Score ``surveyed`` against ``truth`` after the gauge: the rigid transform taking the true
    anchors onto the surveyed ones (the anchors' mapped poses); without anchors, the least-squares
    rigid fit over every common tag's position (Kabsch).

    Returns
    -------
    dict
        per tag: position error (m), angle error (deg), NEES (6 dof) when ``covariance`` has it;
        the RMS and the worst of each; and the two-sided 95 % chi-square bounds of a mean NEES.
    """
    s_by, t_by = surveyed.by_id(), truth.by_id()
    common = sorted(set(s_by) & set(t_by))
    if anchors:
        a = anchors[0]
        T_align = s_by[a].T_world_tag @ t_by[a].T_world_tag.inverse()
    else:
        P = np.array([t_by[i].T_world_tag.t for i in common])
        Q = np.array([s_by[i].T_world_tag.t for i in common])
        pc, qc = P.mean(0), Q.mean(0)
        U, _, Vt = np.linalg.svd((P - pc).T @ (Q - qc))
        D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
        R = Vt.T @ D @ U.T
        T_align = Pose(R, qc - R @ pc)
    rows = []
    for i in common:
        if i in anchors:
            continue
        Ts, Tt = s_by[i].T_world_tag, T_align @ t_by[i].T_world_tag
        dp = Ts.t - Tt.t
        dth = log_so3(Tt.R.T @ Ts.R)  # local; to world axes for the covariance's frame
        e = np.concatenate([Ts.R @ dth, dp])
        row = {"id": i, "position_error_m": float(np.linalg.norm(dp)),
               "angle_error_deg": float(np.degrees(np.linalg.norm(dth)))}
        C = None if covariance is None else covariance.get(i)
        if C is not None and np.all(np.isfinite(C)) and np.trace(C) > 0:
            row["nees"] = float(e @ np.linalg.solve(C, e))
        rows.append(row)
    pe = np.array([r["position_error_m"] for r in rows])
    ae = np.array([r["angle_error_deg"] for r in rows])
    nees = np.array([r["nees"] for r in rows if "nees" in r])
    out = {"tags": rows, "n": len(rows),
           "position_rms_m": float(np.sqrt(np.mean(pe**2))) if len(pe) else None,
           "position_max_m": float(pe.max()) if len(pe) else None,
           "angle_rms_deg": float(np.sqrt(np.mean(ae**2))) if len(ae) else None,
           "angle_max_deg": float(ae.max()) if len(ae) else None}
    if len(nees):
        k = len(nees)
        out["nees_mean"] = float(nees.mean())
        out["nees_mean_bounds_95"] = [float(chi2.ppf(0.025, 6 * k) / k), float(chi2.ppf(0.975, 6 * k) / k)]
        out["nees_per_tag_bound_99"] = float(chi2.ppf(0.99, 6))
        out["nees_over_99"] = int(np.sum(nees > chi2.ppf(0.99, 6)))
    return out
