"""Draw tag detections (outline, centre, id) and the pose as text onto a camera frame."""

from __future__ import annotations

import functools
import logging
import math

import cv2
import numpy as np

log = logging.getLogger(__name__)

_GREEN = (60, 220, 60)
_RED = (40, 40, 230)
_YELLOW = (0, 220, 255)
_WHITE = (255, 255, 255)
_BLACK = (0, 0, 0)


_FONT = cv2.FONT_HERSHEY_SIMPLEX
_HALO = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3))


_TEXT_PAD = 3


@functools.lru_cache(maxsize=256)
def _glyphs(text: str, scale: float) -> tuple[np.ndarray, np.ndarray, int]:
    """(text alpha, what of the background is kept: (1 - halo) (1 - text), text height) of one
    string, both uint8 in 1/255 and ``_TEXT_PAD`` px larger on each side; kept for the strings
    that come back frame after frame (tag ids, labels). Read-only."""
    (w, h), base = cv2.getTextSize(text, _FONT, scale, 1)
    pad = _TEXT_PAD
    mask = np.zeros((h + base + 2 * pad, w + 2 * pad), np.uint8)
    cv2.putText(mask, text, (pad, pad + h), _FONT, scale, 255, 1, cv2.LINE_AA)
    halo = cv2.dilate(mask, _HALO)
    keep = cv2.multiply(cv2.bitwise_not(halo), cv2.bitwise_not(mask), scale=1.0 / 255.0)
    mask.flags.writeable = False
    keep.flags.writeable = False
    return mask, keep, h


def draw_text(img: np.ndarray, text: str, org: tuple[int, int], scale: float = 0.5,
              color: tuple[int, int, int] = _WHITE) -> None:
    """Write ``text`` at ``org`` (baseline left, px) in ``color`` with a 1 px black outline, in place.

    The outline is the text's own shape grown by a pixel, not the text drawn again thicker:
    OpenCV's Hershey glyphs advance further the thicker they are, so a thick black copy
    drifts right of the thin one and the words look doubled ("degg").
    """
    mask, keep_full, h = _glyphs(text, float(scale))
    pad = _TEXT_PAD
    x0, y0 = org[0] - pad, org[1] - h - pad
    x1, y1 = x0 + mask.shape[1], y0 + mask.shape[0]
    H, W = img.shape[:2]
    cx0, cy0, cx1, cy1 = max(x0, 0), max(y0, 0), min(x1, W), min(y1, H)
    if cx0 >= cx1 or cy0 >= cy1:
        return
    sl = (slice(cy0 - y0, cy1 - y0), slice(cx0 - x0, cx1 - x0))
    a_text, keep = mask[sl], keep_full[sl]
    roi = img[cy0:cy1, cx0:cx1]
    # out = px (1 - halo) (1 - text) + ink text, alphas in 1/255: in OpenCV's saturating uint8
    # arithmetic (a third of the float32 numpy version's time on a line of text, +-1 level)
    if roi.ndim == 2:
        ink = cv2.multiply(a_text, float(np.mean(color)), scale=1.0 / 255.0)
    else:
        keep = cv2.merge((keep, keep, keep))
        ink = cv2.multiply(cv2.merge((a_text, a_text, a_text)), (*map(float, color), 0.0), scale=1.0 / 255.0)
    img[cy0:cy1, cx0:cx1] = cv2.add(cv2.multiply(roi, keep, scale=1.0 / 255.0), ink)


_text = draw_text


def _detection_fields(det) -> tuple[int, np.ndarray, np.ndarray]:
    """(id, corners (4, 2), centre (2,)) from a ``fusion.detect.Detection`` or its dict."""
    if isinstance(det, dict):
        return int(det["id"]), np.asarray(det["corners_px"], float), np.asarray(det["center_px"], float)
    return int(det.id), np.asarray(det.corners_px, float), np.asarray(det.center_px, float)


