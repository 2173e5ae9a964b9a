"""The survey's bundle-adjustment problem: camera and tag poses as one parameter vector, the
whitened corner, gravity and prior residuals, and their sparse Jacobian (model in ``fusion.survey``)."""

from __future__ import annotations

import logging

import cv2
import numpy as np
import scipy.sparse as sp

from calibration_store.schema import CameraCalibration
from core.geometry import Pose
from fusion.survey_types import SurveyOptions

log = logging.getLogger(__name__)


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
