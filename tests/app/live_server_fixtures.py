"""Fixtures for the server tests: a real waitress server on a free port over the simulated rig."""

from __future__ import annotations

import socket
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import requests

from app.runtime import Runtime
from app.server import create_app, create_wsgi_server
from calibration_store.schema import Calibration, TagMap
from calibration_store.store import CalibrationStore
from drivers.sources import CalibLevels, Frame, ImuSample

TOKEN = "test-token-0123456789abcdef"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class FakeBno055:
    """Stands in for ``runtime.imu_device()`` where the source has no (emulated) chip."""

    def __init__(self):
        self.offsets = bytes(range(22))
        self.written: list[bytes] = []
        self.levels = CalibLevels(3, 3, 3, 3)

    def calibration_levels(self) -> CalibLevels:
        return self.levels

    def get_offsets(self) -> bytes:
        return self.offsets

    def set_offsets(self, b: bytes) -> None:
        self.written.append(bytes(b))


class PacedFakeRig:
    """A minimal real-time rig (100 Hz IMU at rest, 30 fps noise frames), used only if the
    simulator is not importable. Frames carry a ground truth so truth fields are exercised."""

    def __init__(self, duration_s: float | None = None):
        from fusion.geometry import Pose

        self.calibration = Calibration()
        self.tagmap = TagMap()
        self._closed = threading.Event()
        self._duration = duration_s
        self._rng = np.random.default_rng(0)
        self._truth = Pose(np.eye(3), np.array([0.0, 0.0, 1.5]))
        self.device = FakeBno055()

    def imu_device(self):
        return self.device

    def events(self):
        t0 = time.monotonic_ns()
        n_imu = n_frame = 0
        while not self._closed.is_set():
            t = time.monotonic_ns()
            if self._duration is not None and (t - t0) / 1e9 > self._duration:
                return
            while t0 + n_imu * 10_000_000 <= t:
                n_imu += 1
                yield ImuSample(t_ns=t0 + n_imu * 10_000_000, accel=np.array([0.0, 0.0, 9.81]),
                                gyro=np.zeros(3), mag=np.array([20.0, 0.0, -40.0]),
                                gravity=np.array([0.0, 0.0, 9.81]), calib=CalibLevels(3, 3, 3, 3))
            if t0 + n_frame * 33_333_333 <= t:
                n_frame += 1
                img = self._rng.integers(0, 255, (480, 640), dtype=np.uint8)
                yield Frame(t_ns=t, image=img, seq=n_frame, T_world_cam_true=self._truth)
            time.sleep(0.004)

    def status(self) -> dict:
        return {"state": "running", "kind": "fake"}

    def close(self) -> None:
        self._closed.set()


def make_rig(scenario: str = "tank", seed: int = 0):
    """The simulated rig in real time (the fallback fake only while the simulator is missing)."""
    try:
        from drivers.sim.rig import SimRig
    except ImportError:
        return PacedFakeRig()
    return SimRig(scenario, seed=seed, realtime=True)


@dataclass
class LiveServer:
    url: str
    app: object
    runtime: Runtime
    server: object
    thread: threading.Thread
    config_dir: Path

    def get(self, path: str, **kw) -> requests.Response:
        kw.setdefault("timeout", 10)
        return requests.get(self.url + path, **kw)

    def request(self, method: str, path: str, token: str | None = TOKEN, **kw) -> requests.Response:
        kw.setdefault("timeout", 10)
        headers = kw.pop("headers", {})
        if token:
            headers["Authorization"] = f"Bearer {token}"
        return requests.request(method, self.url + path, headers=headers, **kw)

    def wait_for(self, pred, timeout: float = 15.0, what: str = "condition"):
        t_end = time.monotonic() + timeout
        last = None
        while time.monotonic() < t_end:
            last = pred()
            if last:
                return last
            time.sleep(0.1)
        raise AssertionError(f"timed out waiting for {what} (last: {last!r})")

    def close(self) -> None:
        stop_wsgi_server(self.server, self.thread)
        self.runtime.stop()


def stop_wsgi_server(server, thread: threading.Thread | None = None) -> None:
    """Let running requests finish (streams end by ``max_s``), then close every socket.

    The sockets are closed in the server's own loop thread (through its trigger): closed from
    here, that thread's ``select`` could still be waiting on them and fail with EBADF.
    """
    server.task_dispatcher.shutdown(cancel_pending=True, timeout=5)
    if thread is None or not thread.is_alive():
        server.close()
        return
    closed = threading.Event()

    def close_all() -> None:
        for channel in list(server._map.values()):
            channel.close()
        closed.set()

    server.trigger.pull_trigger(close_all)
    closed.wait(5)
    thread.join(5)


def start_live_server(config_dir: Path, *, rig=None, auth: bool = True, extra: dict | None = None,
                      threads: int | None = None) -> LiveServer:
    """Runtime + app + waitress on a free port, serving in a background thread."""
    rig = rig or make_rig()
    store = CalibrationStore(config_dir / "calibration.json")
    runtime = Runtime(rig, store=store)
    runtime.start()
    config = {"AUTH": auth, "API_TOKEN": TOKEN if auth else None, "CONFIG_DIR": str(config_dir),
              "DATA_DIR": str(config_dir)}
    config.update(extra or {})
    app = create_app(config, runtime=runtime)
    port = free_port()
    server = create_wsgi_server(app, "127.0.0.1", port, threads=threads)
    thread = threading.Thread(target=server.run, name="waitress-test", daemon=True)
    thread.start()
    live = LiveServer(f"http://127.0.0.1:{port}", app, runtime, server, thread, config_dir)
    live.wait_for(lambda: _up(live), 10, "server up")
    return live


def _up(live: LiveServer) -> bool:
    try:
        return live.get("/api/v1/info", timeout=1).status_code == 200
    except requests.RequestException:
        return False


def read_sse(resp: requests.Response, max_events: int = 1000,
             max_s: float = 5.0) -> list[tuple[str, dict, float]]:
    """Parse an SSE response into (event, data, arrival time) until ``max_events`` or ``max_s``."""
    import json

    out: list[tuple[str, dict, float]] = []
    event, data = None, []
    t_end = time.monotonic() + max_s
    for raw in resp.iter_lines(chunk_size=1, decode_unicode=True):
        if raw is None:
            continue
        line = raw
        if line == "":
            if event is not None and data:
                out.append((event, json.loads("\n".join(data)), time.monotonic()))
            event, data = None, []
            if len(out) >= max_events or time.monotonic() > t_end:
                break
            continue
        if line.startswith(":"):
            if time.monotonic() > t_end:
                break
            continue
        field, _, value = line.partition(":")
        value = value[1:] if value.startswith(" ") else value
        if field == "event":
            event = value
        elif field == "data":
            data.append(value)
    return out
