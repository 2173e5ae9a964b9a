"""The real sensor head: the BNO055 live source and a camera, merged into one arrival-ordered stream."""

from __future__ import annotations

import logging
import threading
from collections.abc import Iterator

from calibration_store.schema import Calibration, TagMap
from core.samples import Event, FrameSource, ImuSource
from drivers.sources import ArrivalQueue

log = logging.getLogger(__name__)


class LiveRig:
    """Implements ``drivers.sources.Rig`` over an ``ImuSource`` and a ``FrameSource``.

    Each source is read by its own thread into one queue, so events come out in the
    order they arrived; neither sensor can stall the other. A consumer that lags (a starved
    CPU) loses the oldest waiting frames, never IMU samples (``ArrivalQueue``).
    """

    def __init__(self, imu: ImuSource | None, camera: FrameSource | None,
                 calibration: Calibration, tagmap: TagMap, *, max_queue: int = 20000, max_frames: int = 4):
        if imu is None and camera is None:
            raise ValueError("a live rig needs at least an IMU or a camera")
        self.imu = imu
        self.camera = camera
        self.calibration = calibration
        self.tagmap = tagmap
        self._q = ArrivalQueue(max_frames=max_frames, max_events=max_queue)
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []

    @property
    def dropped(self) -> int:
        """Events dropped because the consumer lagged (frames, or anything past ``max_queue``)."""
        return self._q.dropped_frames + self._q.dropped_events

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
            self._q.put(ev)

    def events(self) -> Iterator[Event]:
        for src in (self.imu, self.camera):
            if src is not None:
                t = threading.Thread(target=self._pump, args=(src,), daemon=True,
                                     name=f"seapose-{type(src).__name__}")
                t.start()
                self._threads.append(t)
        while not self._stop.is_set():
            ev = self._q.get(timeout=0.2)
            if ev is not None:
                yield ev

    def status(self) -> dict:
        return {
            "kind": "live",
            "imu": None if self.imu is None else self.imu.status(),
            "camera": None if self.camera is None else self.camera.status(),
            "queue": len(self._q),
            "dropped": self.dropped,
            "dropped_frames": self._q.dropped_frames,
        }

    def close(self) -> None:
        self._stop.set()
        for src in (self.imu, self.camera):
            if src is not None:
                try:
                    src.close()
                except Exception:  # noqa: BLE001
                    log.exception("closing %s", type(src).__name__)
