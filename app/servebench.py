"""CPU per frame of ``seapose serve`` against ``seapose replay`` on one recording, with 0..N dashboards.

``run_serve_bench`` (``seapose bench --only serve``) writes a simulated tank recording, then for
each client count starts a *child process* that serves it (the real WSGI app on loopback, the
source ``replay:REC`` at real time, the 3D view on) and measures itself: process CPU time over
frames processed in a fixed window after a warm-up, CPU per thread (by thread name) and the frame
and IMU rates. The dashboards (SSE + MJPEG + the 3D view's websocket) run in *this* process, so
their own CPU is not counted. A second child runs ``seapose replay``'s pipeline on the same file
as fast as it goes and reports the same figures (start-up excluded). Every measurement is
repeated; CPU time, not wall time, is what compares on a loaded machine.

``python -m app.servebench serve|replay REC ...`` is the child's entry point (JSON on stdout).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

log = logging.getLogger(__name__)


# -- measurement inside a process --------------------------------------------------------------------
def _thread_cpu() -> dict[int, float]:
    """CPU seconds (user + system) of each thread of this process, by native id."""
    import psutil

    return {t.id: t.user_time + t.system_time for t in psutil.Process().threads()}


def _names() -> dict[int, str]:
    return {t.native_id: t.name for t in threading.enumerate() if t.native_id is not None}


def _by_name(before: dict[int, float], after: dict[int, float], names: dict[int, str]) -> dict[str, float]:
    """CPU seconds spent in the window per thread name (waitress workers and the like summed)."""
    out: dict[str, float] = {}
    for tid, t1 in after.items():
        dt = t1 - before.get(tid, 0.0)
        if dt <= 0:
            continue
        name = names.get(tid, "native")  # a thread Python did not start (a library's)
        # numbered pool threads (waitress-0, ThreadPoolExecutor-0_1, Thread-3 (...)) count as one
        key = name.split(" (")[0].rstrip("0123456789_-") or name
        out[key] = out.get(key, 0.0) + dt
    return out


def _shares(cpu_by_name: dict[str, float], total: float) -> dict[str, float]:
    if total <= 0:
        return {}
    return {k: round(v / total, 3) for k, v in sorted(cpu_by_name.items(), key=lambda kv: -kv[1])
            if v / total >= 0.005}


def _result(cpu_s: float, wall_s: float, frames: int, imu: int, cpu_by_name: dict[str, float]) -> dict:
    return {"cpu_s": round(cpu_s, 3), "wall_s": round(wall_s, 3), "frames": frames, "imu_samples": imu,
            "cpu_ms_per_frame": round(cpu_s / frames * 1e3, 3) if frames else None,
            "frame_hz": round(frames / wall_s, 2) if wall_s > 0 else None,
            "imu_hz": round(imu / wall_s, 2) if wall_s > 0 else None,
            "cpu_core_share": round(cpu_s / wall_s, 3) if wall_s > 0 else None,
            "threads": _shares(cpu_by_name, cpu_s)}


def child_replay(rec: Path) -> dict:
    """``seapose replay``'s pipeline (the same options, no output file) on ``rec``, start-up excluded."""
    from app.compose import pipeline_options, run_with_outputs
    from app.config import load_config
    from drivers.recording.replay import ReplayRig

    options = pipeline_options(load_config(None), dead_reckoning=True)
    rig = ReplayRig(rec)
    th0, c0, w0 = _thread_cpu(), time.process_time(), time.perf_counter()
    names: dict[int, str] = {}
    # the decoder thread ends with the replay: name threads while they live
    stop = threading.Event()

    def watch() -> None:
        while not stop.wait(0.2):
            names.update(_names())

    watcher = threading.Thread(target=watch, name="bench-watch", daemon=True)
    watcher.start()
    res = run_with_outputs(rig, [], options=options)
    th1, c1, w1 = _thread_cpu(), time.process_time(), time.perf_counter()
    stop.set()
    names.update(_names())
    s = res.summary
    out = _result(c1 - c0, w1 - w0, s["frames"], s["imu_samples"], _by_name(th0, th1, names))
    out["accuracy_fused_rmse_m"] = (s.get("accuracy") or {}).get("fused", {}).get("position_rmse_m")
    return out


