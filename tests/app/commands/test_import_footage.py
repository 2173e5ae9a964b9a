"""`seapose import`: a generated video and a folder of stills with known poses (the simulator renders
them), BNO055 CSV logs in counts and in SI, every calibration file kind; `seapose replay` runs the result."""

from __future__ import annotations

import csv
import json

import cv2
import numpy as np
import pytest

from app.cli import main
from calibration_store.camera_files import load_camera_file
from calibration_store.ros_yaml import to_ost_yaml
from core.samples import Frame
from drivers.bno055 import registers as reg
from drivers.footage import FootageError, ImuCsvFormat, name_time, parse_columns, read_bno055_csv
from drivers.sim.rig import SimRig

FPS = 10.0
LOG_CLOCK_S = 100.0  # the CSV logger's clock runs 100 s ahead of the footage's


@pytest.fixture(scope="module")
def footage(tmp_path_factory):
    """A 6 s tank run at 10 fps: video, stills, calibration files, tag map, IMU logs and the truth."""
    d = tmp_path_factory.mktemp("footage")
    rig = SimRig("tank", seed=3, duration_s=6.0, fps=FPS, frame_latency_s=0.0)
    frames, imu = [], []
    for ev in rig.events():
        (frames if isinstance(ev, Frame) else imu).append(ev)
    t0 = frames[0].t_ns
    vw = cv2.VideoWriter(str(d / "dive.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), FPS, (640, 480))
    (d / "stills").mkdir()
    for f in frames:
        vw.write(cv2.cvtColor(f.image, cv2.COLOR_GRAY2BGR))
        epoch_ms = 1_765_000_000_000 + (f.t_ns - t0) // 1_000_000
        cv2.imwrite(str(d / "stills" / f"cam_{epoch_ms}.png"), f.image)
    vw.release()
    cam = rig.calibration.camera
    (d / "calibration.json").write_text(json.dumps(rig.calibration.to_dict()))
    (d / "ost.yaml").write_text(to_ost_yaml(cam))
    for ext in ("yml", "xml"):
        fs = cv2.FileStorage(str(d / f"opencv.{ext}"), cv2.FILE_STORAGE_WRITE)
        fs.write("image_width", cam.image_size[0])
        fs.write("image_height", cam.image_size[1])
        fs.write("camera_matrix", np.asarray(cam.K, float))
        fs.write("distortion_coefficients", np.asarray(cam.dist, float).reshape(1, -1))
        fs.release()
    (d / "tagmap.json").write_text(json.dumps(rig.tagmap.to_dict()))
    for units in ("si", "counts"):
        with open(d / f"imu_{units}.csv", "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["time_ms", "acc_x", "acc_y", "acc_z", "gyr_x", "gyr_y", "gyr_z",
                        "sys", "gyro", "accel", "mag"])
            for s in imu:
                t_ms = ((s.t_ns - t0) * 1e-9 + LOG_CLOCK_S) * 1e3
                a, g = np.asarray(s.accel), np.asarray(s.gyro)
                if units == "counts":  # the registers: 100 LSB per m/s^2, 16 LSB per deg/s
                    a = np.round(a * reg.ACC_LSB_PER_MS2).astype(int)
                    g = np.round(np.degrees(g) * reg.GYR_LSB_PER_DPS).astype(int)
                w.writerow([f"{t_ms:.3f}", *a, *g, 3, 3, 3, 3])
    truth = {round((f.t_ns - t0) * 1e-9 * FPS): f.T_world_cam_true for f in frames}
    return d, truth, imu, t0


COLUMNS = "t=time_ms,ax=acc_x,ay=acc_y,az=acc_z,gx=gyr_x,gy=gyr_y,gz=gyr_z,cal_sys=sys,cal_gyro=gyro," \
          "cal_accel=accel,cal_mag=mag"


def _run(capsys, *argv) -> tuple[int, dict]:
    code = main([str(a) for a in argv])
    out = capsys.readouterr().out.strip().splitlines()
    return code, json.loads(out[-1]) if out else {}


def _errors(tum_path, truth) -> np.ndarray:
    est = np.loadtxt(tum_path, ndmin=2)
    errs = []
    for row in est:
        k = round((row[0] - 1.0) * FPS)  # the recording clock: T0 = 1 s at the first frame
        errs.append(np.linalg.norm(row[1:4] - truth[k].t))
    return np.array(errs)


def test_video_with_an_si_imu_log_replays_on_the_truth(footage, tmp_path, capsys):
    d, truth, _, _ = footage
    out = tmp_path / "dive.mcap"
    code, s = _run(capsys, "import", "video", d / "dive.mp4", "--calibration", d / "calibration.json",
                   "--tagmap", d / "tagmap.json", "--imu", d / "imu_si.csv", "--imu-columns", COLUMNS,
                   "--imu-time-unit", "ms", "--imu-offset", -LOG_CLOCK_S, "--out", out)
    assert code == 0, s
    assert s["frames"] == len(truth) and s["imu"] == "bno055" and s["imu_samples"] >= 590
    assert s["calibration_from"] == "seapose"
    code, r = _run(capsys, "replay", out, "--out-tum", tmp_path / "f.tum",
                   "--out-tum-tags", tmp_path / "t.tum")
    assert code == 0 and r["imu"] == "bno055" and r["estimator"] == "ekf"
    assert r["frames_with_estimate"] >= 0.95 * r["frames"]
    fused = _errors(tmp_path / "f.tum", truth)
    tags = _errors(tmp_path / "t.tum", truth)
    assert np.median(tags) < 0.01 and np.median(fused) < 0.01  # the IMU is aligned: no drift, no jumps


def test_stills_named_by_epoch_time_replay_vision_only(footage, tmp_path, capsys):
    d, truth, _, _ = footage
    out = tmp_path / "stills.mcap"
    code, s = _run(capsys, "import", "images", d / "stills", "--calibration", d / "ost.yaml",
                   "--tagmap", d / "tagmap.json", "--out", out)
    assert code == 0, s
    assert s["frames"] == len(truth) and s["imu"] == "none" and s["calibration_from"] == "ros"
    assert s["duration_s"] == pytest.approx((len(truth) - 1) / FPS, abs=1e-3)  # times from the names
    code, r = _run(capsys, "replay", out, "--out-tum", tmp_path / "f.tum")
    assert code == 0 and r["imu"] == "none" and r["estimator"] == "vision_only"
    assert r["frames_with_estimate"] >= 0.95 * r["frames"]
    assert np.median(_errors(tmp_path / "f.tum", truth)) < 0.005  # lossless PNG: as the simulator's


def test_start_duration_and_fps(footage, tmp_path, capsys):
    d, truth, _, _ = footage
    code, s = _run(capsys, "import", "video", d / "dive.mp4", "--calibration", d / "opencv.yml", "--tagmap",
                   d / "tagmap.json", "--fps", 5, "--start", 2.0, "--duration", 4.0, "--grey",
                   "--out", tmp_path / "part.mcap")
    assert code == 0 and s["calibration_from"] == "opencv"
    assert s["frames"] == 20  # at 5 fps the 60 frames span 12 s: 2 s .. 6 s of it


def test_bad_input_is_refused_clearly(footage, tmp_path, capsys):
    d, _, _, _ = footage
    (tmp_path / "noname").mkdir()
    img = cv2.imread(str(next((d / "stills").iterdir())))
    for i in range(3):
        cv2.imwrite(str(tmp_path / "noname" / f"frame_{i}.png"), img)
    base = ["--calibration", d / "calibration.json", "--tagmap", d / "tagmap.json"]
    assert main(["import", "images", str(tmp_path / "noname"), *map(str, base),
                 "--out", str(tmp_path / "x.mcap")]) == 2
    assert "--fps" in capsys.readouterr().err and not (tmp_path / "x.mcap").exists()
    small = json.loads((d / "calibration.json").read_text())
    small["camera"]["image_size"] = [320, 240]
    (tmp_path / "small.json").write_text(json.dumps(small))
    assert main(["import", "video", str(d / "dive.mp4"), "--calibration", str(tmp_path / "small.json"),
                 "--tagmap", str(d / "tagmap.json"), "--out", str(tmp_path / "y.mcap")]) == 2
    assert "320x240" in capsys.readouterr().err
    assert main(["import", "video", str(d / "dive.mp4"), *map(str, base), "--imu", str(d / "imu_si.csv"),
                 "--out", str(tmp_path / "z.mcap")]) == 2
    err = capsys.readouterr().err
    assert "no column for t, ax" in err and "--imu-columns" in err and not (tmp_path / "z.mcap").exists()


def test_imu_log_in_counts_reads_as_in_si(footage):
    d, _, imu, t0 = footage
    cols = parse_columns(COLUMNS)
    si = read_bno055_csv(d / "imu_si.csv", ImuCsvFormat(cols, "si", time_unit="ms", offset_s=-LOG_CLOCK_S))
    counts = read_bno055_csv(d / "imu_counts.csv", ImuCsvFormat(cols, "counts", time_unit="ms",
                                                                 offset_s=-LOG_CLOCK_S))
    assert len(si) == len(counts) == len(imu)
    for a, b, truth in zip(si[::37], counts[::37], imu[::37], strict=True):
        assert a.t_ns == b.t_ns == pytest.approx(truth.t_ns - t0, abs=2_000)  # 1 us resolution of the log
        np.testing.assert_allclose(a.accel, truth.accel, atol=1e-9)
        np.testing.assert_allclose(b.accel, truth.accel, atol=0.5 / reg.ACC_LSB_PER_MS2 + 1e-12)
        np.testing.assert_allclose(b.gyro, truth.gyro, atol=np.radians(0.5 / reg.GYR_LSB_PER_DPS) + 1e-12)
        assert b.calib.sys == 3
    deg = read_bno055_csv(d / "imu_counts.csv", ImuCsvFormat(cols, "counts", gyro_unit="counts_rps",
                                                              time_unit="ms"))
    assert deg[5].gyro == pytest.approx(counts[5].gyro * (16.0 * 180 / np.pi) / 900.0)


def test_imu_log_errors_name_the_line(tmp_path):
    p = tmp_path / "bad.csv"
    p.write_text("t,ax,ay,az,gx,gy,gz\n0.0,0,0,9.8,0,0,0\n0.01,0,zero,9.8,0,0,0\n")
    with pytest.raises(FootageError, match=r"line 3: ay \(column 2\) is not a number: 'zero'"):
        read_bno055_csv(p, ImuCsvFormat({}))
    p.write_text("t,ax,ay,az,gx,gy,gz\n0.02,0,0,9.8,0,0,0\n0.01,0,0,9.8,0,0,0\n")
    with pytest.raises(FootageError, match="does not increase"):
        read_bno055_csv(p, ImuCsvFormat({}))
    p.write_text("0.0,0,0,9.8,0,0,0\n0.01,0,0,9.8,0,0,0\n")  # headerless: columns by index
    cols = parse_columns("t=0,ax=1,ay=2,az=3,gx=4,gy=5,gz=6")
    assert len(read_bno055_csv(p, ImuCsvFormat(cols))) == 2
    with pytest.raises(FootageError, match="unknown key"):
        parse_columns("speed=3")


def test_calibration_files_of_every_kind_agree(footage):
    d, _, _, _ = footage
    ours = load_camera_file(d / "calibration.json")[0].camera
    for name, kind in (("ost.yaml", "ros"), ("opencv.yml", "opencv"), ("opencv.xml", "opencv")):
        cal, got = load_camera_file(d / name)
        assert got == kind
        np.testing.assert_allclose(cal.camera.K, ours.K, rtol=1e-9)
        np.testing.assert_allclose(cal.camera.dist, ours.dist, rtol=1e-9)
        assert tuple(cal.camera.image_size) == tuple(ours.image_size)


def test_time_stamps_in_names():
    assert name_time("cam_1765000000123") == pytest.approx(1765000000.123)
    assert name_time("img_1712345678.250") == pytest.approx(1712345678.25)
    assert name_time("1712345678123456789") == pytest.approx(1712345678.123456789)
    assert name_time("frame_0042") is None  # a frame number, not a time
