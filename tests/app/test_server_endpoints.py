"""The server started for real (waitress, free port, simulated source), read with a real HTTP client."""

from __future__ import annotations

import threading
import time
from collections import Counter

import pytest
import requests

from tests.app.live_server import TOKEN, read_sse, start_live_server


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    srv = start_live_server(tmp_path_factory.mktemp("cfg"),
                            extra={"MAX_SSE_STREAMS": 4, "MAX_MJPEG_STREAMS": 2,
                                   # every client here is 127.0.0.1: the per-address share is the cap
                                   "MAX_SSE_STREAMS_PER_CLIENT": 4, "MAX_MJPEG_STREAMS_PER_CLIENT": 2})
    srv.wait_for(lambda: srv.get("/api/v1/imu").json()["sample"], 20, "a first IMU sample")
    srv.wait_for(lambda: srv.runtime.latest_frame(), 20, "a first frame")
    yield srv
    srv.close()


def test_page_and_assets_are_local(live):
    r = live.get("/")
    assert r.status_code == 200 and "text/html" in r.headers["Content-Type"]
    html = r.text
    assert "EventSource" not in html  # the page loads its scripts; they hold the one EventSource
    for asset in ("/static/js/common.js", "/static/js/dashboard.js", "/static/css/style.css"):
        assert asset in html
        assert live.get(asset).status_code == 200
    assert "http://" not in html and "https://" not in html
    js = live.get("/static/js/dashboard.js").text
    assert js.count("new EventSource(") == 1


def test_pose_imu_status_endpoints(live):
    imu = live.get("/api/v1/imu").json()["sample"]
    assert set(imu) >= {"t_ns", "accel", "gyro", "mag", "quat_wxyz", "gravity", "lin_accel", "temp_c",
                        "calib"}
    assert len(imu["accel"]) == 3 and len(imu["quat_wxyz"]) == 4
    t1 = imu["t_ns"]
    time.sleep(0.3)
    assert live.get("/api/v1/imu").json()["sample"]["t_ns"] > t1
    pose = live.get("/api/v1/pose").json()
    assert pose["frame"] == "world" and {"fused", "tag", "truth", "truth_error"} <= set(pose)
    st = live.get("/api/v1/status").json()
    assert st["state"] in ("running", "starting")
    assert {"imu", "camera", "detector", "filter", "recorder"} <= set(st["components"])
    assert st["rates"]["imu_hz"] > 50
    assert "cpu_percent" in st["telemetry"] and isinstance(st["warnings"], list)
    assert st["tags"]["suspect_moved"] == []  # the moved-tag watch: the simulated map is the truth
    if st["filter"] is not None and st["filter"].get("map_misfit"):  # ... and it fits itself
        assert st["filter"]["map_misfit"]["map_sigma_m"] == 0.0
    assert not any("does not fit itself" in w for w in st["warnings"])
    dets = live.get("/api/v1/detections").json()
    assert isinstance(dets["detections"], list)


def test_sse_named_events_batched(live):
    def enough(events) -> bool:  # at least 3 s, and every kind seen a few times (slower when loaded)
        n = Counter(e for e, _, _ in events)
        return bool(events) and (events[-1][2] - t0 >= 3.0 and n["imu"] >= 10 and n["status"] >= 2
                and n["detections"] >= 5)

    t0 = time.monotonic()
    with live.get("/api/v1/stream?max_s=60", stream=True, timeout=10) as r:
        assert r.status_code == 200 and r.headers["Content-Type"].startswith("text/event-stream")
        events = read_sse(r, max_s=60, until=enough)
    dur = time.monotonic() - t0
    names = Counter(e for e, _, _ in events)
    assert names["imu"] >= 10 and names["status"] >= 2 and names["detections"] >= 5
    rate = sum(names.values()) / dur
    assert rate <= 32, f"{rate:.1f} messages/s is more than the 10-30 batching allows"
    imu = [d for e, d, _ in events if e == "imu"]
    assert all("accel" in d and "calib" in d for d in imu)
    assert imu[-1]["t_ns"] > imu[0]["t_ns"]


