"""The server's runtime without an IMU: status says vision_only (and warns), the pose is published
at frames, and a recording carries /estimate/pose and /estimate/tag_pose."""

from __future__ import annotations

import time

from app.runtime import Runtime
from drivers.recording import format as rf
from drivers.recording.reader import Recording
from drivers.sim.rig import SimRig


def test_camera_only_rig_runs_vision_only(tmp_path):
    rig = SimRig("bench", seed=2, duration_s=3.0, fps=15.0, imu=False)
    rt = Runtime(rig)
    rec_path = tmp_path / "cam.mcap"
    rt.start_recording(rec_path)
    rt.start()
    try:
        t_end = time.monotonic() + 120
        while rig.status()["state"] not in ("finished", "closed") and time.monotonic() < t_end:
            time.sleep(0.1)
        time.sleep(0.5)  # the last frames through the pipeline
        st = rt.status()
        assert st["filter"]["state"] == "vision_only" and st["filter"]["mode"] == "vision_only"
        assert st["filter"]["imu"] == "none" and st["filter"]["seconds_since_tag"] is not None
        assert any("no IMU" in w for w in st["warnings"])
        fused = rt.snapshot()["fused"]
        assert fused is not None and fused["state"] == "vision_only" and fused["estimator"] == "vision_only"
    finally:
        rt.stop_recording()
        rt.stop()
    rec = Recording(rec_path)
    try:
        n = rec.count(rf.TOPIC_IMAGE)
        assert n >= 40 and rec.count(rf.TOPIC_IMU) == 0
        assert rec.count(rf.TOPIC_ESTIMATE) >= 0.9 * n and rec.count(rf.TOPIC_TAG_POSE) >= 0.9 * n
    finally:
        rec.close()