PROBE_ITERATIONS = 1_000_000
# The dashboard asks for its video panel's width in device pixels (about 640 on a laptop at a device
# pixel ratio of 1: the panel is half the window) at 15 frames a second (static/js/dashboard.js);
# the bench's dashboards ask the same.
DASHBOARD_VIDEO_PX = 640
DASHBOARD_VIDEO_FPS = 15


def host_probe() -> float:
    """CPU milliseconds of a fixed pure-Python loop (``PROBE_ITERATIONS`` additions) in this process.

    On a shared virtual machine CPU time itself stretches with the host's load (the same replay
    measured 5.8 ms a frame quiet and 22 ms at load 7 on this 2-core host): a run's probe says
    how fast the host was, so figures measured at different loads can be read against each other.
    """
    t0 = time.process_time()
    total = 0
    for i in range(PROBE_ITERATIONS):
        total += i
    return (time.process_time() - t0) * 1e3


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def child_serve(rec: Path, warmup_s: float, window_s: float) -> None:
    """Serve ``rec`` on loopback; print ``{"port", "viser_port"}``, then after ``warmup_s`` (the
    dashboards connect meanwhile) measure ``window_s`` seconds and print the result."""
    from app.compose import build_server
    from app.config import load_config
    from app.server import create_wsgi_server

    viser_port = _free_port()
    cfg = load_config(None, overrides={"source.kind": "replay", "source.replay": str(rec),
                                       "server.host": "127.0.0.1", "server.auth": False,
                                       "server.viser_port": viser_port})
    built = build_server(cfg)
    server = create_wsgi_server(built.app, "127.0.0.1", 0)
    threading.Thread(target=server.run, name="waitress-main", daemon=True).start()
    print(json.dumps({"port": server.effective_port,
                      "viser_port": built.viz.port if built.viz is not None else None}), flush=True)
    time.sleep(warmup_s)
    pipe = built.runtime._pipeline  # noqa: SLF001 - the bench reads the counters it measures against
    f0, i0 = pipe.n_frames, pipe.n_imu
    th0, c0, w0 = _thread_cpu(), time.process_time(), time.perf_counter()
    time.sleep(window_s)
    th1, c1, w1 = _thread_cpu(), time.process_time(), time.perf_counter()
    f1, i1 = pipe.n_frames, pipe.n_imu
    out = _result(c1 - c0, w1 - w0, f1 - f0, i1 - i0, _by_name(th0, th1, _names()))
    out["state"] = built.runtime.status()["state"]
    print(json.dumps(out), flush=True)
    sys.stdin.read()  # serve on until the dashboards have gone (they would count our exit as errors)
    built.close()
    os._exit(0)  # waitress and viser threads need not wind down: the figures are out


