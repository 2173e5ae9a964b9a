"""Camera capture: the Pi HQ camera (picamera2/libcamera), a V4L2 device (OpenCV) or a video file.

``open_camera(spec, ...)`` returns a ``CameraSource`` (a ``core.samples.FrameSource``):
a background thread grabs frames from a backend into a short queue (the oldest frame is
dropped if the reader falls behind), flips them, stamps them on the monotonic clock at
the exposure midpoint (the sensor's timestamp when the device gives one) and counts
rates and drops for ``status()``. A live device that fails (unplugged) is closed and
re-opened until it is back; a video file ends.

Specs: ``auto`` / ``live`` (picamera2 when importable, else the first ``/dev/video*``),
``picamera2[:N]``, ``/dev/videoN`` or ``N`` (V4L2), anything else is a video file.
"""

from __future__ import annotations

import glob
import logging
import os
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Protocol

import cv2
import numpy as np

from calibration_store.schema import FLIPS  # the one list: calibration.json's camera.flip
from core.samples import Frame
from drivers.errors import DeviceNotFound, TransportError
from drivers.sources import RateMeter

log = logging.getLogger(__name__)

_CV_FLIP = {"vertical": 0, "horizontal": 1, "both": -1}  # cv2.flip codes

ENABLE_HINT = (
    "To enable the Pi HQ camera: connect the ribbon cable with the Pi off, keep camera_auto_detect=1 "
    "(or add dtoverlay=imx477) in /boot/firmware/config.txt, reboot, check `rpicam-hello --list-cameras`, "
    "and install picamera2 (`sudo apt install python3-picamera2`; create the venv with "
    "--system-site-packages). A USB camera shows up as /dev/videoN (`v4l2-ctl --list-devices`)."
)


class CameraNotFound(DeviceNotFound):
    """No camera at the device tried; the message names it and how to enable the camera."""

    def __init__(self, tried: str, why: str):
        super().__init__(f"no camera: tried {tried}: {why}. {ENABLE_HINT}")
        self.tried = tried
        self.why = why


class CaptureBackend(Protocol):
    """One way of getting images; ``CameraSource`` runs it in its thread."""

    name: str
    live: bool  # True: a failure means reconnect; False (a file): the end of the stream

    def open(self) -> None:
        """Open the device; raise ``CameraNotFound`` / ``OSError`` if it is not there."""
        ...

    def grab(self) -> tuple[np.ndarray, int | None] | None:
        """Next image (H, W[, 3]) uint8 and its exposure-midpoint time (ns, monotonic) if known.

        None at the end of a file. Raises ``OSError`` / ``TransportError`` when a live device fails.
        """
        ...

    def close(self) -> None: ...


def _monotonic_offset_ns(clock_id: int) -> int:
    """CLOCK_MONOTONIC minus ``clock_id``, ns."""
    return time.clock_gettime_ns(time.CLOCK_MONOTONIC) - time.clock_gettime_ns(clock_id)