def test_sse_event_filter_and_bad_name(live):
    with live.get("/api/v1/stream?events=imu&max_s=1", stream=True) as r:
        events = read_sse(r, max_s=1.5)
    assert events and {e for e, _, _ in events} == {"imu"}
    r = live.get("/api/v1/stream?events=bogus")
    assert r.status_code == 400 and "bogus" in r.json()["error"]


def test_sse_first_bytes_flush_promptly(live):
    """Waitress must not buffer the stream: the first events arrive well within a second."""
    t0 = time.monotonic()
    with live.get("/api/v1/stream?events=imu&max_s=2", stream=True) as r:
        events = read_sse(r, max_events=2, max_s=2)
    assert len(events) == 2
    assert events[1][2] - t0 < 1.0


def test_mjpeg_stream_has_jpeg_frames(live):
    with live.get("/api/v1/camera.mjpg?max_s=2&fps=10", stream=True) as r:
        assert r.status_code == 200
        ctype = r.headers["Content-Type"]
        assert ctype.startswith("multipart/x-mixed-replace") and "boundary=" in ctype
        t0 = time.monotonic()
        first = None
        buf = b""
        for chunk in r.iter_content(8192):
            if first is None:
                first = time.monotonic() - t0
            buf += chunk
    n = buf.count(b"\xff\xd8\xff")
    assert n >= 3, f"only {n} JPEG frames in 2 s"
    assert buf.count(b"--seaposeframe") == n
    assert first is not None and first < 1.0


def test_single_jpeg(live):
    r = live.get("/api/v1/camera.jpg?overlay=0")
    assert r.status_code == 200 and r.content[:3] == b"\xff\xd8\xff"
    assert live.get("/api/v1/camera.jpg?quality=5").status_code == 400


