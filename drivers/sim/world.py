"""The simulated world's things: upright tag36h11 textures, tag planes, floor/wall textures, tag visibility.

Tag bitmaps come from OpenCV's aruco dictionary ``DICT_APRILTAG_36h11``, which draws
them turned by 180 degrees from the official AprilRobotics images (DESIGN.md "tag"
frame): we turn them back, and add the 1-cell white border, so a tag's bitmap is 10 x
10 cells of which the inner 8 x 8 (the black square, edge ``Tag.size``) are the tag.
"""

from __future__ import annotations

import logging
from functools import lru_cache

import cv2
import numpy as np

from calibration_store.schema import CameraCalibration, Tag, TagMap
from core.geometry import Pose
from drivers.sim.render import TexturedPlane, camera_model

log = logging.getLogger(__name__)

TAG_CELLS = 10  # tag36h11 bitmap incl. the white border
TAG_BLACK_CELLS = 8  # the black square whose edge is Tag.size
TEXELS_PER_CELL = 16
WHITE = 235  # printed white under water light, grey level
BLACK = 25


@lru_cache(maxsize=1024)
def tag_bitmap(tag_id: int) -> np.ndarray:
    """The upright tag36h11 bitmap of ``tag_id``: (10, 10) uint8, 0 black / 255 white, white border."""
    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
    if not 0 <= tag_id < dictionary.bytesList.shape[0]:
        raise ValueError(f"tag36h11 has ids 0..{dictionary.bytesList.shape[0] - 1}, got {tag_id}")
    inner = cv2.aruco.generateImageMarker(dictionary, int(tag_id), TAG_BLACK_CELLS, borderBits=1)
    inner = np.rot90(inner, 2)  # OpenCV draws tag36h11 turned by 180 deg (DESIGN.md)
    out = np.full((TAG_CELLS, TAG_CELLS), 255, np.uint8)
    out[1:-1, 1:-1] = inner
    out.setflags(write=False)
    return out


@lru_cache(maxsize=1024)
def tag_texture(tag_id: int) -> np.ndarray:
    """Texture of the upright tag (with white border), ``TEXELS_PER_CELL`` texels a cell, uint8 grey."""
    bits = tag_bitmap(tag_id)
    tex = np.where(bits > 127, WHITE, BLACK).astype(np.uint8)
    tex = np.kron(tex, np.ones((TEXELS_PER_CELL, TEXELS_PER_CELL), np.uint8))
    tex.setflags(write=False)
    return tex


def tag_plane(tag: Tag) -> TexturedPlane:
    """The printed tag (black square of edge ``tag.size`` plus its white border) as a plane."""
    side = tag.size * TAG_CELLS / TAG_BLACK_CELLS
    return TexturedPlane(tag_texture(tag.id), tag.T_world_tag, side, side)


def tag_planes(tagmap: TagMap) -> list[TexturedPlane]:
    return [tag_plane(t) for t in tagmap.tags]


def noise_texture(shape: tuple[int, int], seed: int, *, mean: float = 120.0, std: float = 22.0,
                  octaves: int = 5) -> np.ndarray:
    """A mottled, sand/concrete-like grey texture: octaves of smoothed noise, (h, w) uint8.

    Parameters
    ----------
    shape : (rows, cols)
    seed : int
    mean, std : float
        Grey level statistics of the result.
    octaves : int
        Number of noise scales (each twice as fine as the last).
    """
    rng = np.random.default_rng(seed)
    h, w = shape
    acc = np.zeros((h, w), np.float32)
    for k in range(octaves):
        div = 2 ** (octaves - k + 1)
        small = rng.standard_normal((max(2, h // div), max(2, w // div))).astype(np.float32)
        acc += cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC) * (0.6**k)
    acc = cv2.GaussianBlur(acc, (0, 0), 1.0)
    acc = (acc - acc.mean()) / (acc.std() + 1e-9)
    return np.clip(mean + std * acc, 0, 255).astype(np.uint8)


def textured_rect(T_world_plane: Pose, width_m: float, height_m: float, seed: int, *,
                  texel_m: float = 0.006, mean: float = 120.0, std: float = 22.0) -> TexturedPlane:
    """A noise-textured rectangle (floor, wall) with texels of about ``texel_m``."""
    cols = max(8, int(round(width_m / texel_m)))
    rows = max(8, int(round(height_m / texel_m)))
    return TexturedPlane(noise_texture((rows, cols), seed, mean=mean, std=std), T_world_plane,
                         width_m, height_m)


def project_points(camera: CameraCalibration, T_world_cam: Pose, p_world: np.ndarray) -> tuple[np.ndarray,
                                                                                                 np.ndarray]:
    """Project world points through the camera; also say which project validly into the image.

    Parameters
    ----------
    p_world : numpy.ndarray (n, 3)

    Returns
    -------
    uv : numpy.ndarray (n, 2), px (OpenCV convention)
    ok : numpy.ndarray (n,) bool
        In front of the camera and inside the image. (Points far outside the field of
        view are rejected *before* distortion, which folds back there.)
    """
    model = camera_model(camera)
    p_cam = T_world_cam.inverse().apply(np.asarray(p_world, float).reshape(-1, 3))
    z = p_cam[:, 2]
    front = z > 0.02
    xy = p_cam[:, :2] / np.where(front, z, 1.0)[:, None]
    Kc = model.K_canvas
    Wc, Hc = model.canvas_size
    cu = Kc[0, 0] * xy[:, 0] + Kc[0, 2]
    cv = Kc[1, 1] * xy[:, 1] + Kc[1, 2]
    in_canvas = front & (cu >= 0) & (cu <= Wc - 1) & (cv >= 0) & (cv <= Hc - 1)
    uv, _ = cv2.projectPoints(p_cam.reshape(-1, 1, 3), np.zeros(3), np.zeros(3),
                              np.asarray(camera.K, float), np.asarray(camera.dist, float))
    uv = uv.reshape(-1, 2)
    w, h = camera.image_size
    ok = in_canvas & (uv[:, 0] >= -0.5) & (uv[:, 0] <= w - 0.5) & (uv[:, 1] >= -0.5) & (uv[:, 1] <= h - 0.5)
    return uv, ok


def visible_tags(camera: CameraCalibration, T_world_cam: Pose, tagmap: TagMap, *,
                 margin_px: float = 2.0, facing: bool = True) -> list[int]:
    """Ids of the tags whose four corners are all in the image (with a margin) and face the camera."""
    if not tagmap.tags:
        return []
    corners = np.concatenate([t.corners_world() for t in tagmap.tags])
    uv, ok = project_points(camera, T_world_cam, corners)
    w, h = camera.image_size
    lo = margin_px - 0.5
    ok &= (uv[:, 0] >= lo) & (uv[:, 1] >= lo) & (uv[:, 0] <= w - 1 - lo) & (uv[:, 1] <= h - 1 - lo)
    ok = ok.reshape(-1, 4).all(axis=1)
    out = []
    for tag, inside in zip(tagmap.tags, ok, strict=True):
        if not inside:
            continue
        if facing and tag.T_world_tag.R[:, 2] @ (T_world_cam.t - tag.T_world_tag.t) <= 0:
            continue
        out.append(tag.id)
    return out