# -- dashboards (in the parent process) --------------------------------------------------------------
class Dashboard:
    """What one browser tab on the dashboard holds open: the SSE stream, the MJPEG stream and the
    3D view's websocket (a plain websockets client: viser then sends it the scene)."""

    def __init__(self, port: int, viser_port: int | None, seconds: float):
        self.counts = {"sse_events": 0, "mjpeg_frames": 0, "viser_messages": 0}
        self.errors: list[str] = []
        self._url = f"http://127.0.0.1:{port}"
        self._viser_port = viser_port
        self._seconds = seconds
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=f, daemon=True, name=f"bench-{f.__name__}")
                         for f in (self._sse, self._mjpeg, self._viser)]

    def start(self) -> None:
        for t in self._threads:
            t.start()

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(5.0)

    def _sse(self) -> None:
        import requests

        try:
            with requests.get(f"{self._url}/api/v1/stream?max_s={self._seconds:.0f}", stream=True,
                              timeout=10) as r:
                r.raise_for_status()
                for line in r.iter_lines(chunk_size=512):
                    if line.startswith(b"event:"):
                        self.counts["sse_events"] += 1
                    if self._stop.is_set():
                        return
        except Exception as exc:  # noqa: BLE001 - reported in the result, never fatal
            self.errors.append(f"sse: {exc}")

    def _mjpeg(self) -> None:
        import requests

        try:
            url = (f"{self._url}/api/v1/camera.mjpg?max_s={self._seconds:.0f}&width={DASHBOARD_VIDEO_PX}"
                   f"&fps={DASHBOARD_VIDEO_FPS}")
            with requests.get(url, stream=True, timeout=10) as r:
                r.raise_for_status()
                for chunk in r.iter_content(65536):
                    self.counts["mjpeg_frames"] += chunk.count(b"--seaposeframe")
                    if self._stop.is_set():
                        return
        except Exception as exc:  # noqa: BLE001
            self.errors.append(f"mjpeg: {exc}")

    def _viser(self) -> None:
        if self._viser_port is None:
            return
        import viser
        from websockets.sync.client import connect

        try:
            with connect(f"ws://127.0.0.1:{self._viser_port}", max_size=None,
                         subprotocols=[f"viser-v{viser.__version__}"]) as ws:
                ws.send(viser_hello())
                while not self._stop.is_set():
                    try:
                        ws.recv(timeout=0.5)
                        self.counts["viser_messages"] += 1
                    except TimeoutError:
                        continue
        except Exception as exc:  # noqa: BLE001
            self.errors.append(f"viser: {exc}")


def viser_hello() -> bytes:
    """The first message a browser's 3D view sends (its camera): viser counts a connection as a
    client only from then on, so a bench or test client must send it too."""
    import msgspec
    from viser import _messages as vm

    msg = vm.ViewerCameraMessage(wxyz=(1.0, 0.0, 0.0, 0.0), position=(0.0, 0.0, -3.0), fov=1.0, near=0.01,
                                 far=100.0, image_height=480, image_width=640, look_at=(0.0, 0.0, 0.0),
                                 up_direction=(0.0, 0.0, 1.0))
    return msgspec.msgpack.encode(msg.as_serializable_dict())


def _child(args: list[str]) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(Path(__file__).resolve().parents[1]),
                                                       os.environ.get("PYTHONPATH", "")])}
    return subprocess.Popen([sys.executable, "-m", "app.servebench", *args], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, env=env, text=True)


def _read_json(proc: subprocess.Popen, timeout: float) -> dict:
    """Next JSON line of ``proc``'s stdout (RuntimeError if it ends or ``timeout`` passes first)."""
    box: list[dict] = []

    def read() -> None:
        # libraries may print banners (viser does): the result is the next line that is a JSON object
        for line in proc.stdout:
            if line.startswith("{"):
                box.append(json.loads(line))
                return

    t = threading.Thread(target=read, daemon=True)
    t.start()
    t.join(timeout)
    if not box:
        proc.kill()
        raise RuntimeError(f"bench child gave no result within {timeout:.0f} s (exit {proc.poll()})")
    return box[0]


def measure_replay(rec: Path) -> dict:
    proc = _child(["replay", str(rec)])
    try:
        return _read_json(proc, 600)
    finally:
        proc.stdin.close()
        proc.wait(10)