def test_preview_width_scales_frame_and_overlay(live):
    """A dashboard asks for its panel's width: the JPEG comes at that width (rounded up to the
    shared step), the same picture as the full frame scaled, overlay included."""
    import cv2
    import numpy as np

    from app.api.camera import WIDTH_STEP_PX

    full = cv2.imdecode(np.frombuffer(live.get("/api/v1/camera.jpg").content, np.uint8), cv2.IMREAD_COLOR)
    W = full.shape[1]
    r = live.get("/api/v1/camera.jpg?width=300")
    assert r.status_code == 200
    small = cv2.imdecode(np.frombuffer(r.content, np.uint8), cv2.IMREAD_COLOR)
    w = min(W, -(-300 // WIDTH_STEP_PX) * WIDTH_STEP_PX)
    assert small.shape[1] == w and abs(small.shape[0] - full.shape[0] * w / W) <= 1
    assert cv2.imdecode(np.frombuffer(live.get(f"/api/v1/camera.jpg?width={W + 999}").content, np.uint8),
                        cv2.IMREAD_COLOR).shape[1] == W  # never wider than the frame
    assert live.get("/api/v1/camera.jpg?width=-1").status_code == 400
    with live.get("/api/v1/camera.mjpg?max_s=1&width=320", stream=True) as resp:
        buf = b"".join(resp.iter_content(65536))
    a, b = buf.find(b"\xff\xd8\xff"), buf.find(b"\xff\xd9")
    frame = cv2.imdecode(np.frombuffer(buf[a:b + 2], np.uint8), cv2.IMREAD_COLOR)
    assert frame.shape[1] == min(W, 320)


def test_stream_cap_gives_clear_503_and_frees_slots(live):
    resps = [live.get("/api/v1/stream?events=status&max_s=4", stream=True) for _ in range(4)]
    try:
        assert all(r.status_code == 200 for r in resps)
        extra = live.get("/api/v1/stream?events=status&max_s=1")
        assert extra.status_code == 503
        assert "too many" in extra.json()["error"] and extra.headers.get("Retry-After")
        # Streams holding every slot must not starve plain requests.
        t0 = time.monotonic()
        assert live.get("/api/v1/status").status_code == 200
        assert time.monotonic() - t0 < 2.0
    finally:
        for r in resps:
            r.close()
    live.wait_for(lambda: live.get("/api/v1/status").json()["streams"]["open"]["sse"] == 0, 15,
                  "stream slots to be freed after clients left")


def test_many_streams_do_not_starve_rest(live):
    stop = threading.Event()
    errors: list[str] = []

    def watch(path: str) -> None:
        try:
            with live.get(path, stream=True, timeout=10) as r:
                for _ in r.iter_content(4096):
                    if stop.is_set():
                        break
        except requests.RequestException as exc:
            errors.append(str(exc))

    threads = [threading.Thread(target=watch, args=("/api/v1/stream?max_s=4",)) for _ in range(3)]
    threads += [threading.Thread(target=watch, args=("/api/v1/camera.mjpg?max_s=4&fps=15",))
                for _ in range(2)]
    for t in threads:
        t.start()
    time.sleep(0.5)
    lat = []
    for _ in range(20):
        t0 = time.monotonic()
        assert live.get("/api/v1/pose").status_code == 200
        lat.append(time.monotonic() - t0)
    stop.set()
    for t in threads:
        t.join(10)
    assert not errors
    assert max(lat) < 1.0, f"REST latency {max(lat):.2f} s with streams open"


def test_errors_are_json_4xx(live):
    r = live.get("/api/v1/nope")
    assert r.status_code == 404 and r.json()["error"]
    r = live.request("DELETE", "/api/v1/pose")
    assert r.status_code == 405 and r.json()["error"]
    r = live.request("PUT", "/api/v1/calibration", data="{not json",
                     headers={"Content-Type": "application/json"})
    assert r.status_code == 400 and "JSON" in r.json()["error"]
    r = live.get("/api/v1/camera.mjpg?fps=abc")
    assert r.status_code == 400 and "fps" in r.json()["error"]


def test_token_flow(live):
    assert live.request("POST", "/api/v1/auth/check", token=None).status_code == 401
    assert live.request("POST", "/api/v1/auth/check", token="wrong").status_code == 401
    r = live.request("POST", "/api/v1/auth/check", token=TOKEN)
    assert r.status_code == 200 and r.json()["ok"]
    assert live.get("/api/v1/info").json()["auth"] is True


def test_a_stalled_client_slows_no_one(live):
    """A video client that stops reading must not slow other clients or the pipeline."""
    base = live.get("/api/v1/status").json()["rates"]
    stalled = live.get("/api/v1/camera.mjpg?max_s=8", stream=True)  # never read
    stalled_sse = live.get("/api/v1/stream?max_s=8", stream=True)
    try:
        time.sleep(2.0)  # its socket and waitress buffers fill up
        # Served beside the stalled ones: video and events keep coming. The bounds are counts
        # within generous windows, not rates: a loaded host makes a correct server slower, while
        # a server whose threads the stalled clients hold sends nothing at all.
        t0 = time.monotonic()
        with live.get("/api/v1/camera.mjpg?max_s=3&fps=10", stream=True) as r:
            buf = b"".join(r.iter_content(65536))
        n = buf.count(b"--seaposeframe")
        assert n >= 3, f"{n} frames in {time.monotonic() - t0:.1f} s next to a stalled client"
        with live.get("/api/v1/stream?events=imu&max_s=30", stream=True) as r:
            events = read_sse(r, max_events=10, max_s=30)
        assert len(events) >= 10
        rates = live.get("/api/v1/status").json()["rates"]
        assert rates["imu_hz"] >= 0.5 * base["imu_hz"]  # the pipeline is not held up either
    finally:
        stalled.close()
        stalled_sse.close()
