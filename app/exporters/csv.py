"""CSV tables of a recording: ``imu.csv``, ``detections.csv``, ``estimate.csv``, ``ground_truth.csv``."""

from __future__ import annotations

import csv
import logging
from pathlib import Path

from app.exporters.frames import detected_frames
from drivers.recording import format as rf
from drivers.recording.reader import Recording

log = logging.getLogger(__name__)

IMU_COLUMNS = (["t_ns"] + [f"{k}_{a}" for k in ("accel", "gyro", "mag") for a in "xyz"]
               + ["quat_w", "quat_x", "quat_y", "quat_z"]
               + [f"{k}_{a}" for k in ("gravity", "lin_accel") for a in "xyz"]
               + ["temp_c", "calib_sys", "calib_gyro", "calib_accel", "calib_mag"])
DETECTION_COLUMNS = ["t_ns", "seq", "tag_id", "hamming", "decision_margin", "center_x", "center_y"] + [
    f"{c}_{a}" for c in ("tl", "tr", "br", "bl") for a in "xy"]
POSE_COLUMNS = ["t_ns", "x", "y", "z", "qw", "qx", "qy", "qz"]


def _imu_row(s) -> list:
    return ([s.t_ns, *s.accel, *s.gyro, *s.mag, *s.quat_wxyz, *s.gravity, *s.lin_accel, s.temp_c,
             s.calib.sys, s.calib.gyro, s.calib.accel, s.calib.mag])


def export_csv(recording: Recording, out_dir: str | Path) -> dict:
    """Write the tables into ``out_dir`` (created); SI units, times in ns, poses are ``T_world_cam``.

    Returns
    -------
    dict
        ``{table file name: row count}``; a pose table is written only when its topic is in the file.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    counts: dict = {}
    rows = sorted((rf.decode_imu(m.data) for m in recording.messages([rf.TOPIC_IMU])), key=lambda s: s.t_ns)
    with open(out / "imu.csv", "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(IMU_COLUMNS)
        for s in rows:
            w.writerow(_imu_row(s))
    counts["imu.csv"] = len(rows)
    n = 0
    with open(out / "detections.csv", "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(DETECTION_COLUMNS)
        for f in detected_frames(recording):
            for d in f.detections:
                w.writerow([f.t_ns, f.seq, d.id, d.hamming, d.decision_margin, *d.center_px,
                            *d.corners_px.reshape(8)])
                n += 1
    counts["detections.csv"] = n
    for topic, name in ((rf.TOPIC_ESTIMATE, "estimate.csv"), (rf.TOPIC_GROUND_TRUTH, "ground_truth.csv")):
        if not recording.count(topic):
            continue
        poses = sorted(((m.log_time, rf.decode_pose(m.data, topic)[1]) for m in recording.messages([topic])),
                       key=lambda r: r[0])
        with open(out / name, "w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh)
            w.writerow(POSE_COLUMNS)
            for t, p in poses:
                w.writerow([t, *p.t, *p.q_wxyz])
        counts[name] = len(poses)
    return counts
