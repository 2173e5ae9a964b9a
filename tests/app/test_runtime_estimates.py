"""The snapshot's fused estimate (each one resolves covariances) is taken as often as someone reads
it and never for nobody; outputs that show the pose at a display rate share it."""

from __future__ import annotations

import time
from types import SimpleNamespace

from app import runtime as runtime_mod
from app.outputs.sse import SseOutput
from app.runtime import Runtime
from core.samples import ImuSample
from drivers.sim.rig import SimRig


class _Display:
    """An output that wants the fused pose at every IMU sample, no older than ``max_age_s``."""

    name = "display"

    def __init__(self, max_age_s: float):
        self.max_age_s = max_age_s
        self.context = None
        self.got = []

    def start(self, context):
        self.context = context

    def on_imu(self, sample):
        self.got.append(self.context.recent_estimate(self.max_age_s))

    def on_frame(self, frame, result):
        pass

    def health(self):
        return {"state": "running"}

    def close(self):
        pass


def _run(monkeypatch, outputs_for) -> tuple[Runtime, int, list]:
    """Feed 2 s of a simulated tank through a runtime on the events' clock; (runtime, estimates
    taken, what one SSE subscriber received)."""
    clock = SimpleNamespace(t=0.0)
    monkeypatch.setattr(runtime_mod.time, "monotonic", lambda: clock.t)  # the sse module's too
    rig = SimRig("tank", seed=1, duration_s=2.0, realtime=False)
    rt = Runtime(rig)
    for out in outputs_for(rt):
        rt.add_output(out)
    for out in rt.outputs:
        out.start(rt.output_context())
    taken = [0]
    estimate = rt._pipeline.estimate  # noqa: SLF001 - counting what the filter is asked

    def counting():
        taken[0] += 1
        return estimate()

    monkeypatch.setattr(rt._pipeline, "estimate", counting)  # noqa: SLF001
    sub = rt.bus.subscribe(10_000)
    try:
        for ev in rig.events():
            clock.t = ev.t_ns * 1e-9
            rt._handle(ev)  # noqa: SLF001 - the pipeline thread's step, without the thread
    finally:
        rt.stop()
    got = []
    while (item := sub.get(0)) is not None:
        got.append(item)
    return rt, taken[0], got


def test_display_outputs_share_one_estimate_and_nobody_gets_none(monkeypatch):
    _, alone, _ = _run(monkeypatch, lambda rt: [])
    assert alone == 0  # nobody reads the fused pose: none is taken (it was 30 a second)
    display = _Display(0.1)
    rt, served, got = _run(monkeypatch, lambda rt: [SseOutput(rt, imu_hz=20.0, pose_hz=30.0), display])
    # An SSE stream (pose at 10 a second) and a display asking at every IMU sample for a pose at
    # most 0.1 s old share one estimate each 0.1 s of the 2 s (the first fix comes after ~0.1 s).
    assert 12 <= served <= 22
    poses = [p for name, p in got if name == "pose"]
    assert len(poses) >= 15 and all(p["fused"] is not None for p in poses)
    assert any(e is not None for e in display.got)
    # what the display got is the snapshot's estimate itself, not a copy taken later
    assert display.got[-1] is rt._fused_est  # noqa: SLF001


def test_a_reader_off_the_pipeline_thread_gets_a_fresh_estimate_once_it_asks():
    rig = SimRig("tank", seed=1, duration_s=30.0, realtime=True)
    rt = Runtime(rig)
    taken = [0]
    estimate = rt._pipeline.estimate  # noqa: SLF001

    def counting():
        taken[0] += 1
        return estimate()

    rt._pipeline.estimate = counting  # noqa: SLF001
    rt.start()
    try:
        t_end = time.monotonic() + 20.0
        while rt._pipeline.n_frames < 15 and time.monotonic() < t_end:  # noqa: SLF001 - past the first fix
            time.sleep(0.05)
        assert taken[0] == 0  # nobody read it yet
        imu_before = rt.imu_record()
        snap = rt.snapshot()  # waits (a little) for the pipeline thread to take one
        while snap["fused"] is None and time.monotonic() < t_end:  # a starved host: it comes later
            snap = rt.snapshot()
        # taken after the request: at the IMU sample seen before it or a later one, not an old one
        assert snap["fused"] is not None and taken[0] >= 1
        assert snap["fused"]["t_ns"] >= imu_before["t_ns"]
        time.sleep(2.0)  # nobody reads for longer than FUSED_DEMAND_S: no more estimates
        idle = taken[0]
        time.sleep(1.0)
        assert taken[0] == idle
    finally:
        rt.stop()


def test_an_estimate_older_than_asked_is_taken_anew(monkeypatch):
    display = _Display(0.0)  # nothing is recent enough: a new estimate at every IMU sample
    _, taken, _ = _run(monkeypatch, lambda rt: [display])
    n_imu = sum(1 for _ in SimRig("tank", seed=1, duration_s=2.0, realtime=False).events()
                if isinstance(_, ImuSample))
    assert taken >= 0.9 * n_imu
