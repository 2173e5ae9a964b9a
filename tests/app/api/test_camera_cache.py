"""The MJPEG encodings are shared: once per frame and settings, and for slower streams at most
their rate for all of them together (``app.api.camera.JpegCache``)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from app.api.camera import JpegCache


class _Runtime:
    def pose_payload(self, max_age_s: float | None = None) -> dict:
        fused = {"position": [0.1, 0.2, 0.3], "rpy_deg": [1.0, 2.0, 3.0]}
        return {"fused": fused, "tag": None, "truth": None}


def _frame(seq: int):
    image = np.full((120, 640), seq % 250, np.uint8)
    return SimpleNamespace(image=image)


def test_one_encoding_per_frame_and_settings():
    cache = JpegCache()
    rt, f = _Runtime(), _frame(1)
    a = cache.get(rt, 1, f, [], overlay=True, quality=80)
    assert cache.get(rt, 1, f, [], overlay=True, quality=80) is a
    assert cache.encoded == 1
    cache.get(rt, 1, f, [], overlay=False, quality=80)  # other settings: their own encoding
    cache.get(rt, 1, f, [], overlay=True, quality=80, width=320)
    assert cache.encoded == 3
    cache.get(rt, 2, _frame(2), [], overlay=True, quality=80)  # a new frame, no rate: encoded again
    assert cache.encoded == 4


def test_streams_at_half_the_camera_rate_share_their_encodings():
    clock = SimpleNamespace(t=0.0)
    cache = JpegCache(clock=lambda: clock.t)
    rt = _Runtime()
    fps, camera_hz, seconds = 15.0, 30.0, 4.0
    # three streams at 15 fps, out of step with one another, each taking the newest frame of a
    # 30 fps camera every 1/15 s
    next_t = [0.0, 0.021, 0.047]
    sent: list[list[int]] = [[], [], []]
    while clock.t < seconds:
        seq = int(clock.t * camera_hz) + 1
        for i in range(3):
            if clock.t >= next_t[i]:
                jpg = cache.get(rt, seq, _frame(seq), [], overlay=True, quality=80, period_s=0.95 / fps)
                sent[i].append(hash(jpg))
                next_t[i] = clock.t + 1.0 / fps
        clock.t += 0.001
    assert cache.encoded <= fps * seconds + 1  # the fastest stream's rate, not three times it
    for s in sent:
        assert len(s) >= fps * seconds - 1
        assert all(a != b for a, b in zip(s, s[1:], strict=False))  # never the same picture twice running
