"""The SSE output: the runtime's ``imu``, ``pose`` and ``detections`` events for the dashboard.

Publishing only appends to each subscriber's bounded queue (``app.runtime.Broadcaster``: the
oldest message is dropped for a slow browser), so it never blocks the pipeline. The rates are
``[outputs.sse]``'s, but "pose" and "detections", which only the streams read, are published no
faster than a stream sends them (``app.streams.DEFAULT_RATES_HZ``: 10 and 5 a second): a stream
keeps the newest of each and drops the rest, so anything faster is built for nobody ("imu" also
feeds the IMU wizard, at its own rate). A name no subscriber takes is not built at all
(``Broadcaster.wants``: the IMU wizard takes "imu" only), and what a stream sends together
(the IMU sample, the pose, the latest frame's detections) is published together, one wake-up of
each stream a pose period rather than one per event.
"""

from __future__ import annotations

import logging
import time

from app.outputs.base import OutputContext, OutputHealth
from app.streams import DEFAULT_RATES_HZ
from core.samples import Frame, ImuSample
from fusion.pipeline import FrameResult

log = logging.getLogger(__name__)


class SseOutput:
    """Publishes on ``runtime.bus`` what ``runtime`` keeps in its snapshot.

    Parameters
    ----------
    runtime : app.runtime.Runtime
    imu_hz, pose_hz : float
        Rates of the "imu" and "pose" events ("pose" at most a stream's rate); "detections" go
        out at a stream's rate, each the latest frame's.
    """

    name = "sse"

    def __init__(self, runtime, *, imu_hz: float = 20.0, pose_hz: float = 30.0):
        if not (imu_hz > 0 and pose_hz > 0):
            raise ValueError("SSE rates must be > 0 Hz")
        self.runtime = runtime
        self.imu_period_s = 1.0 / imu_hz
        self.pose_period_s = max(1.0 / pose_hz, 1.0 / DEFAULT_RATES_HZ["pose"])
        self.detections_period_s = 1.0 / DEFAULT_RATES_HZ["detections"]
        self._t = {"imu": 0.0, "pose": 0.0, "detections": 0.0}
        self._new_frame = False  # a frame came since the last "detections" went out
        self.stats = OutputHealth()

    def start(self, context: OutputContext) -> None:
        """Nothing to set up: the payloads come from the runtime's snapshot."""

    def on_imu(self, sample: ImuSample) -> None:
        bus = self.runtime.bus
        if not bus.n_subscribers:
            return  # no browser listens: no payload is built for nobody
        now = time.monotonic()
        batch: list[tuple[str, dict]] = []
        pose = self._pose_due(now, bus)
        # "imu" goes out with each pose too: what a stream sends at once is published at once, so
        # each stream is woken once for all of it (a wake-up costs both threads tens of us)
        if bus.wants("imu") and (pose or now - self._t["imu"] >= self.imu_period_s):
            self._t["imu"] = now
            batch.append(("imu", self.runtime.imu_record()))
        if pose:
            self._t["pose"] = now
            batch.append(("pose", self.runtime.pose_payload()))
        # the latest frame's detections go with every other pose (half a pose period early rather
        # than a whole one late); alone only while no pose goes out (no estimate yet, or no
        # subscriber takes poses)
        if pose:
            self._add_detections(now, bus, batch, early_s=0.5 * self.pose_period_s)
        elif now - self._t["pose"] >= 2.0 * self.pose_period_s:
            self._add_detections(now, bus, batch)
        self._publish(batch)

    def on_frame(self, frame: Frame, result: FrameResult) -> None:
        bus = self.runtime.bus
        if not bus.n_subscribers:
            return
        self._new_frame = True
        if result.mode != "vision_only":
            return  # published with the next IMU sample's batch (at most one IMU period later)
        now = time.monotonic()  # no IMU: the pose moves at frames
        batch: list[tuple[str, dict]] = []
        if self._pose_due(now, bus):
            self._t["pose"] = now
            batch.append(("pose", self.runtime.pose_payload()))
        self._add_detections(now, bus, batch)
        self._publish(batch)

    def _pose_due(self, now: float, bus) -> bool:
        # the snapshot's estimate if it is younger than a period (taken at ``fused_hz``): a new one
        # only if not, so that the stream costs no covariance resolve of its own
        return (now - self._t["pose"] >= self.pose_period_s and bus.wants("pose")
                and self.runtime.recent_estimate(self.pose_period_s) is not None)

    def _add_detections(self, now: float, bus, batch: list, early_s: float = 0.0) -> None:
        if self._new_frame and now - self._t["detections"] >= self.detections_period_s - early_s \
                and bus.wants("detections"):
            self._t["detections"] = now
            self._new_frame = False
            batch.append(("detections", self.runtime.detections_event()))

    def _publish(self, batch: list[tuple[str, dict]]) -> None:
        if batch:
            self.runtime.bus.publish_many(batch)
            for name, _ in batch:
                self.stats.sent(name)

    def health(self) -> dict:
        h = self.stats.to_dict("running")
        h["subscribers"] = self.runtime.bus.n_subscribers
        return h

    def close(self) -> None:
        """Subscribers end with the server; nothing is owned here."""
