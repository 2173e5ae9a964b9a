"""The SSE output publishes "pose" and "detections" no faster than a stream sends them."""

from __future__ import annotations

from types import SimpleNamespace

from app.outputs import sse as sse_mod
from app.outputs.sse import SseOutput
from app.runtime import Broadcaster
from app.streams import DEFAULT_RATES_HZ


class _Runtime:
    """What the SSE output reads of the runtime, counting the payloads it builds."""

    def __init__(self):
        self.bus = Broadcaster()
        self.built = {"detections": 0, "pose": 0, "imu": 0}

    def detections_event(self):
        self.built["detections"] += 1
        return {"detections": []}

    def imu_record(self):
        self.built["imu"] += 1
        return {"t_ns": 0}

    def recent_estimate(self, max_age_s):
        return object()

    def pose_payload(self):
        self.built["pose"] += 1
        return {"fused": None, "tag": None, "truth": None}


def test_pose_and_detections_at_most_at_the_stream_rates_imu_at_its_own(monkeypatch):
    clock = SimpleNamespace(t=100.0)
    monkeypatch.setattr(sse_mod.time, "monotonic", lambda: clock.t)
    rt = _Runtime()
    out = SseOutput(rt, imu_hz=20.0, pose_hz=30.0)
    sub = rt.bus.subscribe(10_000)
    frame = SimpleNamespace()
    result = SimpleNamespace(mode="ekf")
    for i in range(300):  # 3 s: IMU at 100 Hz, a frame every third sample
        clock.t = 100.0 + i * 0.01 + 1e-6
        out.on_imu(None)
        if i % 3 == 0:
            out.on_frame(frame, result)
    seconds = 3.0
    assert rt.built["detections"] <= DEFAULT_RATES_HZ["detections"] * seconds + 1
    assert rt.built["detections"] >= 0.9 * DEFAULT_RATES_HZ["detections"] * seconds
    assert rt.built["pose"] <= DEFAULT_RATES_HZ["pose"] * seconds + 1  # 30 Hz asked, 10 sent by any stream
    assert rt.built["imu"] >= 0.9 * 20.0 * seconds  # the IMU wizard reads these at the configured rate
    names = [sub.get(0)[0] for _ in range(len(sub._q))]  # noqa: SLF001 - what was published
    assert names.count("detections") == rt.built["detections"] and names.count("pose") == rt.built["pose"]
    sub.close()
