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


def test_nothing_is_built_for_a_name_no_subscriber_takes(monkeypatch):
    """The IMU wizard's subscription takes "imu" only: no pose or detections are built for it, and
    the SSE output builds none of them either."""
    clock = SimpleNamespace(t=100.0)
    monkeypatch.setattr(sse_mod.time, "monotonic", lambda: clock.t)
    rt = _Runtime()
    out = SseOutput(rt, imu_hz=20.0, pose_hz=30.0)
    wizard = rt.bus.subscribe(10_000, names={"imu"})
    assert rt.bus.wants("imu") and not rt.bus.wants("pose") and not rt.bus.wants("status")
    for i in range(100):
        clock.t = 100.0 + i * 0.01 + 1e-6
        out.on_imu(None)
        if i % 3 == 0:
            out.on_frame(SimpleNamespace(), SimpleNamespace(mode="ekf"))
    assert rt.built["pose"] == 0 and rt.built["detections"] == 0 and rt.built["imu"] >= 18
    rt.bus.publish("pose", {"x": 1.0})  # published anyway: not queued for a subscriber not taking it
    assert {n for n, _ in wizard.get_all(0)} == {"imu"}
    wizard.close()
    assert not rt.bus.wants("imu")


def test_what_a_stream_sends_together_is_published_together(monkeypatch):
    """Each "detections" goes out in the same batch as a pose, and the IMU record with each pose:
    a stream is woken once a pose period, not once per event."""
    clock = SimpleNamespace(t=100.0)
    monkeypatch.setattr(sse_mod.time, "monotonic", lambda: clock.t)
    rt = _Runtime()
    batches: list[list[str]] = []
    real = rt.bus.publish_many
    monkeypatch.setattr(rt.bus, "publish_many",
                        lambda items: (batches.append([n for n, _ in items]), real(items)))
    out = SseOutput(rt, imu_hz=20.0, pose_hz=30.0)
    sub = rt.bus.subscribe(10_000)
    for i in range(300):  # 3 s: IMU at 100 Hz, a frame every third sample
        clock.t = 100.0 + i * 0.01 + 1e-6
        out.on_imu(None)
        if i % 3 == 0:
            out.on_frame(SimpleNamespace(), SimpleNamespace(mode="ekf"))
    with_pose = [b for b in batches if "pose" in b]
    assert all("imu" in b for b in with_pose)
    assert all("pose" in b for b in batches if "detections" in b)
    assert sum("detections" in b for b in batches) >= 0.9 * DEFAULT_RATES_HZ["detections"] * 3
    # the batches a stream sends from (every pose): about 10 a second, not 10 + 10 + 5
    assert len(with_pose) <= DEFAULT_RATES_HZ["pose"] * 3 + 1
    sub.close()


def test_a_batch_wakes_a_waiting_consumer_once():
    """Messages published together reach a waiting consumer in one wake-up (one get_all)."""
    import threading

    bus = Broadcaster()
    sub = bus.subscribe(8)
    got: list = []
    ready = threading.Event()

    def consume():
        ready.set()
        got.append(sub.get_all(30.0))

    th = threading.Thread(target=consume)
    th.start()
    ready.wait(10.0)
    while not sub._cv._waiters:  # noqa: SLF001 - publish only once the consumer waits
        threading.Event().wait(0.001)
    bus.publish_many([("imu", {"i": 1}), ("pose", {"x": 1.0}), ("detections", {"d": []})])
    th.join(10.0)
    assert not th.is_alive() and [n for n, _ in got[0]] == ["imu", "pose", "detections"]
    sub.close()
