"""Load test: many SSE, MJPEG and REST clients at once against the simulated rig; the pipeline must not care.

``run_benchmark`` starts the runtime and waitress in this process, measures the pipeline
alone (baseline), then again while a *separate* client process (``python -m app.loadtest
clients``) holds ``sse`` SSE streams and ``mjpeg`` MJPEG streams open and sends ``rest_rps``
REST requests a second, so the clients' own CPU use does not share this interpreter's lock.
"""

from __future__ import annotations

import argparse
import json
import logging
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

log = logging.getLogger(__name__)

REST_PATHS = ("/api/v1/pose", "/api/v1/imu", "/api/v1/status", "/api/v1/detections")


def _pct(values: list[float], q: float) -> float | None:
    if not values:
        return None
    v = sorted(values)
    return v[min(len(v) - 1, int(round(q * (len(v) - 1))))]


# -- clients (run in their own process) -------------------------------------------------------------
def run_clients(url: str, duration_s: float, *, sse: int = 10, mjpeg: int = 3,
                rest_rps: float = 20.0) -> dict:
    """Hold ``sse`` + ``mjpeg`` streams open and send ``rest_rps`` REST GETs a second for ``duration_s``.

    Returns
    -------
    dict
        ``errors`` (list of str), ``sse_events`` per client, ``mjpeg_frames`` per client,
        ``rest`` {count, errors, p50_ms, p95_ms, max_ms}.
    """
    import requests

    errors: list[str] = []
    sse_counts = [0] * sse
    mjpeg_counts = [0] * mjpeg
    t_end = time.monotonic() + duration_s
    lock = threading.Lock()

    def err(msg: str) -> None:
        with lock:
            errors.append(msg)

    def sse_client(i: int) -> None:
        try:
            with requests.get(f"{url}/api/v1/stream?max_s={duration_s + 1}", stream=True, timeout=10) as r:
                if r.status_code != 200:
                    err(f"sse {i}: HTTP {r.status_code}")
                    return
                for line in r.iter_lines(chunk_size=256):
                    if line.startswith(b"event:"):
                        sse_counts[i] += 1
                    if time.monotonic() > t_end:
                        break
        except requests.RequestException as exc:
            err(f"sse {i}: {exc}")

    def mjpeg_client(i: int) -> None:
        try:
            mjpeg_url = f"{url}/api/v1/camera.mjpg?max_s={duration_s + 1}"
            with requests.get(mjpeg_url, stream=True, timeout=10) as r:
                if r.status_code != 200:
                    err(f"mjpeg {i}: HTTP {r.status_code}")
                    return
                for chunk in r.iter_content(65536):
                    mjpeg_counts[i] += chunk.count(b"--seaposeframe")
                    if time.monotonic() > t_end:
                        break
        except requests.RequestException as exc:
            err(f"mjpeg {i}: {exc}")

    lat_ms: list[float] = []
    rest_errors = [0]

    def rest_client() -> None:
        s = requests.Session()
        period = 1.0 / rest_rps
        n = 0
        t0 = time.monotonic()
        while time.monotonic() < t_end:
            path = REST_PATHS[n % len(REST_PATHS)]
            t = time.monotonic()
            try:
                r = s.get(url + path, timeout=10)
                dt = (time.monotonic() - t) * 1e3
                if r.status_code != 200:
                    rest_errors[0] += 1
                    err(f"rest {path}: HTTP {r.status_code}")
                else:
                    lat_ms.append(dt)
            except requests.RequestException as exc:
                rest_errors[0] += 1
                err(f"rest {path}: {exc}")
            n += 1
            delay = t0 + n * period - time.monotonic()
            if delay > 0:
                time.sleep(delay)

    threads = [threading.Thread(target=sse_client, args=(i,), daemon=True) for i in range(sse)]
    threads += [threading.Thread(target=mjpeg_client, args=(i,), daemon=True) for i in range(mjpeg)]
    threads.append(threading.Thread(target=rest_client, daemon=True))
    for t in threads:
        t.start()
    for t in threads:
        t.join(duration_s + 20)
    return {
        "duration_s": duration_s,
        "errors": errors[:50],
        "n_errors": len(errors),
        "sse_events": sse_counts,
        "mjpeg_frames": mjpeg_counts,
        "rest": {"count": len(lat_ms) + rest_errors[0], "errors": rest_errors[0],
                 "rate_rps": round((len(lat_ms) + rest_errors[0]) / duration_s, 2),
                 "p50_ms": _round(_pct(lat_ms, 0.5)), "p95_ms": _round(_pct(lat_ms, 0.95)),
                 "max_ms": _round(max(lat_ms) if lat_ms else None)},
    }


def _round(v: float | None, nd: int = 2) -> float | None:
    return None if v is None else round(v, nd)