def measure_serve(rec: Path, clients: int, warmup_s: float, window_s: float) -> dict:
    proc = _child(["serve", str(rec), "--warmup", str(warmup_s), "--window", str(window_s)])
    dashboards: list[Dashboard] = []
    try:
        ports = _read_json(proc, 120)
        dashboards = [Dashboard(ports["port"], ports["viser_port"], warmup_s + window_s + 5)
                      for _ in range(clients)]
        for d in dashboards:
            d.start()
        out = _read_json(proc, warmup_s + window_s + 60)
    finally:
        for d in dashboards:
            d.close()
        proc.stdin.close()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            pass
        if proc.poll() is None:
            proc.kill()
        proc.wait(10)
    if dashboards:
        out["per_client"] = {k: round(sum(d.counts[k] for d in dashboards) / len(dashboards) / window_s, 1)
                             for k in dashboards[0].counts}
        out["per_client"]["unit"] = "messages per second (whole connection time over the window)"
        errors = [e for d in dashboards for e in d.errors]
        if errors:
            out["client_errors"] = errors[:5]
    return out


def write_tank_recording(path: Path, seconds: float, seed: int) -> None:
    from app.commands.simulate import record_sim
    from drivers.sim.rig import SimRig

    record_sim(SimRig("tank", seed=seed, duration_s=seconds, realtime=False), path)


def run_serve_bench(quick: bool, seed: int, *, clients: tuple[int, ...] = (0, 1, 3),
                    repeats: int | None = None, recording: Path | None = None) -> dict:
    """The ``serve`` part of ``seapose bench`` (see the module docstring); ``recording``: a tank
    recording to use instead of a new one (at least warm-up + window + 2 s long)."""
    warmup_s, window_s = (3.0, 8.0) if quick else (4.0, 20.0)
    repeats = repeats or (1 if quick else 2)
    seconds = warmup_s + window_s + 6.0
    out: dict = {"recording_s": seconds if recording is None else None, "warmup_s": warmup_s,
                 "window_s": window_s, "repeats": repeats}
    with tempfile.TemporaryDirectory(prefix="seapose-bench-serve-") as tmp:
        rec = recording
        if rec is None:
            rec = Path(tmp) / "tank.mcap"
            write_tank_recording(rec, seconds, seed)
        runs: dict[str, list[dict]] = {"replay": []}
        for n in clients:
            runs[f"serve_{n}_clients"] = []
        probes: list[float] = []
        for _ in range(repeats):
            probes.append(round(host_probe(), 1))
            runs["replay"].append(measure_replay(rec))
            for n in clients:
                probes.append(round(host_probe(), 1))
                runs[f"serve_{n}_clients"].append(measure_serve(rec, n, warmup_s, window_s))
        probes.append(round(host_probe(), 1))
    out["host_probe_ms"] = probes
    for name, rs in runs.items():
        per = [r["cpu_ms_per_frame"] for r in rs if r.get("cpu_ms_per_frame")]
        out[name] = {"cpu_ms_per_frame": round(min(per), 3) if per else None,
                     "cpu_ms_per_frame_median": round(statistics.median(per), 3) if per else None,
                     "cpu_ms_per_frame_runs": per, "last_run": rs[-1]}
    base = out["replay"]["cpu_ms_per_frame"]
    for n in clients:
        v = out[f"serve_{n}_clients"]["cpu_ms_per_frame"]
        out[f"serve_{n}_clients"]["ratio_to_replay"] = round(v / base, 2) if v and base else None
    out["note"] = ("cpu_ms_per_frame: process CPU time (all threads) over frames processed; the least of "
                   "the repeats (the machine's other load only adds); serve at real time, replay as fast "
                   "as it goes, both start-up excluded; dashboards run in the bench process; "
                   f"host_probe_ms: CPU time of {PROBE_ITERATIONS} Python additions before each run and "
                   "after the last (larger: a slower, busier host)")
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m app.servebench", description=__doc__.splitlines()[0])
    p.add_argument("mode", choices=("serve", "replay"))
    p.add_argument("recording", type=Path)
    p.add_argument("--warmup", type=float, default=4.0)
    p.add_argument("--window", type=float, default=20.0)
    a = p.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    if a.mode == "replay":
        print(json.dumps(child_replay(a.recording)), flush=True)
    else:
        child_serve(a.recording, a.warmup, a.window)
    return 0


if __name__ == "__main__":
    sys.exit(main())
