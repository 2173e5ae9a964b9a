"""Unit tests of the server's parts: token file, SSE coalescing, caps, overlays, thinning, telemetry."""

from __future__ import annotations

import json
import math
import os
import stat
import threading
import time

import numpy as np
import pytest

from app.auth import load_or_create_token, token_matches
from app.outputs.viz3d import ThinnedTrack
from app.overlay import draw_overlay, encode_jpeg, pose_text
from app.runtime import Broadcaster
from app.streams import StreamHub, StreamLimitReached, sse_events, sse_message
from app.telemetry import Telemetry, warnings_for


def test_token_made_once_mode_0600_and_reused(tmp_path):
    tok, created = load_or_create_token(tmp_path / "cfg")
    assert created and len(tok) >= 24
    path = tmp_path / "cfg" / "api_token"
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    tok2, created2 = load_or_create_token(tmp_path / "cfg")
    assert tok2 == tok and not created2
    os.chmod(path, 0o644)
    load_or_create_token(tmp_path / "cfg")
    assert stat.S_IMODE(path.stat().st_mode) == 0o600


def test_token_compare():
    assert token_matches("abc", "Bearer abc") and token_matches("abc", "bearer abc")
    for bad in (None, "", "abc", "Bearer", "Bearer abd", "Basic abc", "Bearer abcd"):
        assert not token_matches("abc", bad)
    assert not token_matches(None, "Bearer x") and not token_matches("", "Bearer ")


def test_sse_message_format_and_nan():
    m = sse_message("pose", {"x": float("nan"), "y": [1.0, float("inf")]}, 7).decode()
    head, data = m.split("data: ")
    assert head == "event: pose\nid: 7\n" and m.endswith("\n\n")
    assert json.loads(data) == {"x": None, "y": [1.0, None]}


def test_a_published_payload_is_encoded_once_for_every_subscriber():
    bus = Broadcaster()
    subs = [bus.subscribe(4) for _ in range(3)]
    bus.publish("pose", {"x": 1.5})
    items = [s.get(0.0) for s in subs]
    assert all(it[1] is items[0][1] for it in items)  # one shared message
    first = sse_message("pose", items[0][1], 1)
    assert items[0][1].sse_body == '{"x":1.5}'
    items[0][1].sse_body = '{"x":"kept"}'  # the others reuse the stored encoding
    assert sse_message("pose", items[1][1], 2).endswith(b'data: {"x":"kept"}\n\n')
    assert first.endswith(b'data: {"x":1.5}\n\n')
    bus.publish("pose", {"x": 2.0})
    for s in subs:
        s.close()
    bus.publish("pose", {"x": 3.0})  # nobody listens: nothing is queued
    assert bus.n_subscribers == 0


def test_sse_coalesces_per_name_and_drops_oldest():
    bus = Broadcaster()
    stop = threading.Event()
    gen = sse_events(lambda: bus.subscribe(8), lambda s: s.close(), rates_hz={"imu": 5.0, "status": 1.0},
                     stop=stop, max_duration_s=1.05)
    assert next(gen).startswith(b"retry:")
    subscribed = threading.Event()

    def produce():
        while bus.n_subscribers == 0:
            threading.Event().wait(0.005)
        subscribed.set()
        for i in range(100):  # 100 Hz for 1 s
            bus.publish("imu", {"i": i})
            bus.publish("other", {"i": i})
            threading.Event().wait(0.01)

    th = threading.Thread(target=produce)
    th.start()
    # a chunk holds every message due at once: split it into messages
    msgs = [m for chunk in gen if not chunk.startswith(b":") for m in chunk.decode().split("\n\n") if m]
    th.join()
    assert subscribed.is_set()
    imu = [m for m in msgs if m.startswith("event: imu")]
    assert 3 <= len(imu) <= 7, len(imu)  # at most 5/s (plus the first one)
    assert not any(m.startswith("event: other") for m in msgs)
    last = json.loads(imu[-1].split("data: ")[1])
    assert last["i"] >= 80  # the newest value, not a stale one
    assert bus.n_subscribers == 0  # unsubscribed when the stream ended


