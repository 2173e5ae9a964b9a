"""Outputs that show the pose at a display rate share the runtime's snapshot estimate: serving a
dashboard takes no fused estimate (each one resolves covariances) beyond the snapshot's own."""

from __future__ import annotations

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


def test_display_outputs_take_no_estimate_of_their_own(monkeypatch):
    _, alone, _ = _run(monkeypatch, lambda rt: [])
    display = _Display(0.1)
    rt, served, got = _run(monkeypatch, lambda rt: [SseOutput(rt, imu_hz=20.0, pose_hz=30.0), display])
    assert alone > 40  # the snapshot's, at fused_hz (30 a second) once the filter has a fix
    # An SSE stream (pose at 10 a second) and a display at every IMU sample add none: they share
    # the snapshot's estimate, at most 1 / fused_hz old (before, each took one at its own sample).
    assert served <= alone + 2
    poses = [p for name, p in got if name == "pose"]
    assert len(poses) >= 15 and all(p["fused"] is not None for p in poses)
    assert any(e is not None for e in display.got)
    # what the display got is the snapshot's estimate itself, not a copy taken later
    assert display.got[-1] is rt._fused_est  # noqa: SLF001


def test_an_estimate_older_than_asked_is_taken_anew(monkeypatch):
    display = _Display(0.0)  # nothing is recent enough: a new estimate at every IMU sample
    _, taken, _ = _run(monkeypatch, lambda rt: [display])
    n_imu = sum(1 for _ in SimRig("tank", seed=1, duration_s=2.0, realtime=False).events()
                if isinstance(_, ImuSample))
    assert taken >= 0.9 * n_imu
