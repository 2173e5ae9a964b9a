"""Planar-scene renderer: textured planes seen through a plumb_bob camera, anti-aliased, optionally in water.

How a frame is made
-------------------
1. An ideal pinhole *canvas* (same focal lengths as the camera, large enough to hold
   everything the distorted image sees) is cleared to the background.
2. Each plane, in the given order (painter's algorithm: later planes cover earlier
   ones, no depth test), is clipped to the front of the camera, warped by its exact
   homography into its bounding box only, and alpha-blended (premultiplied alpha, so
   the plane's outline is anti-aliased too). Anti-aliasing: the texture is prefiltered
   (a mip pyramid made with area averaging; the level is picked from the texel/pixel
   ratio), and small planes are supersampled up to 4x4 then box-filtered back.
3. ``cv2.remap`` with a map precomputed per camera (distorted output pixel -> canvas
   pixel, by iterative undistortion) turns the canvas into the distorted image.
4. Optional water (``drivers.sim.water``): range-dependent attenuation and haze (range
   per pixel from the plane hit by its ray), blur and sensor noise.

Pixel conventions are OpenCV's (pixel centres at integer coordinates) for the canvas,
the output and the textures: a texture of W columns spans plane x in [-w/2, w/2],
column u's centre at ``x = (u + 0.5) w / W - w / 2``.
"""

from __future__ import annotations

import logging
import threading
from collections import OrderedDict
from collections.abc import Sequence
from functools import cached_property

import cv2
import numpy as np

from calibration_store.schema import CameraCalibration
from core.geometry import Pose
from drivers.sim.water import WaterOptions, apply_water

log = logging.getLogger(__name__)

__all__ = ["TexturedPlane", "render_planes", "WaterOptions", "CameraModel", "camera_model"]

NEAR_M = 0.02  # clip planes closer than this to the camera, m
SS_BUDGET_PX = 90_000  # supersampled pixels a plane may cost (small planes get up to SS_MAX)
SS_MAX = 4
RANGE_DECIMATE = 8  # the water range map is computed on a grid this much coarser
BACKGROUND_RANGE_M = 30.0  # range of rays that hit no plane (open water)