class Picamera2Backend:
    """The Pi HQ camera through picamera2 (Raspberry Pi OS only).

    Timestamps: libcamera's ``SensorTimestamp`` (start of exposure of the first row,
    CLOCK_BOOTTIME, ns) plus half of ``ExposureTime``, moved onto CLOCK_MONOTONIC.
    The flip is done by the sensor (libcamera ``Transform``).
    """

    live = True

    def __init__(self, index: int = 0, *, width: int = 640, height: int = 480, fps: float = 30.0,
                 flip: str = "none", exposure: float | None = None):
        self.index, self.width, self.height, self.fps = index, width, height, fps
        self.flip, self.exposure = flip, exposure
        self.name = f"picamera2 camera {index}"
        self._cam = None

    def open(self) -> None:
        from libcamera import Transform
        from picamera2 import Picamera2

        cams = Picamera2.global_camera_info()
        if len(cams) <= self.index:
            raise CameraNotFound(self.name, f"libcamera lists {len(cams)} camera(s)")
        cam = Picamera2(self.index)
        controls = {"FrameDurationLimits": (int(1e6 / self.fps), int(1e6 / self.fps))}
        if self.exposure is not None:
            controls.update({"AeEnable": False, "ExposureTime": int(self.exposure * 1e6)})
        transform = Transform(hflip=self.flip in ("horizontal", "both"),
                              vflip=self.flip in ("vertical", "both"))
        config = cam.create_video_configuration(main={"size": (self.width, self.height), "format": "RGB888"},
                                                transform=transform, controls=controls, buffer_count=4)
        cam.configure(config)
        cam.start()
        self._cam = cam

    def grab(self) -> tuple[np.ndarray, int | None]:
        if self._cam is None:
            raise TransportError(f"{self.name} is not open")
        request = self._cam.capture_request()
        try:
            image = request.make_array("main")  # "RGB888" is B, G, R in memory: OpenCV's BGR
            md = request.get_metadata()
        finally:
            request.release()
        t_ns = None
        if "SensorTimestamp" in md:
            t_ns = int(md["SensorTimestamp"]) + _monotonic_offset_ns(time.CLOCK_BOOTTIME)
            t_ns += int(md.get("ExposureTime", 0)) * 500  # us -> ns, half of it
        return image, t_ns

    def close(self) -> None:
        cam, self._cam = self._cam, None
        if cam is not None:
            try:
                cam.stop()
            finally:
                cam.close()


class OpenCVBackend:
    """A V4L2 device (``/dev/videoN``) or a video file through OpenCV's VideoCapture.

    V4L2 buffer timestamps (CLOCK_MONOTONIC) are used when OpenCV reports them and they
    are plausible; otherwise the time the grab returned, less half a frame period.
    A file is paced at its own frame rate when ``realtime`` (else as fast as it decodes).
    """

    def __init__(self, source: int | str, *, width: int = 640, height: int = 480, fps: float = 30.0,
                 exposure: float | None = None, realtime: bool = True):
        self.source = source
        self.live = not isinstance(source, str) or source.startswith("/dev/")
        self.width, self.height, self.fps, self.exposure = width, height, fps, exposure
        self.realtime = realtime
        self.name = f"V4L2 device {source}" if self.live else f"video file {source}"
        self._cap: cv2.VideoCapture | None = None
        self._next_t = 0.0
        self._period = 1.0 / fps

    def open(self) -> None:
        if self.live:
            dev = self.source
            path = dev if isinstance(dev, str) else f"/dev/video{dev}"
            if not os.path.exists(path):
                raise CameraNotFound(path, "the device does not exist")
            cap = cv2.VideoCapture(path, cv2.CAP_V4L2)
            if not cap.isOpened():
                cap.release()
                raise CameraNotFound(path, "it exists but OpenCV/V4L2 cannot open it (busy, or not a camera)")
            cap.set(cv2.CAP_PROP_FRAME_WIDTH, self.width)
            cap.set(cv2.CAP_PROP_FRAME_HEIGHT, self.height)
            cap.set(cv2.CAP_PROP_FPS, self.fps)
            cap.set(cv2.CAP_PROP_BUFFERSIZE, 2)
            if self.exposure is not None:
                cap.set(cv2.CAP_PROP_AUTO_EXPOSURE, 1)  # V4L2 "manual"
                cap.set(cv2.CAP_PROP_EXPOSURE, self.exposure * 1e4)  # exposure_time_absolute is in 100 us
            got = (int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)))
            if got != (self.width, self.height):
                log.warning("%s gives %dx%d, not the %dx%d asked for", path, *got, self.width, self.height)
        else:
            if not os.path.isfile(self.source):
                raise CameraNotFound(str(self.source), "no such video file")
            cap = cv2.VideoCapture(self.source)
            if not cap.isOpened():
                cap.release()
                raise CameraNotFound(str(self.source), "OpenCV cannot decode this file")
            file_fps = cap.get(cv2.CAP_PROP_FPS)
            if file_fps and 0 < file_fps < 1000:
                self._period = 1.0 / file_fps
        self._cap = cap
        self._next_t = time.monotonic()

    def grab(self) -> tuple[np.ndarray, int | None] | None:
        cap = self._cap
        if cap is None:
            raise TransportError(f"{self.name} is not open")
        if not self.live and self.realtime:
            delay = self._next_t - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            self._next_t = max(self._next_t + self._period, time.monotonic() - self._period)
        if not cap.grab():
            if self.live:
                raise TransportError(f"{self.name}: grab failed (unplugged?)")
            return None
        t_grab = time.monotonic_ns()
        ok, image = cap.retrieve()
        if not ok or image is None:
            if self.live:
                raise TransportError(f"{self.name}: retrieve failed")
            return None
        t_ns = t_grab - int(self._period * 5e8)
        if self.live:
            ts_ms = cap.get(cv2.CAP_PROP_POS_MSEC)
            t_buf = int(ts_ms * 1e6)
            if ts_ms > 0 and 0 <= t_grab - t_buf < 1_000_000_000:  # a CLOCK_MONOTONIC buffer stamp
                t_ns = t_buf
        return image, t_ns

    def close(self) -> None:
        cap, self._cap = self._cap, None
        if cap is not None:
            cap.release()


