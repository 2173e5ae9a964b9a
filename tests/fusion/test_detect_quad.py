"""What the detector keeps: plausible quads, any margin above a low floor, bounded settings."""

import numpy as np
import pytest

from fusion.detect import DetectorOptions, quad_ok

SQUARE = np.array([[10.0, 10.0], [40.0, 10.0], [40.0, 40.0], [10.0, 40.0]])  # TL, TR, BR, BL


def test_a_tag_image_is_a_convex_clockwise_quad():
    assert quad_ok(SQUARE, 8.0)
    oblique = np.array([[10.0, 10.0], [40.0, 14.0], [38.0, 30.0], [12.0, 34.0]])
    assert quad_ok(oblique, 8.0)


def test_mirrored_bow_tie_and_tiny_quads_are_refused():
    assert not quad_ok(SQUARE[::-1], 8.0)  # counter-clockwise: a mirror image, never a printed tag
    assert not quad_ok(SQUARE[[0, 2, 1, 3]], 8.0)  # self-crossing
    assert not quad_ok(SQUARE * 0.2, 8.0)  # 6 px sides
    assert quad_ok(SQUARE * 0.2, 0.0)


def test_detector_options_validate():
    for bad in ({"quad_decimate": 0.5}, {"quad_sigma": -1.0}, {"max_hamming": 4}, {"min_side_px": -1.0},
                {"threads": 0}):
        with pytest.raises(ValueError):
            DetectorOptions(**bad)
    assert DetectorOptions().to_dict()["min_decision_margin"] == 5.0