def test_stream_hub_caps():
    hub = StreamHub({"sse": 2})
    a, _b = hub.acquire("sse"), hub.acquire("sse")
    with pytest.raises(StreamLimitReached, match="limit 2"):
        hub.acquire("sse")
    hub.release(a)
    hub.release(a)  # a second release (client gone and generator closed) frees nothing more
    hub.acquire("sse")
    with pytest.raises(StreamLimitReached):
        hub.acquire("sse")
    assert hub.stats()["refused"]["sse"] == 2 and hub.stats()["open"]["sse"] == 2


def test_overlay_draws_outline_centre_and_id():
    img = np.zeros((120, 160), np.uint8)
    det = {"id": 42, "corners_px": [[40, 30], [100, 30], [100, 90], [40, 90]], "center_px": [70, 60]}
    out = draw_overlay(img, [det, {"id": 1}], pose_text(None))
    assert out.shape == (120, 160, 3) and img.max() == 0
    assert out[30, 70].any() and out[60, 40].any()  # outline
    assert out[60, 70].any()  # centre dot
    assert encode_jpeg(out)[:3] == b"\xff\xd8\xff"


def test_thinned_track_stays_bounded():
    tr = ThinnedTrack(min_step_m=0.01, max_points=100)
    for i in range(10000):
        tr.add(np.array([i * 0.02, 0.0, 0.0]))
    assert len(tr) <= 100
    pts = tr.points()
    assert pts[-1][0] == pytest.approx(9999 * 0.02) and pts[0][0] == 0.0
    assert np.all(np.diff(pts[:, 0]) > 0)
    assert tr.segments().shape == (len(tr) - 1, 2, 3)
    assert not tr.add(pts[-1] + 0.001)


def test_telemetry_sample_and_warnings(tmp_path):
    t = Telemetry(tmp_path).sample()
    assert 0 <= t["cpu_percent"] <= 100 and t["mem_total_bytes"] > 0 and t["disk_free_bytes"] > 0
    w = warnings_for({"temperature_c": 85.0, "disk_free_bytes": 10_000_000, "mem_percent": 95,
                      "cpu_percent": 10})
    assert len(w) == 3 and any("disk low" in x for x in w)


def test_json_answers_have_no_nan_and_every_api_is_registered(app, client):
    import json

    text = app.json.dumps({"a": float("nan"), "b": [float("inf"), 1.5], "c": {"d": -float("inf")}})
    assert json.loads(text) == {"a": None, "b": [None, 1.5], "c": {"d": None}}
    assert {"recordings", "wizard_camera", "wizard_imu", "docs"} <= set(app.blueprints)
    assert client.get("/api/v1/pose").status_code == 503  # no source: the data endpoints say so


def test_overlay_scaled_with_a_preview():
    """Corners drawn on a half-size preview land where the full frame's corners land, halved."""
    import cv2

    det = {"id": 3, "corners_px": [[100.5, 60.5], [180.5, 60.5], [180.5, 140.5], [100.5, 140.5]],
           "center_px": [140.5, 100.5]}
    full = draw_overlay(np.zeros((240, 320), np.uint8), [det])
    half = draw_overlay(np.zeros((120, 160), np.uint8), [det], image_scale=0.5)
    ref = cv2.resize(full, (160, 120), interpolation=cv2.INTER_AREA)

    def outline_box(img):  # the green outline alone (the id text and the dot are yellow)
        g, r = img[..., 1].astype(int), img[..., 2].astype(int)
        ys, xs = np.nonzero((g > 100) & (r < g - 80))
        return np.array([xs.min(), ys.min(), xs.max(), ys.max()], float)

    assert np.abs(outline_box(half) - outline_box(ref)).max() <= 1.5
    # without the scale the outline would be drawn at the full frame's coordinates
    unscaled = draw_overlay(np.zeros((120, 160), np.uint8), [det])
    assert np.abs(outline_box(unscaled) - outline_box(ref)).max() > 20