def draw_overlay(image: np.ndarray, detections: list, pose_lines: list[str] | None = None,
                 image_scale: float = 1.0) -> np.ndarray:
    """A BGR copy of ``image`` with each tag outlined, its centre dotted and its id written.

    Parameters
    ----------
    image : numpy.ndarray (H, W) or (H, W, 3) uint8
        Grey or BGR frame; not modified.
    detections : list of Detection or dict
        Corners TL, TR, BR, BL in OpenCV pixels; the TL-TR edge is drawn in red so
        the tag's orientation shows.
    pose_lines : list of str, optional
        Text written top-left (e.g. position and roll/pitch/yaw).
    image_scale : float
        How much ``image`` was resized from the frame the corners are in (a scaled-down preview).

    Returns
    -------
    numpy.ndarray (H, W, 3) uint8
    """
    # the grey plane copied three times, as cvtColor(GRAY2BGR) does; cvtColor runs on OpenCV's
    # thread pool, whose workers then spin for work: 2.0 ms of process CPU against 0.3 here
    out = cv2.merge((image, image, image)) if image.ndim == 2 else image.copy()
    shift = 4  # sub-pixel drawing: coordinates scaled by 2**shift
    scale = float(1 << shift)
    for det in detections:
        try:
            tag_id, corners, centre = _detection_fields(det)
        except (KeyError, TypeError, ValueError):
            log.debug("skipping malformed detection %r", det)
            continue
        if corners.shape != (4, 2) or not np.all(np.isfinite(corners)):
            continue
        if image_scale != 1.0:  # pixel centres: x' + 0.5 = s (x + 0.5)
            corners = (corners + 0.5) * image_scale - 0.5
            centre = (np.asarray(centre, float) + 0.5) * image_scale - 0.5
        pts = np.round(corners * scale).astype(np.int32)
        cv2.polylines(out, [pts.reshape(-1, 1, 2)], True, _GREEN, 2, cv2.LINE_AA, shift)
        cv2.line(out, tuple(pts[0]), tuple(pts[1]), _RED, 2, cv2.LINE_AA, shift)
        c = np.round(centre * scale).astype(np.int32)
        cv2.circle(out, (int(c[0]), int(c[1])), int(3 * scale), _YELLOW, -1, cv2.LINE_AA, shift)
        _text(out, str(tag_id), (int(centre[0]) + 6, int(centre[1]) - 6), 0.6, _YELLOW)
    y = 18
    for line in pose_lines or []:
        _text(out, line, (8, y))
        y += 18
    return out


def pose_text(estimate: dict | None, label: str = "fused") -> list[str]:
    """Text lines for ``draw_overlay`` from a pose dict (``position`` m, ``rpy_deg`` or quaternion)."""
    if estimate and estimate.get("position") is None and isinstance(estimate.get("T_world_cam"), dict):
        estimate = {**estimate["T_world_cam"], **{k: v for k, v in estimate.items() if k != "T_world_cam"}}
    if not estimate or estimate.get("position") is None:
        return [f"{label}: no pose"]
    p = estimate["position"]
    lines = [f"{label}: x {p[0]:+.3f}  y {p[1]:+.3f}  z {p[2]:+.3f} m"]
    rpy = estimate.get("rpy_deg")
    if rpy is None and estimate.get("orientation_wxyz") is not None:
        from core.geometry import quat_to_rotmat, rotmat_to_rpy

        R = quat_to_rotmat(np.asarray(estimate["orientation_wxyz"], float))
        rpy = [math.degrees(v) for v in rotmat_to_rpy(R)]
    if rpy is not None:
        lines.append(f"roll {rpy[0]:+.1f}  pitch {rpy[1]:+.1f}  yaw {rpy[2]:+.1f} deg")
    n = estimate.get("n_tags")
    if n is not None:
        lines.append(f"tags used: {n}")
    return lines


def encode_jpeg(image: np.ndarray, quality: int = 80) -> bytes:
    """JPEG bytes of a grey or BGR uint8 image.

    Raises
    ------
    ValueError
        OpenCV could not encode the image.
    """
    ok, buf = cv2.imencode(".jpg", image, [int(cv2.IMWRITE_JPEG_QUALITY), int(quality)])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return buf.tobytes()


def preview_resize(image: np.ndarray, width: int, height: int) -> np.ndarray:
    """``image`` scaled down to ``width`` x ``height`` for a preview: halved by 2 x 2 averages
    while at least twice the size asked, then bilinear.

    ``cv2.INTER_AREA`` at a ratio that is not an integer costs 5-9 x as much (3.1 against 0.6 ms
    for 640 -> 480 px here, 12 against 1.4 ms for the HQ camera's 1456 px -> 640, its thread pool
    adding CPU) for a preview that differs by 0.6-1.7 grey levels on average; the halving is
    ``INTER_AREA``'s fast integer case, so a large ratio still averages rather than aliases.
    """
    while image.shape[1] >= 2 * width and image.shape[0] >= 2 * height:
        w2, h2 = image.shape[1] // 2, image.shape[0] // 2
        # an odd last row or column is left out: the fast case needs the ratio exactly 2
        image = cv2.resize(image[:2 * h2, :2 * w2], (w2, h2), interpolation=cv2.INTER_AREA)
    if image.shape[1] == width and image.shape[0] == height:
        return image
    return cv2.resize(image, (width, height), interpolation=cv2.INTER_LINEAR)