class TexturedPlane:
    """A flat rectangle with a grey texture, placed in the world.

    Parameters
    ----------
    texture : numpy.ndarray (H, W) uint8
        Grey texture. Columns run along plane +x (left to right); row 0 is at +y (top).
    T_world_plane : Pose
        The plane's pose; its z axis is the face normal (towards the viewer). Planes are
        one-sided: from behind (or edge-on) they are not drawn.
    width_m, height_m : float
        Extent along plane x and y, m: the texture spans x in [-w/2, w/2], y in [-h/2, h/2].
    """

    def __init__(self, texture: np.ndarray, T_world_plane: Pose, width_m: float, height_m: float):
        texture = np.asarray(texture)
        if texture.ndim != 2 or texture.dtype != np.uint8 or min(texture.shape) < 1:
            raise ValueError(f"texture must be a (H, W) uint8 grey image, got {texture.shape} "
                             f"{texture.dtype}")
        if not (np.isfinite(width_m) and np.isfinite(height_m) and width_m > 0 and height_m > 0):
            raise ValueError(f"plane size must be > 0 m, got {width_m!r} x {height_m!r}")
        self.texture = texture
        self.T_world_plane = T_world_plane
        self.width_m = float(width_m)
        self.height_m = float(height_m)
        self._lock = threading.RLock()

    @cached_property
    def _pyramid(self) -> tuple[int, list[np.ndarray]]:
        """(pad, levels): premultiplied (grey, alpha) uint8 (h, w, 2) textures, level k ~ 1/2^k size."""
        H0, W0 = self.texture.shape
        n_levels = 1
        while min(H0, W0) >> n_levels >= 4:
            n_levels += 1
        pad = 2 ** (n_levels - 1)
        base = np.zeros((H0 + 2 * pad, W0 + 2 * pad, 2), np.uint8)
        base[pad:pad + H0, pad:pad + W0, 0] = self.texture
        base[pad:pad + H0, pad:pad + W0, 1] = 255
        levels = [base]
        for k in range(1, n_levels):
            size = (max(1, round(base.shape[1] / 2**k)), max(1, round(base.shape[0] / 2**k)))
            levels.append(cv2.resize(base, size, interpolation=cv2.INTER_AREA))
        return pad, levels

    def pyramid(self) -> tuple[int, list[np.ndarray]]:
        with self._lock:
            return self._pyramid

    @cached_property
    def _grey_pyramid(self) -> list[np.ndarray]:
        pad, levels = self.pyramid()
        return [np.ascontiguousarray(lv[:, :, 0]) for lv in levels]

    def grey_pyramid(self) -> list[np.ndarray]:
        """The grey channel of ``pyramid()`` (premultiplied; equal to the texture inside the plane)."""
        with self._lock:
            return self._grey_pyramid

    def texel_to_plane(self, level: int) -> np.ndarray:
        """(3, 3) map from level-``level`` texel coordinates (homogeneous) to plane (x, y, 1), m."""
        pad, levels = self.pyramid()
        H0, W0 = self.texture.shape
        base = levels[0]
        lv = levels[level]
        sx = base.shape[1] / lv.shape[1]
        sy = base.shape[0] / lv.shape[0]
        ax = self.width_m / W0
        ay = self.height_m / H0
        # x = ((u + 0.5) sx - pad) ax - w/2 ;  y = h/2 - ((v + 0.5) sy - pad) ay
        return np.array([
            [sx * ax, 0.0, (0.5 * sx - pad) * ax - self.width_m / 2],
            [0.0, -sy * ay, self.height_m / 2 - (0.5 * sy - pad) * ay],
            [0.0, 0.0, 1.0],
        ])

    def corners_plane(self) -> np.ndarray:
        """(4, 3) corners in the plane frame: TL, TR, BR, BL."""
        w, h = self.width_m / 2, self.height_m / 2
        return np.array([[-w, h, 0.0], [w, h, 0.0], [w, -h, 0.0], [-w, -h, 0.0]])


