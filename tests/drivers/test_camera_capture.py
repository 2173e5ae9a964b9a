"""Camera capture: a generated video file, flips, counters, the no-camera error and reconnects."""

from __future__ import annotations

import time

import cv2
import numpy as np
import pytest

import drivers.camera as camera_mod
from core.samples import FrameSource
from drivers.camera import CameraNotFound, CameraSource, open_camera
from drivers.errors import DeviceNotFound, TransportError

W, H, N = 64, 48, 12


def _frame_image(i: int) -> np.ndarray:
    """A frame whose top-left quadrant is bright and whose grey level encodes ``i``."""
    img = np.full((H, W, 3), 10 * i % 200, np.uint8)
    img[: H // 2, : W // 2] = 250
    return img


@pytest.fixture
def video_file(tmp_path):
    path = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (W, H))
    assert writer.isOpened()
    for i in range(N):
        writer.write(_frame_image(i))
    writer.release()
    return path


def _read_all(src, limit: int = 100) -> list:
    frames = []
    while len(frames) < limit:
        f = src.read(timeout=2.0)
        if f is None:
            break
        frames.append(f)
    return frames


def test_video_file_gives_every_frame_in_order_with_increasing_time(video_file):
    src = open_camera(str(video_file), realtime=False, queue_len=N + 1)
    try:
        assert isinstance(src, FrameSource)
        frames = _read_all(src)
        assert len(frames) == N
        assert [f.seq for f in frames] == list(range(N))
        t = [f.t_ns for f in frames]
        assert all(b > a for a, b in zip(t, t[1:], strict=False))
        assert abs(t[-1] - time.monotonic_ns()) < 10e9  # on the monotonic clock
        assert frames[0].image.shape == (H, W, 3)
        st = src.status()
        assert st["state"] == "ended" and st["frames"] == N and st["delivered"] == N
        assert src.read(timeout=0.1) is None
        assert src.ended
    finally:
        src.close()


def test_video_file_is_paced_at_its_frame_rate(video_file):
    src = open_camera(str(video_file), realtime=True, queue_len=N + 1)
    try:
        t0 = time.monotonic()
        frames = _read_all(src)
        elapsed = time.monotonic() - t0
    finally:
        src.close()
    assert len(frames) == N
    assert elapsed > (N - 2) / 30.0  # ~0.4 s at 30 Hz


@pytest.mark.parametrize("flip, bright", [("none", (0, 0)), ("horizontal", (0, 1)),
                                          ("vertical", (1, 0)), ("both", (1, 1))])