@dataclass
class _Counters:
    captured: int = 0
    delivered: int = 0
    dropped_queue: int = 0  # the reader was too slow: oldest queued frame overwritten
    dropped_sensor: int = 0  # gaps in the capture timestamps (frames the device never gave us)
    reconnects: int = 0
    errors: int = 0


class CameraSource:
    """A ``FrameSource`` over one ``CaptureBackend``, captured in a background thread.

    Parameters
    ----------
    backend : CaptureBackend
        Already opened (``open_camera`` opens it so that a missing camera fails at once).
    flip : str
        none|vertical|horizontal|both, done here unless the backend flips itself.
    backend_flips : bool
        The backend applies ``flip`` already (picamera2's sensor transform).
    fps : float
        Nominal rate, Hz (sensor-drop detection: a gap over 1.5 periods counts missed frames).
    queue_len : int
        Frames kept for the reader; older ones are dropped (and counted).
    reconnect_delay_s : (float, float)
        First and largest wait between reconnect attempts, s (doubling).
    """

    def __init__(self, backend: CaptureBackend, *, flip: str = "none", backend_flips: bool = False,
                 fps: float = 30.0, queue_len: int = 2, reconnect_delay_s: tuple[float, float] = (0.5, 5.0)):
        if flip not in FLIPS:
            raise ValueError(f"flip must be one of {FLIPS}, got {flip!r}")
        self.backend = backend
        self.flip = flip
        self._flip_code = None if backend_flips or flip == "none" else _CV_FLIP[flip]
        self.fps = fps
        self._q: deque[Frame] = deque(maxlen=queue_len)
        self._cv = threading.Condition()
        self._stop = threading.Event()
        self._c = _Counters()
        self._state = "running"
        self._last_error: str | None = None
        self._t_last: int | None = None
        self._rate = RateMeter()
        self._reconnect_delay = reconnect_delay_s
        self._image_size: tuple[int, int] | None = None
        self._thread = threading.Thread(target=self._run, name=f"seapose-camera-{backend.name}", daemon=True)
        self._thread.start()

    # -- capture thread -------------------------------------------------------------------
    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                got = self.backend.grab()
            except Exception as exc:  # noqa: BLE001 - any device failure -> reconnect, never crash
                if self._stop.is_set():
                    break
                self._c.errors += 1
                self._last_error = f"{type(exc).__name__}: {exc}"
                if not self.backend.live:
                    log.exception("%s failed", self.backend.name)
                    self._set_state("error")
                    return
                log.warning("%s failed (%s); reconnecting", self.backend.name, exc)
                self._reconnect()
                continue
            if got is None:
                log.info("%s ended after %d frames", self.backend.name, self._c.captured)
                self._set_state("ended")
                return
            self._push(*got)
        self._set_state("closed")

    def _set_state(self, state: str) -> None:
        with self._cv:
            self._state = state
            self._cv.notify_all()

    def _reconnect(self) -> None:
        self._set_state("reconnecting")
        try:
            self.backend.close()
        except Exception:  # noqa: BLE001
            log.debug("closing %s before reconnect", self.backend.name, exc_info=True)
        delay = self._reconnect_delay[0]
        while not self._stop.wait(delay):
            try:
                self.backend.open()
            except Exception as exc:  # noqa: BLE001
                self._last_error = f"{type(exc).__name__}: {exc}"
                delay = min(2 * delay, self._reconnect_delay[1])
                continue
            self._c.reconnects += 1
            self._t_last = None
            log.info("%s reconnected", self.backend.name)
            self._set_state("running")
            return

    def _push(self, image: np.ndarray, t_sensor_ns: int | None) -> None:
        t_ns = int(t_sensor_ns) if t_sensor_ns is not None else time.monotonic_ns()
        if self._t_last is not None:
            if t_ns <= self._t_last:
                t_ns = self._t_last + 1  # keep timestamps strictly increasing
            gap = (t_ns - self._t_last) * 1e-9 * self.fps
            if self.backend.live and gap > 1.5:
                self._c.dropped_sensor += int(round(gap)) - 1
        self._t_last = t_ns
        if self._flip_code is not None:
            image = cv2.flip(image, self._flip_code)
        self._image_size = (int(image.shape[1]), int(image.shape[0]))
        frame = Frame(t_ns=t_ns, image=image, seq=self._c.captured)
        with self._cv:
            if len(self._q) == self._q.maxlen:
                self._c.dropped_queue += 1
            self._q.append(frame)
            self._c.captured += 1
            self._rate.tick()
            self._cv.notify_all()

    # -- FrameSource ----------------------------------------------------------------------
    def read(self, timeout: float | None = None) -> Frame | None:
        """The oldest queued frame, waiting up to ``timeout`` s (None: forever); None if none came."""
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._cv:
            while not self._q:
                if self._state in ("ended", "closed", "error"):
                    return None
                remaining = None if deadline is None else deadline - time.monotonic()
                if remaining is not None and remaining <= 0:
                    return None
                self._cv.wait(remaining)
            self._c.delivered += 1
            return self._q.popleft()

    @property
    def ended(self) -> bool:
        """A file source has delivered its last frame."""
        with self._cv:
            return self._state in ("ended", "error", "closed") and not self._q

    def rate_hz(self) -> float:
        return self._rate.hz()

    def status(self) -> dict:
        c = self._c
        return {
            "kind": "camera", "device": self.backend.name, "state": self._state,
            "image_size": None if self._image_size is None else list(self._image_size),
            "flip": self.flip, "nominal_fps": self.fps, "rate_hz": round(self.rate_hz(), 2),
            "frames": c.captured, "delivered": c.delivered, "dropped": c.dropped_queue + c.dropped_sensor,
            "dropped_queue": c.dropped_queue, "dropped_sensor": c.dropped_sensor,
            "reconnects": c.reconnects, "errors": c.errors, "last_error": self._last_error,
        }

    def close(self) -> None:
        self._stop.set()
        with self._cv:
            self._cv.notify_all()
        if threading.current_thread() is not self._thread:
            self._thread.join(timeout=3.0)
        try:
            self.backend.close()
        except Exception:  # noqa: BLE001
            log.exception("closing %s", self.backend.name)
        self._set_state("closed")