def _distort_normalized(xy: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """OpenCV plumb_bob / rational forward distortion of normalized points (N, 2)."""
    d = np.zeros(8)
    d[: len(dist)] = dist
    k1, k2, p1, p2, k3, k4, k5, k6 = d
    x, y = xy[:, 0], xy[:, 1]
    r2 = x * x + y * y
    radial = (1 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1 + r2 * (k4 + r2 * (k5 + r2 * k6)))
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return np.column_stack([xd, yd])


class CameraModel:
    """Per-camera precomputation: the canvas intrinsics, the remap tables and the rays of the output.

    Attributes
    ----------
    K_canvas : numpy.ndarray (3, 3)
    canvas_size : tuple[int, int]
        (width, height) of the ideal pinhole canvas, px.
    map1, map2 : numpy.ndarray
        Fixed-point ``cv2.remap`` tables: output pixel -> canvas pixel.
    rays_low : numpy.ndarray (n, 3)
        Camera-frame ray directions (z = 1) of a coarse grid of output pixels (for the range map).
    low_shape : tuple[int, int]
        (rows, cols) of that grid.
    max_undistort_error_px : float
        Round-trip error of the undistortion over the output, px.
    """

    def __init__(self, camera: CameraCalibration):
        w, h = camera.image_size
        K = np.asarray(camera.K, float)
        dist = np.asarray(camera.dist, float)
        uu, vv = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
        pix = np.column_stack([uu.ravel(), vv.ravel()])
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)
        und = cv2.undistortPoints(pix.reshape(-1, 1, 2), K, dist, None, None, None, crit).reshape(-1, 2)
        back = _distort_normalized(und, dist)
        back_px = np.column_stack([K[0, 0] * back[:, 0] + K[0, 1] * back[:, 1] + K[0, 2],
                                   K[1, 1] * back[:, 1] + K[1, 2]])
        self.max_undistort_error_px = float(np.max(np.linalg.norm(back_px - pix, axis=1)))
        if self.max_undistort_error_px > 0.01:
            log.warning("camera distortion is hard to invert: round-trip error %.3f px",
                        self.max_undistort_error_px)
        fx, fy = K[0, 0], K[1, 1]
        margin = 3.0
        xmin, ymin = und.min(axis=0)
        xmax, ymax = und.max(axis=0)
        cx_c = -xmin * fx + margin
        cy_c = -ymin * fy + margin
        self.K_canvas = np.array([[fx, 0.0, cx_c], [0.0, fy, cy_c], [0.0, 0.0, 1.0]])
        self.canvas_size = (int(np.ceil((xmax - xmin) * fx + 2 * margin)) + 1,
                            int(np.ceil((ymax - ymin) * fy + 2 * margin)) + 1)
        mx = (fx * und[:, 0] + cx_c).reshape(h, w).astype(np.float32)
        my = (fy * und[:, 1] + cy_c).reshape(h, w).astype(np.float32)
        self.map1, self.map2 = cv2.convertMaps(mx, my, cv2.CV_16SC2)
        self.image_size = (w, h)
        d = RANGE_DECIMATE
        und_img = und.reshape(h, w, 2)
        # block centres of d x d blocks, nearest pixel
        rows = np.clip(np.arange(h // d) * d + d // 2, 0, h - 1)
        cols = np.clip(np.arange(w // d) * d + d // 2, 0, w - 1)
        sub = und_img[np.ix_(rows, cols)]
        self.low_shape = (len(rows), len(cols))
        xy_low = sub.reshape(-1, 2)
        self.rays_low = np.concatenate([xy_low, np.ones((len(xy_low), 1))], axis=1)
        self.ray_norm_low = np.linalg.norm(self.rays_low, axis=1)


_MODELS: OrderedDict[bytes, CameraModel] = OrderedDict()
_MODELS_LOCK = threading.Lock()


def camera_model(camera: CameraCalibration) -> CameraModel:
    """The (cached, up to 8 cameras) ``CameraModel`` of ``camera``."""
    key = (np.asarray(camera.image_size, np.int64).tobytes() + np.asarray(camera.K, float).tobytes()
           + np.asarray(camera.dist, float).tobytes())
    with _MODELS_LOCK:
        m = _MODELS.get(key)
        if m is not None:
            _MODELS.move_to_end(key)
            return m
    m = CameraModel(camera)
    with _MODELS_LOCK:
        _MODELS[key] = m
        while len(_MODELS) > 8:
            _MODELS.popitem(last=False)
    return m


def _clip_near(poly_cam: np.ndarray, near: float) -> np.ndarray:
    """Sutherland-Hodgman clip of a convex polygon (n, 3) in the camera frame to z >= near."""
    out = []
    n = len(poly_cam)
    for i in range(n):
        a, b = poly_cam[i], poly_cam[(i + 1) % n]
        ina, inb = a[2] >= near, b[2] >= near
        if ina:
            out.append(a)
        if ina != inb:
            s = (near - a[2]) / (b[2] - a[2])
            out.append(a + s * (b - a))
    return np.array(out).reshape(-1, 3)


def _draw_plane(canvas: np.ndarray, model: CameraModel, plane: TexturedPlane, T_cam_plane: Pose,
                *, coverage: bool = False) -> bool:
    """Blend ``plane`` into ``canvas`` (float32, premultiplied over); False when it is not in view.

    With ``coverage`` the plane's alpha (0..1) is blended instead of its grey.
    """
    Kc = model.K_canvas
    Wc, Hc = model.canvas_size
    if -float(T_cam_plane.R[:, 2] @ T_cam_plane.t) <= 1e-9:
        return False  # one-sided: seen edge-on or from behind
    corners_cam = T_cam_plane.apply(plane.corners_plane())
    clipped = _clip_near(corners_cam, NEAR_M)
    if len(clipped) < 3:
        return False
    proj = clipped @ Kc.T
    uv = proj[:, :2] / proj[:, 2:3]
    x0 = max(0, int(np.floor(uv[:, 0].min())) - 1)
    y0 = max(0, int(np.floor(uv[:, 1].min())) - 1)
    x1 = min(Wc, int(np.ceil(uv[:, 0].max())) + 2)
    y1 = min(Hc, int(np.ceil(uv[:, 1].max())) + 2)
    if x1 <= x0 or y1 <= y0:
        return False
    rw, rh = x1 - x0, y1 - y0
    ss = int(np.clip(np.floor(np.sqrt(SS_BUDGET_PX / (rw * rh))), 1, SS_MAX))
    R, t = T_cam_plane.R, T_cam_plane.t
    H_plane = Kc @ np.column_stack([R[:, 0], R[:, 1], t])  # plane (x, y, 1) -> canvas
    # texel / canvas-pixel ratio at the middle of the visible part, level 0
    Hinv = np.linalg.inv(H_plane)
    c = np.array([(x0 + x1) / 2, (y0 + y1) / 2, 1.0])
    pts = np.stack([c, c + [1.0, 0, 0], c + [0, 1.0, 0]]) @ Hinv.T
    pxy = pts[:, :2] / pts[:, 2:3]
    H0, W0 = plane.texture.shape
    J = np.column_stack([(pxy[1] - pxy[0]) * [W0 / plane.width_m, H0 / plane.height_m],
                         (pxy[2] - pxy[0]) * [W0 / plane.width_m, H0 / plane.height_m]])
    rho = np.sqrt(abs(np.linalg.det(J))) / ss
    _, levels = plane.pyramid()
    level = int(np.clip(np.floor(np.log2(max(rho, 1e-9))), 0, len(levels) - 1))
    S = np.array([[ss, 0.0, (0.5 - x0) * ss - 0.5], [0.0, ss, (0.5 - y0) * ss - 0.5], [0.0, 0.0, 1.0]])
    M = S @ H_plane @ plane.texel_to_plane(level)
    if not coverage and (x0, y0, x1, y1) == (0, 0, Wc, Hc) and _covers_canvas(plane, Hinv, Wc, Hc):
        # opaque and everywhere: no alpha, no blending (the floor of a tank, a wall seen close)
        canvas[:] = cv2.warpPerspective(plane.grey_pyramid()[level], M, (Wc, Hc), flags=cv2.INTER_LINEAR,
                                        borderMode=cv2.BORDER_REPLICATE)
        return True
    warped = cv2.warpPerspective(levels[level], M, (rw * ss, rh * ss), flags=cv2.INTER_LINEAR,
                                 borderMode=cv2.BORDER_CONSTANT, borderValue=(0, 0, 0, 0))
    if ss > 1:
        warped = cv2.resize(warped, (rw, rh), interpolation=cv2.INTER_AREA)
    a = warped[:, :, 1].astype(np.float32) * np.float32(1.0 / 255.0)
    g = a.copy() if coverage else warped[:, :, 0].astype(np.float32)
    if len(clipped) != 4 or np.any(corners_cam[:, 2] < NEAR_M):
        # part of the plane is behind the camera: keep only pixels whose ray meets it in front
        n = R[:, 2]
        xs = (np.arange(x0, x1) - Kc[0, 2]) / Kc[0, 0]
        ys = (np.arange(y0, y1) - Kc[1, 2]) / Kc[1, 1]
        nd = n[0] * xs[None, :] + n[1] * ys[:, None] + n[2]
        front = (nd * float(n @ t)) > 0
        g *= front
        a *= front
    roi = canvas[y0:y1, x0:x1]
    roi *= 1.0 - a
    roi += g
    return True


def _covers_canvas(plane: TexturedPlane, Hinv: np.ndarray, Wc: int, Hc: int) -> bool:
    """True when every canvas pixel sees the plane (in front of the camera, inside its rectangle)."""
    c = np.array([[-1.0, -1.0, 1.0], [Wc, -1.0, 1.0], [Wc, Hc, 1.0], [-1.0, Hc, 1.0]])
    p = c @ Hinv.T
    if np.any(p[:, 2] <= 0):  # Hinv's third coordinate is 1 / depth of the ray's hit
        return False
    xy = p[:, :2] / p[:, 2:3]
    return bool(np.all(np.abs(xy[:, 0]) < plane.width_m / 2)
                and np.all(np.abs(xy[:, 1]) < plane.height_m / 2))


def _range_map(model: CameraModel, T_cam_planes: list[tuple[TexturedPlane, Pose]]) -> np.ndarray:
    """Range (m) along the rays of a coarse grid of output pixels to the last-drawn plane each meets.

    Returns
    -------
    numpy.ndarray ``model.low_shape`` float32 (the grid: every ``RANGE_DECIMATE``-th pixel)
    """
    D = model.rays_low
    rng_low = np.full(len(D), BACKGROUND_RANGE_M)
    for plane, T in T_cam_planes:
        n, p = T.R[:, 2], T.t
        denom = D @ n
        with np.errstate(divide="ignore", invalid="ignore"):
            lam = (n @ p) / denom
        hit = lam[:, None] * D - p
        lx = hit @ T.R[:, 0]
        ly = hit @ T.R[:, 1]
        inside = (lam > 0) & (np.abs(lx) <= plane.width_m / 2) & (np.abs(ly) <= plane.height_m / 2)
        rng_low[inside] = lam[inside] * model.ray_norm_low[inside]
    return rng_low.reshape(model.low_shape).astype(np.float32)


def render_planes(
    camera: CameraCalibration,
    T_world_cam: Pose,
    planes: Sequence[TexturedPlane],
    *,
    background: int | np.ndarray = 128,
    water: WaterOptions | None = None,
    rng: np.random.Generator | None = None,
) -> np.ndarray:
    """Render ``planes`` as seen by ``camera`` at ``T_world_cam``.

    Parameters
    ----------
    camera : CameraCalibration
        Image size, K and plumb_bob distortion of the output.
    T_world_cam : Pose
        Camera pose (OpenCV camera frame: x right, y down, z forward).
    planes : sequence of TexturedPlane
        Drawn in this order, later over earlier (no depth test).
    background : int or numpy.ndarray (h, w) uint8
        Grey level where no plane is seen, or an image of the output's size.
    water : WaterOptions or None
        Water effects; None renders clear water (and is deterministic).
    rng : numpy.random.Generator or None
        Sensor-noise source when ``water`` has noise (None: a fixed seed).

    Returns
    -------
    numpy.ndarray (h, w) uint8
    """
    model = camera_model(camera)
    w, h = model.image_size
    Wc, Hc = model.canvas_size
    bg_image = None
    if isinstance(background, np.ndarray):
        if background.shape != (h, w):
            raise ValueError(f"background image must be {(h, w)}, got {background.shape}")
        bg_image = background.astype(np.float32)
        canvas = np.zeros((Hc, Wc), np.float32)
    else:
        canvas = np.full((Hc, Wc), float(background), np.float32)
    T_cam_world = T_world_cam.inverse()
    drawn = []
    for plane in planes:
        T_cam_plane = T_cam_world @ plane.T_world_plane
        if _draw_plane(canvas, model, plane, T_cam_plane):
            drawn.append((plane, T_cam_plane))
    out = cv2.remap(canvas, model.map1, model.map2, interpolation=cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_REPLICATE)
    if bg_image is not None:
        cover = np.zeros((Hc, Wc), np.float32)
        for plane, T in drawn:
            _draw_plane(cover, model, plane, T, coverage=True)
        cov = cv2.remap(cover, model.map1, model.map2, interpolation=cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_REPLICATE)
        out += bg_image * (1.0 - cov)
    if water is not None:
        out = apply_water(out, _range_map(model, drawn), water, rng)
    return np.clip(out + 0.5, 0, 255).astype(np.uint8)