def test_flip_moves_the_bright_quadrant(video_file, flip, bright):
    src = open_camera(str(video_file), realtime=False, flip=flip)
    try:
        img = src.read(timeout=2.0).image
    finally:
        src.close()
    q = img[..., 0].reshape(2, H // 2, 2, W // 2).mean(axis=(1, 3))
    assert np.unravel_index(np.argmax(q), q.shape) == bright


def test_slow_reader_drops_oldest_frames_and_counts_them(video_file):
    src = open_camera(str(video_file), realtime=False, queue_len=2)
    try:
        deadline = time.monotonic() + 5
        while src.status()["state"] != "ended" and time.monotonic() < deadline:
            time.sleep(0.02)
        frames = _read_all(src)
        st = src.status()
    finally:
        src.close()
    assert [f.seq for f in frames] == [N - 2, N - 1]  # the newest survive
    assert st["dropped_queue"] == N - 2 and st["dropped"] >= N - 2


def test_missing_file_and_device_fail_at_once_naming_what_was_tried(tmp_path):
    with pytest.raises(CameraNotFound, match="nothere.avi"):
        open_camera(str(tmp_path / "nothere.avi"))
    t0 = time.monotonic()
    with pytest.raises(DeviceNotFound, match=r"/dev/video99.*rpicam-hello"):
        open_camera("/dev/video99")
    assert time.monotonic() - t0 < 1.0


def test_live_with_no_camera_names_devices_and_how_to_enable(monkeypatch):
    monkeypatch.setattr(camera_mod, "_picamera2_available", lambda: False)
    monkeypatch.setattr(camera_mod.glob, "glob", lambda pattern: [])
    with pytest.raises(CameraNotFound) as err:
        open_camera("live")
    msg = str(err.value)
    assert "picamera2" in msg and "/dev/video" in msg and "config.txt" in msg


def test_bad_arguments_are_refused(video_file):
    with pytest.raises(ValueError, match="flip"):
        open_camera(str(video_file), flip="upside-down")
    with pytest.raises(ValueError, match="mode"):
        open_camera(str(video_file), fps=0)


class FlakyBackend:
    """A live device that gives frames, fails (unplugged) for a while, then comes back."""

    name = "flaky test device"
    live = True

    def __init__(self, fail_after: int, down_opens: int):
        self.i = 0
        self.fail_after = fail_after
        self.down_opens = down_opens
        self.opens = 0
        self.is_open = True

    def open(self) -> None:
        self.opens += 1
        if self.opens <= self.down_opens:
            raise OSError("no such device")
        self.is_open = True

    def grab(self):
        if not self.is_open:
            raise TransportError("not open")
        self.i += 1
        if self.i == self.fail_after:
            self.is_open = False
            raise TransportError("unplugged")
        time.sleep(0.005)
        return np.full((4, 4), self.i, np.uint8), None

    def close(self) -> None:
        self.is_open = False


def test_unplug_replug_reconnects_and_keeps_delivering():
    backend = FlakyBackend(fail_after=5, down_opens=2)
    src = CameraSource(backend, fps=200.0, queue_len=100, reconnect_delay_s=(0.01, 0.02))
    try:
        frames = []
        deadline = time.monotonic() + 5
        while len(frames) < 15 and time.monotonic() < deadline:
            f = src.read(timeout=0.5)
            if f is not None:
                frames.append(f)
        st = src.status()
    finally:
        src.close()
    assert len(frames) == 15
    assert st["reconnects"] == 1 and st["errors"] == 1 and backend.opens == 3
    assert "unplugged" in st["last_error"] or "no such device" in st["last_error"]
    assert all(b.t_ns > a.t_ns for a, b in zip(frames, frames[1:], strict=False))
    assert st["state"] == "running"
    assert src.status()["state"] == "closed"


def test_sensor_timestamp_gaps_count_as_dropped_frames():
    class Gappy:
        name, live = "gappy", True

        def __init__(self):
            self.t = 1_000_000_000
            self.k = 0

        def open(self):
            pass

        def grab(self):
            self.k += 1
            if self.k > 6:
                time.sleep(0.01)
                return np.zeros((2, 2), np.uint8), self.t
            self.t += 100_000_000 if self.k != 4 else 400_000_000  # 10 Hz, 3 frames missing once
            return np.zeros((2, 2), np.uint8), self.t

        def close(self):
            pass

    src = CameraSource(Gappy(), fps=10.0, queue_len=50)
    try:
        frames = _read_all_n(src, 6)
        st = src.status()
    finally:
        src.close()
    assert [f.t_ns for f in frames][:2] == [1_100_000_000, 1_200_000_000]
    assert st["dropped_sensor"] == 3


def _read_all_n(src, n: int) -> list:
    out = []
    deadline = time.monotonic() + 3
    while len(out) < n and time.monotonic() < deadline:
        f = src.read(timeout=0.5)
        if f is not None:
            out.append(f)
    return out


def test_live_tries_every_device_and_names_them_all(monkeypatch):
    monkeypatch.setattr(camera_mod, "_picamera2_available", lambda: False)
    monkeypatch.setattr(camera_mod.glob, "glob", lambda pattern: ["/dev/video99", "/dev/video98"])
    with pytest.raises(CameraNotFound) as err:
        open_camera("auto")
    msg = str(err.value)
    assert "picamera2: not installed" in msg
    assert "/dev/video98: the device does not exist" in msg and "/dev/video99" in msg
    assert msg.index("/dev/video98") < msg.index("/dev/video99")  # in device order