def test_a_message_that_would_only_wait_does_not_wake_the_stream():
    bus = Broadcaster()
    sub = bus.subscribe(8)
    box: dict = {}

    def consume(timeout):
        t0 = time.monotonic()
        box["items"], box["waited"] = sub.get_all(timeout), time.monotonic() - t0

    # "imu" may go out only in 10 s: queued without a wake-up, collected when the wait ends
    sub.hold_until = {"imu": time.monotonic() + 10.0, "pose": -math.inf}
    th = threading.Thread(target=consume, args=(0.5,))
    th.start()
    time.sleep(0.05)
    bus.publish("imu", {"i": 1})
    bus.publish("other", {"i": 1})  # a name the stream does not send never wakes it either
    th.join(10.0)
    assert box["waited"] >= 0.45 and [n for n, _ in box["items"]] == ["imu", "other"]
    # "pose" may go out now: it wakes the stream at once (long before its 30 s wait ends)
    th = threading.Thread(target=consume, args=(30.0,))
    th.start()
    time.sleep(0.05)
    bus.publish("pose", {"x": 1.0})
    th.join(10.0)
    assert not th.is_alive() and [n for n, _ in box["items"]] == ["pose"]
    # a subscription without holds (the IMU wizard's) is woken by every message
    plain = bus.subscribe(8)
    th = threading.Thread(target=lambda: box.update(plain=plain.get(30.0)))
    th.start()
    time.sleep(0.05)
    bus.publish("imu", {"i": 2})
    th.join(10.0)
    assert not th.is_alive() and box["plain"][0] == "imu"


def test_messages_due_together_go_out_in_one_chunk():
    bus = Broadcaster()
    gen = sse_events(lambda: bus.subscribe(8), lambda s: s.close(), rates_hz={"imu": 10.0, "pose": 10.0},
                     max_duration_s=5.0)
    assert next(gen).startswith(b"retry:")  # the generator subscribed before its first yield
    bus.publish("pose", {"x": 1.0})  # both queued while the stream is between two writes
    bus.publish("imu", {"i": 1})
    chunk = next(gen).decode()
    assert chunk.count("event:") == 2 and "event: pose" in chunk and "event: imu" in chunk
    assert chunk.endswith("\n\n") and chunk.count("\n\n") == 2
    gen.close()
    assert bus.n_subscribers == 0


def test_a_held_message_goes_out_with_the_next_due_one(monkeypatch):
    """A message that may not go out yet neither wakes the stream nor gets a write of its own: it
    goes out in the chunk of the next message that may."""
    from app import streams as streams_mod

    monkeypatch.setattr(streams_mod, "IDLE_WAIT_S", 30.0)  # no wake-up by the clock in this test
    bus = Broadcaster()
    gen = sse_events(lambda: bus.subscribe(8, {"imu", "pose"}), lambda s: s.close(),
                     rates_hz={"imu": 10.0, "pose": 1.0}, max_duration_s=60.0)
    assert next(gen).startswith(b"retry:")
    bus.publish_many([("pose", {"x": 1.0}), ("imu", {"i": 1})])
    assert next(gen).decode().count("event:") == 2
    box: dict = {}
    th = threading.Thread(target=lambda: box.update(chunk=next(gen).decode()))
    th.start()
    time.sleep(0.05)
    bus.publish("imu", {"i": 2})  # due only 0.09 s after the last: held
    time.sleep(1.2)  # long past the IMU's period: it still waits for a message that wakes the stream
    assert th.is_alive()
    bus.publish("pose", {"x": 2.0})
    th.join(30.0)
    chunk = box["chunk"]
    assert chunk.count("event:") == 2 and '"i":2' in chunk and '"x":2.0' in chunk
    gen.close()
