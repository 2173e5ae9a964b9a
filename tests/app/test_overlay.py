"""``app.overlay.draw_text``: the black outline hugs the text (no thicker copy drifting right of it)."""

from __future__ import annotations

import cv2
import numpy as np

from app.overlay import draw_overlay, draw_text, preview_resize


def _extent(mask: np.ndarray) -> tuple[int, int]:
    cols = np.flatnonzero(mask.any(axis=0))
    return int(cols[0]), int(cols[-1])


def test_the_outline_is_the_text_grown_by_a_pixel():
    text = "yaw -99.11 deg"
    img = np.full((40, 300, 3), 128, np.uint8)
    draw_text(img, text, (10, 25), 0.5, (255, 255, 255))
    white = img[..., 0] > 200
    dark = img[..., 0] < 60
    assert white.sum() > 100 and dark.sum() > 100
    # every dark pixel touches the text (within its one-pixel halo, plus anti-aliasing)
    near = cv2.dilate(white.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    assert not (dark & ~near).any()
    w0, w1 = _extent(white)
    d0, d1 = _extent(dark)
    assert w0 - 3 <= d0 and d1 <= w1 + 3  # the outline does not run past the text's last glyph
    # the text is as wide as OpenCV's own thin text
    (w, _), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, 0.5, 1)
    assert abs((w1 - w0) - w) <= 5


def test_text_at_the_image_edge_and_on_grey_frames():
    g = np.full((30, 60), 200, np.uint8)
    draw_text(g, "clipped at the edge", (40, 8))
    draw_text(g, "off", (500, 500))  # wholly outside: nothing drawn, no error
    assert g.dtype == np.uint8 and (g < 60).any()
    out = draw_overlay(np.zeros((48, 64), np.uint8), [], ["pose"])
    assert out.shape == (48, 64, 3)


def test_a_grey_frame_becomes_bgr_as_cvtcolor_makes_it():
    rng = np.random.default_rng(0)
    grey = rng.integers(0, 256, (48, 64), dtype=np.uint8)
    out = draw_overlay(grey, [])  # nothing drawn: the conversion alone
    assert out.shape == (48, 64, 3) and out.dtype == np.uint8
    np.testing.assert_array_equal(out, cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR))
    assert not np.shares_memory(out, grey)


def test_a_preview_is_the_size_asked_and_close_to_an_area_average():
    rng = np.random.default_rng(3)
    for (h, w), (pw, ph) in [((480, 640), (480, 360)), ((1088, 1456), (640, 478)), ((481, 641), (160, 120)),
                             ((480, 640), (640, 480))]:
        img = cv2.GaussianBlur(rng.integers(0, 256, (h, w), dtype=np.uint8), (0, 0), 3)
        img[::37, :] = 255  # sharp lines: what a plain bilinear decimation would alias
        out = preview_resize(img, pw, ph)
        assert out.shape == (ph, pw) and out.dtype == np.uint8
        ref = cv2.resize(img, (pw, ph), interpolation=cv2.INTER_AREA)
        assert np.abs(out.astype(int) - ref).mean() < 3.0  # grey levels: the same picture
    colour = rng.integers(0, 256, (480, 640, 3), dtype=np.uint8)
    assert preview_resize(colour, 200, 150).shape == (150, 200, 3)
