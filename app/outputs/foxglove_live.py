"""The Foxglove live output: a Foxglove WebSocket server (foxglove-sdk, protocol
``foxglove.websocket.v1``) publishing the recordings' channels and schemas (DESIGN.md
"Recordings", ``drivers.recording.format``), so a layout made on a recording shows a live dive.

Channels: ``/imu`` (json), ``/camera/image`` (``foxglove.CompressedImage``),
``/camera/calibration`` (``foxglove.CameraCalibration``, with every image), ``/calibration`` and
``/tagmap`` (json, again every ``DOCS_S`` seconds so a client that joins late gets them),
``/estimate/pose`` (the fused ``T_world_cam`` of each frame) and ``/estimate/tag_pose`` (the
tag-only ``T_world_cam`` of each frame with a fix). ``/ground_truth/pose`` when the source is
simulated. An image is compressed and sent only while a client is subscribed to ``/camera/image``.

The SDK was chosen over our own ws-protocol server: it has manylinux wheels for aarch64 and
x86_64 (abi3, so Python 3.11), its server runs on its own (Rust) threads, and it only sends a
channel's messages to clients subscribed to it.
"""

from __future__ import annotations

import logging
import threading
import time

from app.outputs.base import QueuedOutput
from core.samples import Frame, ImuSample
from drivers.recording import format as rf
from fusion.pipeline import FrameResult

log = logging.getLogger(__name__)

TOPIC_TAG_POSE = "/estimate/tag_pose"
DOCS_S = 1.0
_SPECS = {**rf.CHANNELS, TOPIC_TAG_POSE: rf.CHANNELS[rf.TOPIC_ESTIMATE]}


class _Subscriptions:
    """The SDK's ``ServerListener``: which client is subscribed to which topic (for ``health``)."""

    def __init__(self) -> None:
        self._subs: set[tuple[int, str]] = set()
        self._lock = threading.Lock()

    def on_subscribe(self, client, channel) -> None:
        with self._lock:
            self._subs.add((int(client.id), str(channel.topic)))

    def on_unsubscribe(self, client, channel) -> None:
        with self._lock:
            self._subs.discard((int(client.id), str(channel.topic)))

    def summary(self) -> dict:
        with self._lock:
            return {"clients": len({c for c, _ in self._subs}), "subscriptions": len(self._subs)}


