"""`seapose export`: TUM (estimate + ground truth), CSV tables and a .rrd that Rerun's reader opens."""

from __future__ import annotations

import csv
import json

import cv2
import numpy as np
import pytest

from app.cli import main
from calibration_store.schema import Calibration
from core.samples import Frame
from drivers.recording.writer import Recorder
from tests.drivers import replay_fixtures as fx


def _tag_image(tag_id: int, shift: int) -> np.ndarray:
    d = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
    marker = cv2.aruco.generateImageMarker(d, tag_id, 80)
    img = np.full((240, 320), 255, np.uint8)
    img[60:140, 60 + shift:140 + shift] = marker
    return img


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    path = tmp_path_factory.mktemp("export") / "e.mcap"
    rec = Recorder(path, Calibration(), fx.tagmap(), image_format="png", blocking=True, min_free_bytes=0)
    n_frames = n_imu = 0
    for e in fx.events(1.0):
        if isinstance(e, Frame):
            rec.write_frame(Frame(e.t_ns, _tag_image(3, e.seq % 20), e.seq))
            rec.write_ground_truth(e.t_ns, e.T_world_cam_true)
            n_frames += 1
        else:
            rec.write_imu(e)
            rec.write_estimate(e.t_ns, fx.true_pose(e.t_ns))
            n_imu += 1
    rec.close()
    return path, n_frames, n_imu


def _export(capsys, *argv) -> tuple[int, dict]:
    code = main(["export", *map(str, argv)])
    out = capsys.readouterr().out.strip().splitlines()
    return code, json.loads(out[-1]) if out else {}


def test_tum_has_estimate_and_ground_truth(recording, tmp_path, capsys):
    path, n_frames, n_imu = recording
    code, res = _export(capsys, path, "--tum", tmp_path / "run.tum")
    assert code == 0
    est = np.loadtxt(tmp_path / "run.tum")
    gt = np.loadtxt(tmp_path / "run.ground_truth.tum")
    assert est.shape == (n_imu, 8) and gt.shape == (n_frames, 8)
    assert np.all(np.diff(est[:, 0]) > 0)
    t = est[10, 0]
    want = fx.true_pose(round(t * 1e9))
    assert np.allclose(est[10, 1:4], want.t, atol=1e-8)
    q = want.q_wxyz
    assert np.allclose(est[10, 4:8], [q[1], q[2], q[3], q[0]], atol=1e-8)
    assert res["tum"]["ground_truth"]["poses"] == n_frames


def test_csv_tables(recording, tmp_path, capsys):
    path, n_frames, n_imu = recording
    code, res = _export(capsys, path, "--csv", tmp_path / "tables")
    assert code == 0
    with open(tmp_path / "tables" / "imu.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == n_imu and float(rows[0]["temp_c"]) > 0
    with open(tmp_path / "tables" / "detections.csv") as fh:
        dets = list(csv.DictReader(fh))
    assert len(dets) == n_frames and {d["tag_id"] for d in dets} == {"3"}
    assert res["csv"]["estimate.csv"] == n_imu and res["csv"]["ground_truth.csv"] == n_frames


def test_rrd_opens_with_rerun_reader(recording, tmp_path, capsys):
    import rerun.chunk as rc

    path, n_frames, _ = recording
    out = tmp_path / "e.rrd"
    code, res = _export(capsys, path, "--rrd", out)
    assert code == 0 and res["rrd"]["frames"] == n_frames and res["rrd"]["detections"] == n_frames
    reader = rc.RrdReader(out)
    assert [r.application_id for r in reader.recordings()] == ["seapose"]
    entities = {c.entity_path for c in reader.stream().to_chunks()}
    for e in ("/world/camera/image", "/world/camera/image/detections", "/world/estimate",
              "/world/ground_truth", "/world/tags/3", "/imu/accel/x", "/imu/gyro/z"):
        assert e in entities


def test_bad_input_is_refused_cleanly(tmp_path, capsys):
    p = tmp_path / "x.mcap"
    p.write_text("nope")
    assert main(["export", str(p), "--tum", str(tmp_path / "a.tum")]) == 2
    assert "not an MCAP file" in capsys.readouterr().err
    assert main(["export", str(tmp_path / "missing.mcap"), "--csv", str(tmp_path)]) == 2
    assert main(["export", str(p)]) == 2
