"""The AprilTag detector against upstream's conformance photos (47 expected detections)."""

import json
import re
from pathlib import Path

import cv2
import numpy as np
import pytest

from app.cli import main
from fusion.detect import DetectorOptions, TagDetector


def expected(txt: Path) -> list[tuple[int, np.ndarray]]:
    """Upstream lines are id, then lb, rb, rt, lt in the C library's pixel convention."""
    out = []
    for line in txt.read_text().splitlines():
        nums = [float(x) for x in re.findall(r"-?\d+(?:\.\d+)?", line)]
        if len(nums) == 9:
            corners = np.array(nums[1:]).reshape(4, 2)[[3, 2, 1, 0]] - 0.5  # -> TL, TR, BR, BL, OpenCV
            out.append((int(nums[0]), corners))
    return out


@pytest.fixture(scope="module")
def jpgs(shared_files) -> list[Path]:
    return shared_files("apriltag-reference", "*.jpg", 3)


def test_reference_set_upstream_settings(jpgs):
    det = TagDetector(DetectorOptions(quad_decimate=1.0, refine_edges=False, min_decision_margin=0.0,
                                          min_border_px=0.0))
    matched = total = 0
    for jpg in jpgs:
        exp = expected(jpg.with_suffix(".txt"))
        found = det.detect(cv2.imread(str(jpg), cv2.IMREAD_GRAYSCALE))
        assert abs(len(found) - len(exp)) <= 1, jpg.name
        for tag_id, corners in exp:
            total += 1
            errs = [np.abs(d.corners_px - corners).max() for d in found if d.id == tag_id]
            matched += bool(errs) and min(errs) < 0.1
    assert total == 47
    assert matched >= 46


def test_detect_cli_json(jpgs, capsys):
    images = [str(p) for p in jpgs]
    # upstream's settings, as its conformance test runs them
    assert main(["detect", *images, "--json", "--decimate", "1", "--refine-edges", "off", "--min-margin", "0",
                 "--min-border", "0", "--blur", "0"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["settings"]["decimate"] == 1.0 and out["settings_from"]["decimate"] == "command line"
    doc = out["images"]
    assert [r["image"] for r in doc] == images
    assert sum(len(r["detections"]) for r in doc) >= 46
    first = doc[0]["detections"][0]
    assert set(first) == {"id", "corners_px", "center_px", "hamming", "decision_margin"}
    assert len(first["corners_px"]) == 4


def test_detect_cli_unreadable_image(tmp_path, capsys):
    bad = tmp_path / "not_an_image.jpg"
    bad.write_bytes(b"garbage")
    assert main(["detect", str(bad), "--json"]) == 1
    assert "cannot read image" in capsys.readouterr().err


def test_detector_rejects_colour_input():
    with pytest.raises(ValueError, match="uint8"):
        TagDetector().detect(np.zeros((10, 10, 3), np.uint8))
