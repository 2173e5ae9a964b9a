"""`seapose calibrate camera`: the reference result, the files it writes, and its refusals."""

from __future__ import annotations

import json

import pytest

from app.cli import main
from calibration_store.store import CalibrationStore


@pytest.fixture
def images(shared_files) -> list[str]:
    return [str(p) for p in shared_files("opencv-chessboard-9x6", "left*.jpg", 13)]


def test_prints_rms_std_devs_and_worst_images_and_writes_both_files(images, tmp_path, capsys):
    out = tmp_path / "calibration.json"
    ros = tmp_path / "ost.yaml"
    rc = main(["calibrate", "camera", *images, "--board", "9x6", "--square", "1.0", "--out", str(out),
               "--ros-yaml", str(ros), "--flip", "both"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "views: 13 of 13" in text and "RMS reprojection error: 0.18" in text
    assert "std dev" in text and "worst images" in text and "held-out check" in text
    cal = CalibrationStore(out).load()
    assert cal.ok
    cam = cal.calibration.camera
    assert abs(cam.fx - 532.8) < 0.5 and abs(cam.cy - 233.9) < 0.5 and cam.flip == "both"
    assert "camera_matrix" in ros.read_text() and "plumb_bob" in ros.read_text()
    # a second run keeps the rest of the file and puts the first one into history
    assert main(["calibrate", "camera", *images[:8], "--board", "9x6", "--square", "1.0",
                 "--out", str(out)]) == 0
    assert len(list((tmp_path / "history").iterdir())) >= 1


def test_json_output(images, capsys):
    assert main(["calibrate", "camera", *images[:6], "--board", "9x6", "--square", "0.025", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["n_views"] == 6 and len(doc["views"]) == 6 and "fx" in doc["std"]


def test_refusals(images, tmp_path, capsys):
    assert main(["calibrate", "camera", *images[:4], "--board", "9by6", "--square", "1"]) == 2
    assert main(["calibrate", "camera", str(tmp_path / "missing.jpg"), "--board", "9x6"]) == 2
    # no 7x5 board in these images
    assert main(["calibrate", "camera", *images[:4], "--board", "7x5", "--square", "1"]) == 1
    bad = tmp_path / "calibration.json"
    bad.write_text('{"schema": "seapose.calibration/99"}')
    assert main(["calibrate", "camera", *images[:5], "--board", "9x6", "--square", "1",
                 "--out", str(bad)]) == 1
    assert bad.read_text() == '{"schema": "seapose.calibration/99"}'  # left untouched