def _picamera2_available() -> bool:
    try:
        import picamera2  # noqa: F401
    except ImportError:
        return False
    return True


def _open_first(candidates: list[tuple[CaptureBackend, bool]], notes: list[CameraNotFound] | None = None
                ) -> tuple[CaptureBackend, bool]:
    """Open the first candidate that works; CameraNotFound naming every one tried otherwise."""
    failures: list[CameraNotFound] = list(notes or [])
    for candidate in candidates:
        try:
            candidate[0].open()
        except CameraNotFound as exc:
            failures.append(exc)
            continue
        except Exception as exc:  # noqa: BLE001 - any opening failure is "no camera here", said clearly
            failures.append(CameraNotFound(candidate[0].name, f"{type(exc).__name__}: {exc}"))
            continue
        if failures:
            log.info("camera: skipped %s", "; ".join(f.tried for f in failures))
        return candidate
    if len(failures) == 1:
        raise failures[0]
    reasons = "; ".join(f"{f.tried}: {f.why}" for f in failures)
    raise CameraNotFound(", ".join(f.tried for f in failures), f"none works ({reasons})")


def open_camera(spec: str = "auto", *, width: int = 640, height: int = 480, fps: float = 30,
                flip: str = "none", exposure: float | None = None, realtime: bool = True,
                queue_len: int = 2) -> CameraSource:
    """Open a camera and start capturing.

    Parameters
    ----------
    spec : str
        ``auto``/``live``, ``picamera2[:N]``, ``/dev/videoN`` or ``N``, or a video file path.
    width, height : int
        Resolution, px (640x480 default, as in the thesis).
    fps : float
        Frame rate, Hz.
    flip : str
        none|vertical|horizontal|both (the thesis's camera is mounted upside down: ``both``).
    exposure : float or None
        Fixed exposure time, s (None: automatic), where the device supports it.
    realtime : bool
        Video files only: pace at the file's frame rate (False: as fast as it decodes).
    queue_len : int
        Frames buffered for the reader.

    Raises
    ------
    CameraNotFound
        (a ``drivers.errors.DeviceNotFound``) at once when no camera is there; the message
        names the device tried and how to enable the camera.
    ValueError
        Bad flip, size or rate.
    """
    if flip not in FLIPS:
        raise ValueError(f"flip must be one of {FLIPS}, got {flip!r}")
    if width <= 0 or height <= 0 or not 0 < fps <= 240:
        raise ValueError(f"bad camera mode {width}x{height} @ {fps} Hz")
    kw = {"width": width, "height": height, "fps": fps, "exposure": exposure}
    candidates: list[tuple[CaptureBackend, bool]]  # (backend, flips in hardware)
    notes: list[CameraNotFound] = []
    if spec in ("auto", "live"):
        candidates = []
        if _picamera2_available():
            candidates.append((Picamera2Backend(0, flip=flip, **kw), True))
        else:
            notes.append(CameraNotFound("picamera2", "not installed"))
        devices = sorted(glob.glob("/dev/video*"), key=lambda p: (len(p), p))
        candidates += [(OpenCVBackend(d, **kw), False) for d in devices]
        if not candidates:
            raise CameraNotFound("picamera2 (not installed) and /dev/video* (none present)",
                                 "no camera found")
    elif spec.startswith("picamera2"):
        if not _picamera2_available():
            raise CameraNotFound(spec, "picamera2 is not installed")
        idx = int(spec.partition(":")[2] or 0)
        candidates = [(Picamera2Backend(idx, flip=flip, **kw), True)]
    elif spec.isdigit():
        candidates = [(OpenCVBackend(f"/dev/video{spec}", **kw), False)]
    elif spec.startswith("/dev/"):
        candidates = [(OpenCVBackend(spec, **kw), False)]
    else:
        candidates = [(OpenCVBackend(spec, realtime=realtime, **kw), False)]
    backend, backend_flips = _open_first(candidates, notes)
    log.info("camera: %s %dx%d @ %g Hz, flip %s", backend.name, width, height, fps, flip)
    return CameraSource(backend, flip=flip, backend_flips=backend_flips, fps=fps, queue_len=queue_len)
