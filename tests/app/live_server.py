"""A real waitress server on a free port over the simulated rig, for the server tests (the `live` fixture of
tests/app/conftest.py is one per module; `start_live_server` for other set-ups)."""

from __future__ import annotations

import socket
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import requests

from app.compose import build_runtime
from app.config import Config
from app.server import create_app, create_wsgi_server
from calibration_store.store import CalibrationStore
from drivers.sim.rig import SimRig

TOKEN = "test-token-0123456789abcdef"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def make_rig(scenario: str = "tank", seed: int = 0) -> SimRig:
    """The simulated rig in real time."""
    return SimRig(scenario, seed=seed, realtime=True)


def wait_for(pred, timeout: float = 15.0, what: str = "condition"):
    """Poll ``pred`` until it returns something truthy, or fail after ``timeout`` s (a deadline
    for a loaded machine, not a timing bound)."""
    t_end = time.monotonic() + timeout
    last = None
    while time.monotonic() < t_end:
        last = pred()
        if last:
            return last
        time.sleep(0.1)
    raise AssertionError(f"timed out waiting for {what} (last: {last!r})")


@dataclass
class LiveServer:
    url: str
    app: object
    runtime: object  # app.runtime.Runtime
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
        return wait_for(pred, timeout, what)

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
    runtime = build_runtime(Config(), rig, store=store)
    runtime.start()
    config = {"AUTH": auth, "API_TOKEN": TOKEN if auth else None, "CONFIG_DIR": str(config_dir),
              "DATA_DIR": str(config_dir)}
    config.update(extra or {})
    app = create_app(overrides=config, runtime=runtime)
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


def read_sse(resp: requests.Response, max_events: int = 1000, max_s: float = 5.0,
             until=None) -> list[tuple[str, dict, float]]:
    """Parse an SSE response into (event, data, arrival time) until ``max_events``, ``max_s`` or
    ``until(events)`` is true (a condition, so that a slow, loaded host only takes longer)."""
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
            if len(out) >= max_events or time.monotonic() > t_end or (until is not None and until(out)):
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
