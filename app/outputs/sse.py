"""The SSE output: the runtime's ``imu``, ``pose`` and ``detections`` events for the dashboard.

Publishing only appends to each subscriber's bounded queue (``app.runtime.Broadcaster``: the
oldest message is dropped for a slow browser), so it never blocks the pipeline. The rates are
``[outputs.sse]``'s, but "pose" and "detections", which only the streams read, are published no
faster than a stream sends them (``app.streams.DEFAULT_RATES_HZ``: 10 and 5 a second): a stream
keeps the newest of each and drops the rest, so anything faster is built for nobody ("imu" also
feeds the IMU wizard, at its own rate).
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
        self.stats = OutputHealth()

    def start(self, context: OutputContext) -> None:
        """Nothing to set up: the payloads come from the runtime's snapshot."""

    def on_imu(self, sample: ImuSample) -> None:
        bus = self.runtime.bus
        if not bus.n_subscribers:
            return  # no browser listens: no payload is built for nobody
        now = time.monotonic()
        if now - self._t["imu"] >= self.imu_period_s:
            self._t["imu"] = now
            bus.publish("imu", self.runtime.imu_record())
            self.stats.sent("imu")
        # the snapshot's estimate if it is younger than a period (taken at ``fused_hz``): a new one
        # only if not, so that the stream costs no covariance resolve of its own
        if now - self._t["pose"] >= self.pose_period_s and self.runtime.recent_estimate(self.pose_period_s):
            self._t["pose"] = now
            bus.publish("pose", self.runtime.pose_payload())
            self.stats.sent("pose")

    def on_frame(self, frame: Frame, result: FrameResult) -> None:
        if not self.runtime.bus.n_subscribers:
            return
        now = time.monotonic()
        if now - self._t["detections"] >= self.detections_period_s:
            self._t["detections"] = now
            self.runtime.bus.publish("detections", self.runtime.detections_event())
            self.stats.sent("detections")
        if result.mode == "vision_only" and now - self._t["pose"] >= self.pose_period_s \
                and self.runtime.recent_estimate(self.pose_period_s):  # no IMU: the pose moves at frames
            self._t["pose"] = now
            self.runtime.bus.publish("pose", self.runtime.pose_payload())
            self.stats.sent("pose")

    def health(self) -> dict:
        h = self.stats.to_dict("running")
        h["subscribers"] = self.runtime.bus.n_subscribers
        return h

    def close(self) -> None:
        """Subscribers end with the server; nothing is owned here."""
