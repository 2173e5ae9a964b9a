"""The real sensor head: the BNO055 live source and a camera, merged into one arrival-ordered stream."""

from __future__ import annotations

import logging
import queue
import threading
from collections.abc import Iterator

from calibration_store.schema import Calibration, TagMap
from core.samples import Event, FrameSource, ImuSource

log = logging.getLogger(__name__)


class LiveRig:
    """Implements ``drivers.sources.Rig`` over an ``ImuSource`` and a ``FrameSource``.

    Each source is read by its own thread into one queue, so events come out in the
    order they arrived; neither sensor can stall the other.
    """

    def __init__(self, imu: ImuSource | None, camera: FrameSource | None,
                 calibration: Calibration, tagmap: TagMap, *, max_queue: int = 2000):
        if imu is None and camera is None:
            raise ValueError("a live rig needs at least an IMU or a camera")
        self.imu = imu
        self.camera = camera
        self.calibration = calibration
        self.tagmap = tagmap
        self._q: queue.Queue[Event] = queue.Queue(maxsize=max_queue)
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self.dropped = 0

    def _pump(self, src) -> None:
        while not self._stop.is_set():
            try:
                ev = src.read(timeout=0.2)
            except Exception:  # noqa: BLE001 - sources report their own errors in status()
                log.exception("reading %s", type(src).__name__)
                self._stop.wait(0.5)
                continue
            if ev is None:
                continue
            try:
                self._q.put(ev, timeout=0.5)
            except queue.Full:
                self.dropped += 1

    def events(self) -> Iterator[Event]:
        for src in (self.imu, self.camera):
            if src is not None:
                t = threading.Thread(target=self._pump, args=(src,), daemon=True,
                                     name=f"seapose-{type(src).__name__}")
                t.start()
                self._threads.append(t)
        while not self._stop.is_set():
            try:
                yield self._q.get(timeout=0.2)
            except queue.Empty:
                continue

    def status(self) -> dict:
        return {
            "kind": "live",
            "imu": None if self.imu is None else self.imu.status(),
            "camera": None if self.camera is None else self.camera.status(),
            "queue": self._q.qsize(),
            "dropped": self.dropped,
        }

    def close(self) -> None:
        self._stop.set()
        for src in (self.imu, self.camera):
            if src is not None:
                try:
                    src.close()
                except Exception:  # noqa: BLE001
                    log.exception("closing %s", type(src).__name__)
