"""Rerun ``.rrd`` export: images, tag detections, poses and IMU series on a ``sensor_time`` timeline."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from app.exporters.frames import detected_frames
from drivers.recording import format as rf
from drivers.recording.reader import Recording

log = logging.getLogger(__name__)

TIMELINE = "sensor_time"  # the recording's monotonic clock, as a duration in seconds


def _xyzw(q_wxyz: np.ndarray) -> list[float]:
    return [float(q_wxyz[1]), float(q_wxyz[2]), float(q_wxyz[3]), float(q_wxyz[0])]


def export_rrd(recording: Recording, out: str | Path, *, detect: bool = True) -> dict:
    """Write ``out`` (.rrd) for the Rerun viewer.

    Entities: ``world/tags/<id>`` (static squares), ``world/camera`` (the fused estimate,
    or ground truth when the file has no estimate) with a pinhole and ``image`` +
    ``image/detections`` below it, ``world/ground_truth`` and ``world/trajectory/*``,
    and ``imu/{accel,gyro,mag,lin_accel}/{x,y,z}`` scalar series.

    Returns
    -------
    dict
        Counts of what was written.
    """
    import rerun as rr

    out = Path(out)
    rec = rr.RecordingStream("seapose", recording_id=recording.path.stem)
    rec.save(out)
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    for tag in recording.tagmap.tags:
        c = tag.corners_world()
        rec.log(f"world/tags/{tag.id}", rr.LineStrips3D([np.vstack([c, c[:1]])], labels=[f"tag {tag.id}"]),
                static=True)
    cam = recording.calibration.camera
    rec.log("world/camera/image", rr.Pinhole(image_from_camera=np.asarray(cam.K),
                                             resolution=[cam.image_size[0], cam.image_size[1]],
                                             camera_xyz=rr.ViewCoordinates.RDF), static=True)
    counts = {"frames": 0, "detections": 0, "estimate": 0, "ground_truth": 0, "imu": 0}

    cam_topic = rf.TOPIC_ESTIMATE if recording.count(rf.TOPIC_ESTIMATE) else rf.TOPIC_GROUND_TRUTH
    for topic, entity, key in ((rf.TOPIC_ESTIMATE, "world/estimate", "estimate"),
                               (rf.TOPIC_GROUND_TRUTH, "world/ground_truth", "ground_truth")):
        points = []
        for msg in recording.messages([topic]):
            _, pose, _ = rf.decode_pose(msg.data, topic)
            rec.set_time(TIMELINE, duration=msg.log_time / 1e9)
            tf = rr.Transform3D(translation=pose.t, quaternion=rr.Quaternion(xyzw=_xyzw(pose.q_wxyz)))
            rec.log(entity, tf)
            if topic == cam_topic:
                rec.log("world/camera", tf)
            points.append(pose.t)
            counts[key] += 1
        if points:
            rec.log(f"world/trajectory/{key}", rr.LineStrips3D([np.asarray(points)]), static=True)

    media = {"png": "image/png", "jpeg": "image/jpeg"}
    for f in detected_frames(recording, detect=detect):
        rec.set_time(TIMELINE, duration=f.t_ns / 1e9)
        kind = media[rf.image_format(f.encoded)]
        rec.log("world/camera/image", rr.EncodedImage(contents=f.encoded, media_type=kind))
        if detect:
            strips = [np.vstack([d.corners_px, d.corners_px[:1]]) for d in f.detections]
            rec.log("world/camera/image/detections",
                    rr.LineStrips2D(strips, labels=[str(d.id) for d in f.detections]))
        counts["frames"] += 1
        counts["detections"] += len(f.detections)

    t, cols = [], {k: [] for k in ("accel", "gyro", "mag", "lin_accel")}
    for msg in recording.messages([rf.TOPIC_IMU]):
        s = rf.decode_imu(msg.data)
        t.append(msg.log_time)
        for k in cols:
            cols[k].append(getattr(s, k))
    if t:
        tt = np.asarray(t, dtype=np.int64)
        order = np.argsort(tt, kind="stable")
        secs = tt[order] / 1e9
        for k, rows in cols.items():
            arr = np.asarray(rows, float)[order]
            for i, axis in enumerate("xyz"):
                rec.send_columns(f"imu/{k}/{axis}", indexes=[rr.TimeColumn(TIMELINE, duration=secs)],
                                 columns=rr.Scalars.columns(scalars=arr[:, i]))
        counts["imu"] = len(t)
    rec.flush()
    rec.disconnect()
    counts["path"] = str(out)
    return counts