class FoxgloveOutput(QueuedOutput):
    """Serves live data to the Foxglove app on ``ws://host:port`` (``port`` 0: any free port).

    ``open()`` binds the port (``OSError`` if it cannot) before the output is added to a runtime.
    """

    name = "foxglove"
    tick_s = DOCS_S

    def __init__(self, *, host: str = "0.0.0.0", port: int = 8765, image_format: str = "jpeg",
                 jpeg_quality: int = 80, blocking: bool = False, max_queue: int = 64):
        super().__init__(max_queue=max_queue, blocking=blocking)
        if image_format not in ("jpeg", "png"):
            raise ValueError(f"image_format must be 'jpeg' or 'png', got {image_format!r}")
        if not (0 <= int(port) <= 65535):
            raise ValueError(f"port must be in 0..65535, got {port!r}")
        self.host = host
        self.requested_port = int(port)
        self.image_format = image_format
        self.jpeg_quality = int(jpeg_quality)
        self.server = None
        self._fg = None
        self._ctx = None
        self._channels: dict = {}
        self._last_t_ns: int | None = None
        self._subs = _Subscriptions()

    @property
    def port(self) -> int | None:
        return None if self.server is None else int(self.server.port)

    def open(self) -> None:
        """Start the WebSocket server and advertise every channel."""
        import foxglove

        self._fg = foxglove
        self._ctx = foxglove.Context()
        for topic, spec in _SPECS.items():
            schema = foxglove.Schema(name=spec.schema_name, encoding=spec.schema_encoding,
                                     data=spec.schema_data())
            self._channels[topic] = foxglove.Channel(topic, schema=schema, context=self._ctx,
                                                     message_encoding=spec.message_encoding)
        try:
            self.server = foxglove.start_server(name="seapose", host=self.host, port=self.requested_port,
                                                context=self._ctx, server_listener=self._subs)
        except Exception as exc:  # the SDK raises its own RuntimeError for a port in use
            for ch in self._channels.values():
                ch.close()
            raise OSError(f"Foxglove server not started on {self.host}:{self.requested_port}: {exc}") from exc
        log.info("Foxglove WebSocket server on ws://%s:%d", self.host, self.port)

    def subscribed(self, topic: str) -> bool:
        """A client is subscribed to ``topic`` (the SDK counts only subscribed clients as sinks)."""
        ch = self._channels.get(topic)
        return ch is not None and ch.has_sinks()

    # -- the pipeline thread ---------------------------------------------------------------
    def on_imu(self, sample: ImuSample) -> None:
        if self.subscribed(rf.TOPIC_IMU):
            self._put(("imu", sample, None))

    def on_frame(self, frame: Frame, result: FrameResult) -> None:
        self._put(("frame", frame, result))

    # -- its own thread --------------------------------------------------------------------
    def opened(self) -> None:
        if self.server is None:
            self.open()

    def _log(self, topic: str, data: bytes, t_ns: int) -> None:
        self._channels[topic].log(data, log_time=int(t_ns))
        self.stats.count(topic)

    def handle(self, kind: str, event, result: FrameResult | None) -> bool:
        self._last_t_ns = event.t_ns  # the docs go out on the sensor clock, like everything else
        if kind == "imu":
            self._log(rf.TOPIC_IMU, rf.encode_imu(event), event.t_ns)
            return True
        t_ns = result.t_ns if result is not None else event.t_ns
        if result is not None and result.fused_T_world_cam is not None:
            self._log(rf.TOPIC_ESTIMATE, rf.encode_pose(t_ns, result.fused_T_world_cam), t_ns)
        if result is not None and result.tag_pose is not None:
            self._log(TOPIC_TAG_POSE, rf.encode_pose(t_ns, result.tag_pose.T_world_cam), t_ns)
        if event.T_world_cam_true is not None and self.subscribed(rf.TOPIC_GROUND_TRUTH):
            self._log(rf.TOPIC_GROUND_TRUTH, rf.encode_pose(t_ns, event.T_world_cam_true), t_ns)
        if self.subscribed(rf.TOPIC_IMAGE) and event.image is not None:
            data = event.encoded
            if data is None:
                data = rf.encode_pixels(event.image, self.image_format, jpeg_quality=self.jpeg_quality)
            self._log(rf.TOPIC_IMAGE, rf.encode_image(event.t_ns, data), event.t_ns)
            if self.context is not None:
                camera = self.context.calibration.camera
                self._log(rf.TOPIC_CAMERA_CALIBRATION, rf.encode_camera_calibration(event.t_ns, camera),
                          event.t_ns)
        return True

    def tick(self) -> None:
        """The calibration and tag map again, for clients that joined since."""
        if self.context is None:
            return
        t_ns = self._last_t_ns if self._last_t_ns is not None else time.monotonic_ns()
        if self.subscribed(rf.TOPIC_CALIBRATION):
            self._log(rf.TOPIC_CALIBRATION, rf.encode_json(self.context.calibration.to_dict()), t_ns)
        if self.subscribed(rf.TOPIC_TAGMAP):
            self._log(rf.TOPIC_TAGMAP, rf.encode_json(self.context.tagmap.to_dict()), t_ns)

    def closed(self) -> None:
        if self.server is not None:
            self.server.stop()
            self.server = None

    def close(self, timeout: float = 10.0) -> None:
        super().close(timeout)
        if self.server is not None:  # never started a thread (no event came): stop it here
            self.server.stop()
            self.server = None

    def health(self) -> dict:
        h = super().health()
        h.update(port=self.port, **self._subs.summary())
        return h
