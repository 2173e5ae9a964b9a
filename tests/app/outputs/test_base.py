"""The output protocol: QueuedOutput's queue and thread, the runtime feeding outputs, health lines."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from app.compose import build_runtime
from app.config import Config
from app.outputs.base import Output, OutputContext, QueuedOutput
from app.outputs.recorder import RecorderOutput
from app.outputs.sse import SseOutput
from app.outputs.tum import TumOutput
from app.outputs.viz3d import Viz3D
from core.samples import Frame, ImuSample
from fusion.pipeline import run_headless


def _imu(k: int) -> ImuSample:
    return ImuSample(k * 10_000_000, np.zeros(3), np.zeros(3))


class Collect(QueuedOutput):
    """Keeps what it handled; ``gate`` holds its thread until set."""

    name = "collect"

    def __init__(self, fail_on: int | None = None, **kw):
        super().__init__(**kw)
        self.seen: list[int] = []
        self.gate = threading.Event()
        self.gate.set()
        self.fail_on = fail_on
        self.opened_on = self.closed_on = None

    def opened(self) -> None:
        self.opened_on = threading.current_thread().name

    def handle(self, kind, event, result) -> None:
        self.gate.wait(10)
        if event.t_ns == self.fail_on:
            raise OSError("disk gone")
        self.seen.append(event.t_ns)

    def closed(self) -> None:
        self.closed_on = threading.current_thread().name


def _ctx() -> OutputContext:
    from calibration_store.schema import Calibration, TagMap

    return OutputContext(Calibration(), TagMap(), lambda: None)


def test_every_output_implements_the_protocol():
    for cls in (Collect, RecorderOutput, SseOutput, TumOutput, Viz3D):
        for method in ("start", "on_imu", "on_frame", "health", "close"):
            assert callable(getattr(cls, method, None)), (cls, method)
    assert isinstance(Collect(), Output)


def test_queued_output_handles_in_order_on_its_own_thread_and_drains_on_close():
    out = Collect(blocking=True, max_queue=4)
    out.start(_ctx())
    for k in range(50):
        out.on_imu(_imu(k))
    out.close()
    assert out.seen == [k * 10_000_000 for k in range(50)]
    assert out.opened_on == out.closed_on == "output-collect"
    h = out.health()
    assert h["state"] == "closed" and h["counts"] == {"sent": 50} and h["errors"] == 0


def test_queued_output_never_blocks_the_caller_and_counts_what_it_drops():
    out = Collect(max_queue=3)
    out.gate.clear()  # the output's thread is stuck (a slow link)
    out.start(_ctx())
    t0 = time.monotonic()
    for k in range(20):
        out.on_imu(_imu(k))
    assert time.monotonic() - t0 < 5.0  # 20 puts return at once; only a hung put could take seconds
    out.gate.set()
    out.close()
    h = out.health()
    # one item may have left the queue before the gate held the thread: 3 or 4 handled, the rest dropped
    assert len(out.seen) in (3, 4) and h["counts"]["dropped"] == 20 - len(out.seen)


def test_queued_output_error_is_counted_shown_and_survived():
    out = Collect(blocking=True, fail_on=20_000_000)
    out.start(_ctx())
    for k in range(5):
        out.on_imu(_imu(k))
    out.close()
    h = out.health()
    assert out.seen == [0, 10_000_000, 30_000_000, 40_000_000]
    assert h["errors"] == 1 and h["last_error"] == "OSError: disk gone"


def test_events_before_start_or_after_close_are_dropped_not_lost_silently():
    out = Collect()
    out.on_imu(_imu(0))
    out.start(_ctx())
    out.close()
    out.on_imu(_imu(1))
    assert out.seen == [] and out.health()["counts"]["dropped"] == 2


class Probe:
    """A plain (not queued) output that records the call order; raises on its third frame."""

    name = "probe"

    def __init__(self):
        self.calls: list[str] = []
        self.frames = 0

    def start(self, context):
        self.calls.append("start")
        self.context = context

    def on_imu(self, sample):
        self.calls.append("imu")
        self.estimate = self.context.estimate()

    def on_frame(self, frame, result):
        self.frames += 1
        self.calls.append("frame")
        assert isinstance(frame, Frame) and result.t_ns == frame.t_ns
        if self.frames == 3:
            raise RuntimeError("probe broke")

    def health(self):
        return {"state": "running", "frames": self.frames}

    def close(self):
        self.calls.append("close")


def test_runtime_feeds_outputs_and_reports_one_health_line_each(sim_rig):
    rig = sim_rig(duration_s=1.0)
    rt = build_runtime(Config(), rig)
    probe = Probe()
    rt.add_output(probe)
    sub = rt.bus.subscribe(maxlen=1000)  # a browser listens: the SSE output publishes
    rt.start()
    deadline = time.monotonic() + 120
    while rt.status()["state"] != "ended" and time.monotonic() < deadline:
        time.sleep(0.05)
    st = rt.status()
    rt.stop()
    assert st["state"] == "ended"
    assert probe.calls[0] == "start" and probe.calls[-1] == "close"
    assert probe.calls.count("frame") == 30 and probe.calls.count("imu") == 100
    assert probe.estimate is not None  # the fused estimate at the last sample, built on demand
    # the output that raised went on being fed; its failure is counted in its health line
    assert st["outputs"]["probe"] == {"state": "running", "frames": 30, "call_failures": 1}
    assert set(st["outputs"]) == {"sse", "probe"}
    # at most a stream's rate (5/s of wall time), each the latest frame's, never more than one a frame
    assert 1 <= st["outputs"]["sse"]["counts"]["detections"] <= 30
    sub.close()


def test_sse_output_builds_nothing_for_nobody(sim_rig):
    rt = build_runtime(Config(), sim_rig(duration_s=1.0))
    rt.start()
    deadline = time.monotonic() + 120
    while rt.status()["state"] != "ended" and time.monotonic() < deadline:
        time.sleep(0.05)
    st = rt.status()
    rt.stop()
    assert st["state"] == "ended" and st["rates"] is not None
    assert st["outputs"]["sse"]["counts"] == {}  # no subscriber: no imu, pose or detections payload
    assert rt.snapshot()["fused"] is not None  # REST /pose is kept up all the same


def test_tum_output_writes_the_lines_of_the_headless_run(sim_rig, tmp_path):
    ref = tmp_path / "ref.tum"
    out = TumOutput(tmp_path / "out.tum", blocking=True)
    out.start(_ctx())
    run_headless(sim_rig(duration_s=1.0), out_tum=ref, on_frame=lambda r: out.on_frame(None, r))
    out.close()
    lines = (tmp_path / "out.tum").read_text().splitlines()
    assert lines and lines == ref.read_text().splitlines() and out.lines == len(lines)
    assert len(lines[0].split()) == 8


def test_queued_output_refuses_a_queue_of_nothing():
    with pytest.raises(ValueError):
        Collect(max_queue=0)


def test_the_3d_view_is_an_output_fed_by_the_runtime(sim_rig, port):
    import viser
    from websockets.sync.client import connect

    from app.compose import open_viz3d
    from app.config import load_config
    from app.servebench import viser_hello

    cfg = load_config(overrides={"server.viser_port": port, "outputs.viz3d.rate_hz": 20})
    rt = build_runtime(cfg, sim_rig(duration_s=120.0, realtime=True))
    viz = open_viz3d(cfg, rt)
    assert viz is not None and viz.port == port and viz in rt.outputs
    rt.start()
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not (len(viz.tracks["fused"]) and len(viz.tracks["tag"])):
            time.sleep(0.1)
        unwatched = rt.status()["outputs"]["viz3d"]
        # a browser opens the view: the scene is updated from then on
        with connect(f"ws://127.0.0.1:{port}", subprotocols=[f"viser-v{viser.__version__}"]) as ws:
            ws.send(viser_hello())
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline and not viz.updates:
                time.sleep(0.05)
            h = rt.status()["outputs"]["viz3d"]
    finally:
        rt.stop()
    assert len(viz.tracks["fused"]) >= 1 and len(viz.tracks["tag"]) >= 1  # poses reached the view
    assert unwatched["state"] == "running" and unwatched["counts"].get("updates", 0) == 0  # nobody looked
    assert h["state"] == "running" and h["counts"]["updates"] >= 1 and h["errors"] == 0
    assert viz.health()["state"] == "stopped"  # the runtime closed it


def test_replay_and_record_refuse_an_unwritable_tum_path_before_running(tmp_path, capsys):
    from app.cli import main

    bad = str(tmp_path / "no" / "such" / "dir" / "out.tum")
    out = tmp_path / "r.mcap"
    assert main(["record", "--source", "sim", "--duration", "0.5", "--out", str(out), "--out-tum", bad]) == 2
    assert "cannot write" in capsys.readouterr().err
    assert main(["record", "--source", "sim", "--duration", "0.5", "--out", str(out), "--force"]) == 0
    capsys.readouterr()
    assert main(["replay", str(out), "--out-tum", bad]) == 2
    assert "cannot write" in capsys.readouterr().err


def test_run_with_outputs_feeds_and_closes_them(sim_rig):
    from app.compose import pipeline_options, run_with_outputs

    probe = Probe()
    probe.frames = -10**6  # never reaches the raising frame
    result = run_with_outputs(sim_rig(duration_s=0.5), [probe], options=pipeline_options(Config()))
    assert probe.calls[0] == "start" and probe.calls[-1] == "close"
    assert probe.calls.count("frame") == result.summary["frames"] == 15
    assert probe.calls.count("imu") == result.summary["imu_samples"] == 50