# -- the pipeline, watched from inside the server process -------------------------------------------
class PipelineProbe:
    """Samples the runtime at 10 Hz: IMU and frame rates, per-frame processing time, pose age."""

    def __init__(self, runtime):
        self.runtime = runtime
        self.samples: list[dict] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def start(self) -> PipelineProbe:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(2)

    def _run(self) -> None:
        rt = self.runtime
        while not self._stop.wait(0.1):
            snap = rt.snapshot()
            frame = snap.get("frame") or {}
            imu = snap.get("imu") or {}
            now_ns = time.monotonic_ns()
            n = (rt._pipeline.n_imu, rt._pipeline.n_frames)
            self.samples.append({"t": time.monotonic(), "n_imu": n[0], "n_frames": n[1],
                                 "frame_ms": (frame.get("detect_ms") or 0) + (frame.get("pose_ms") or 0),
                                 "imu_age_ms": (now_ns - imu["t_ns"]) / 1e6 if imu.get("t_ns") else None})

    def summary(self, t_from: float, t_to: float) -> dict:
        """Rates over the window; ``imu_lag_ms``: how stale the newest IMU sample was when looked at,
        relative to the freshest seen in the whole run (the source's clock origin is its own)."""
        s = [x for x in self.samples if t_from <= x["t"] <= t_to]
        if len(s) < 2:
            return {}
        dt = s[-1]["t"] - s[0]["t"]
        all_ages = [x["imu_age_ms"] for x in self.samples if x["imu_age_ms"] is not None]
        a0 = min(all_ages) if all_ages else 0.0
        ages = [x["imu_age_ms"] - a0 for x in s if x["imu_age_ms"] is not None]
        frame_ms = [x["frame_ms"] for x in s if x["frame_ms"]]
        return {
            "imu_hz": round((s[-1]["n_imu"] - s[0]["n_imu"]) / dt, 2),
            "frames_hz": round((s[-1]["n_frames"] - s[0]["n_frames"]) / dt, 2),
            "frame_processing_ms_median": _round(statistics.median(frame_ms) if frame_ms else None),
            "imu_lag_ms_median": _round(statistics.median(ages) if ages else None),
            "imu_lag_ms_p95": _round(_pct(ages, 0.95)),
        }


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run_benchmark(duration_s: float = 60.0, *, baseline_s: float = 15.0, sse: int = 10, mjpeg: int = 3,
                  rest_rps: float = 20.0, source: str = "sim", rig=None) -> dict:
    """Baseline, then load, against a fresh server on a free loopback port; returns the figures."""
    from app.compose import build_runtime
    from app.config import Config
    from app.server import create_app, create_wsgi_server
    from calibration_store.store import CalibrationStore
    from drivers.registry import open_rig

    tmp = Path(tempfile.mkdtemp(prefix="seapose-load-"))
    rig = rig if rig is not None else open_rig(source, seed=0)
    runtime = build_runtime(Config(), rig, store=CalibrationStore(tmp / "calibration.json"))
    runtime.start()
    app = create_app(overrides={
        "AUTH": True, "API_TOKEN": "loadtest-token-0000000000", "CONFIG_DIR": str(tmp),
        "DATA_DIR": str(tmp), "RECORDINGS_DIR": str(tmp), "MAX_SSE_STREAMS": max(16, sse + 2),
        "MAX_MJPEG_STREAMS": max(6, mjpeg + 1),
        # every simulated client is 127.0.0.1: the per-address share is the whole cap
        "MAX_SSE_STREAMS_PER_CLIENT": max(16, sse + 2),
        "MAX_MJPEG_STREAMS_PER_CLIENT": max(6, mjpeg + 1)}, runtime=runtime)
    port = _free_port()
    server = create_wsgi_server(app, "127.0.0.1", port)
    th = threading.Thread(target=server.run, daemon=True)
    th.start()
    url = f"http://127.0.0.1:{port}"
    probe = PipelineProbe(runtime).start()
    try:
        time.sleep(min(3.0, baseline_s / 3))  # warm-up
        t_b0 = time.monotonic()
        time.sleep(baseline_s)
        t_b1 = time.monotonic()
        cmd = [sys.executable, "-m", "app.loadtest", "clients", "--url", url, "--duration", str(duration_s),
               "--sse", str(sse), "--mjpeg", str(mjpeg), "--rest-rps", str(rest_rps)]
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)
        t_l0 = time.monotonic() + 1.0  # let the clients connect
        out, _ = proc.communicate(timeout=duration_s + 60)
        t_l1 = time.monotonic() - 0.5
        clients = json.loads(out.strip().splitlines()[-1]) if out.strip() else {"n_errors": 1,
                                                                               "errors": ["no client report"]}
        stream_stats = app.extensions["seapose.hub"].stats()
    finally:
        probe.stop()
        server.task_dispatcher.shutdown(cancel_pending=True, timeout=5)
        server.close()
        runtime.stop()
    return {
        "load": {"sse_clients": sse, "mjpeg_clients": mjpeg, "rest_rps": rest_rps, "duration_s": duration_s},
        "baseline": probe.summary(t_b0, t_b1),
        "under_load": probe.summary(t_l0, t_l1),
        "clients": clients,
        "server_streams": stream_stats,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m app.loadtest", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="mode", required=True)
    c = sub.add_parser("clients", help="only the clients, against --url")
    c.add_argument("--url", required=True)
    b = sub.add_parser("bench", help="start a server on the simulated rig and load it")
    for q in (c, b):
        q.add_argument("--duration", type=float, default=60.0)
        q.add_argument("--sse", type=int, default=10)
        q.add_argument("--mjpeg", type=int, default=3)
        q.add_argument("--rest-rps", type=float, default=20.0)
    b.add_argument("--baseline", type=float, default=15.0)
    b.add_argument("--source", default="sim")
    args = p.parse_args(argv)
    if args.mode == "clients":
        if not args.url.startswith(("http://127.", "http://localhost", "http://[::1]")):
            p.error("the load clients only target this machine (loopback)")
        res = run_clients(args.url, args.duration, sse=args.sse, mjpeg=args.mjpeg, rest_rps=args.rest_rps)
    else:
        logging.basicConfig(level=logging.WARNING, stream=sys.stderr)
        res = run_benchmark(args.duration, baseline_s=args.baseline, sse=args.sse, mjpeg=args.mjpeg,
                            rest_rps=args.rest_rps, source=args.source)
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
