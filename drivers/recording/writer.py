"""Writes a seapose MCAP recording from a background thread, so the pipeline never waits on the disk.

The pipeline thread calls ``write_imu`` / ``write_frame`` / ``write_ground_truth`` /
``write_estimate`` in arrival order; each call only puts an item on a bounded queue
(a full queue drops the item and counts it, per topic, in ``status()``). The writer
thread encodes, appends to zstd chunks, closes a chunk every ``chunk_span_s`` of
sensor time or ``flush_interval_s`` of wall time (whichever comes first) and fsyncs
at most every ``flush_interval_s``, so a power cut loses about a second at most.
A disk-space guard finishes the file cleanly when free space drops below
``min_free_bytes``.

``publish_time`` of each message is its arrival time on the sensor clock: the
largest ``t_ns`` handed to the recorder so far (or ``arrival_ns`` when the caller
knows better), so a replay that orders by publish time reproduces the live order.
"""

from __future__ import annotations

import errno
import logging
import os
import queue
import shutil
import threading
import time
from collections import Counter
from pathlib import Path

from mcap.writer import CompressionType, Writer

from calibration_store.schema import Calibration, TagMap
from core.geometry import Pose
from core.samples import Frame, ImuSample
from drivers.recording import format as rf

log = logging.getLogger(__name__)

_STOP = object()


class RecorderError(RuntimeError):
    """A recording could not be started (file exists, disk full, not writable)."""


class RecordingExists(RecorderError):
    """The file (or a symbolic link, even a dangling one) is already there; nothing was written."""


class InsufficientSpace(RecorderError):
    """Less free space than ``min_free_bytes`` on the recordings' disk; nothing was written."""


# A new recording never follows a symbolic link (a dangling one in the folder would redirect the
# write elsewhere) and never opens an existing file (two starts with one name would truncate each other).
_NO_LINK = getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0)
_CREATE_FLAGS = os.O_WRONLY | os.O_CREAT | os.O_EXCL | _NO_LINK
_OVERWRITE_FLAGS = os.O_WRONLY | os.O_CREAT | os.O_TRUNC | _NO_LINK


class Recorder:
    """One MCAP recording in progress.

    Parameters
    ----------
    path : str or Path
        The ``.mcap`` file to create (``O_EXCL | O_NOFOLLOW``): refused if anything, a dangling
        symbolic link included, has that name, unless ``overwrite`` (which still never
        follows a link).
    calibration : Calibration
        Written once on ``/calibration`` (and its intrinsics on ``/camera/calibration``).
    tagmap : TagMap
        Written once on ``/tagmap``.
    max_queue : int
        Items the queue holds before new ones are dropped (about 4 s at 100 Hz IMU + 30 fps).
    min_free_bytes : int
        The recording is finished cleanly when the disk's free space drops below this.
    image_format : {"jpeg", "png"}
        How frames without encoded bytes are compressed; PNG is lossless.
    jpeg_quality : int
    blocking : bool
        Wait for room instead of dropping (offline writers: ``simulate``, ``record``).
    chunk_span_s : float
        Longest sensor-time span of one chunk, s.
    flush_interval_s : float
        Longest wall time between chunk flush + fsync, s.
    overwrite : bool
    """

    def __init__(self, path: str | Path, calibration: Calibration, tagmap: TagMap, *,
                 max_queue: int = 512, min_free_bytes: int = 200 * 1024 * 1024,
                 image_format: str = "jpeg", jpeg_quality: int = 90, blocking: bool = False,
                 chunk_span_s: float = 0.5, flush_interval_s: float = 0.5,
                 chunk_size_bytes: int = 1024 * 1024, overwrite: bool = False):
        if image_format not in ("jpeg", "png"):
            raise ValueError(f"image_format must be 'jpeg' or 'png', got {image_format!r}")
        if max_queue < 1:
            raise ValueError("max_queue must be >= 1")
        self.path = Path(path)
        self.calibration = calibration
        self.tagmap = tagmap
        self.image_format = image_format
        self.jpeg_quality = int(jpeg_quality)
        self.min_free_bytes = int(min_free_bytes)
        self.blocking = blocking
        self._chunk_span_ns = int(chunk_span_s * 1e9)
        self._flush_interval_s = float(flush_interval_s)
        self._max_queue = int(max_queue)
        self._queue: queue.Queue = queue.Queue(maxsize=max_queue)
        self._lock = threading.Lock()
        self._arrival_ns: int | None = None
        self._accepting = True
        self.dropped: Counter[str] = Counter()
        self.written: Counter[str] = Counter()
        self._state = "recording"
        self._error: str | None = None
        self._t_first: int | None = None
        self._t_last: int | None = None
        self._channels: dict[str, int] = {}
        self._schemas: dict[str, int] = {}
        self.started_at = time.time()

        if os.path.lexists(self.path) and not overwrite:
            raise RecordingExists(f"{self.path} already exists")
        parent = self.path.parent if str(self.path.parent) else Path(".")
        parent.mkdir(parents=True, exist_ok=True)
        free = shutil.disk_usage(parent).free
        if free < self.min_free_bytes:
            raise InsufficientSpace(f"only {free / 1e6:.0f} MB free on {parent}, need "
                                    f"{self.min_free_bytes / 1e6:.0f} MB to record")
        try:
            fd = os.open(self.path, _OVERWRITE_FLAGS if overwrite else _CREATE_FLAGS, 0o644)
        except FileExistsError as exc:
            raise RecordingExists(f"{self.path} already exists") from exc
        except OSError as exc:
            if exc.errno == errno.ELOOP:
                raise RecordingExists(f"{self.path} is a symbolic link; recordings never follow one") from exc
            if exc.errno in (errno.ENOSPC, errno.EDQUOT):
                raise InsufficientSpace(f"cannot create {self.path}: {exc.strerror}") from exc
            raise RecorderError(f"cannot create {self.path}: {exc.strerror or exc}") from exc
        self._fh = os.fdopen(fd, "wb")
        try:
            self._writer = Writer(self._fh, chunk_size=chunk_size_bytes, compression=CompressionType.ZSTD)
            self._writer.start(profile=rf.PROFILE, library=rf.LIBRARY)
            self._thread = threading.Thread(target=self._run, name="seapose-recorder", daemon=True)
            self._thread.start()
        except BaseException:
            # leave nothing behind: the file we created is ours, and half a header is no recording
            self._fh.close()
            try:
                os.unlink(self.path)
            except OSError:
                log.exception("removing %s", self.path)
            raise
        log.info("recording to %s", self.path)

    # -- producer side (pipeline thread) ---------------------------------------------------
    def write_imu(self, sample: ImuSample, *, arrival_ns: int | None = None) -> bool:
        """Queue one IMU sample; False if it was dropped."""
        return self._put(rf.TOPIC_IMU, sample.t_ns, sample, arrival_ns)

    def write_frame(self, frame: Frame, encoded: bytes | None = None, *,
                    arrival_ns: int | None = None) -> bool:
        """Queue one frame; ``encoded`` is its PNG/JPEG bytes if the camera already has them."""
        return self._put(rf.TOPIC_IMAGE, frame.t_ns, (frame, encoded), arrival_ns)

    def write_ground_truth(self, t_ns: int, T_world_cam: Pose) -> bool:
        return self._put(rf.TOPIC_GROUND_TRUTH, t_ns, T_world_cam, None)

    def write_estimate(self, t_ns: int, T_world_cam: Pose) -> bool:
        return self._put(rf.TOPIC_ESTIMATE, t_ns, T_world_cam, None)

    def _put(self, topic: str, t_ns: int, payload, arrival_ns: int | None) -> bool:
        with self._lock:
            if not self._accepting:
                self.dropped[topic] += 1
                return False
            t_ns = int(t_ns)
            if arrival_ns is None:
                arrival_ns = t_ns if self._arrival_ns is None else max(self._arrival_ns, t_ns)
            self._arrival_ns = int(arrival_ns) if self._arrival_ns is None else max(self._arrival_ns,
                                                                                     int(arrival_ns))
            item = (topic, t_ns, int(arrival_ns), payload)
            if not self.blocking:
                try:
                    self._queue.put_nowait(item)
                except queue.Full:
                    self.dropped[topic] += 1
                    return False
                return True
        self._queue.put(item)  # blocking: outside the lock, the writer never takes it
        return True

    # -- writer thread ------------------------------------------------------------------------
    def _channel(self, topic: str) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            spec = rf.CHANNELS[topic]
            sid = self._schemas.get(spec.schema_name)
            if sid is None:
                sid = self._writer.register_schema(spec.schema_name, spec.schema_encoding, spec.schema_data())
                self._schemas[spec.schema_name] = sid
            cid = self._writer.register_channel(topic, spec.message_encoding, sid)
            self._channels[topic] = cid
        return cid

    def _add(self, topic: str, t_ns: int, publish_ns: int, data: bytes, sequence: int = 0) -> None:
        self._writer.add_message(self._channel(topic), log_time=t_ns, data=data,
                                 publish_time=publish_ns, sequence=sequence)
        self.written[topic] += 1
        self._t_first = t_ns if self._t_first is None else min(self._t_first, t_ns)
        self._t_last = t_ns if self._t_last is None else max(self._t_last, t_ns)

    def _write_header_docs(self, t_ns: int, publish_ns: int) -> None:
        """Calibration, intrinsics and tag map at the first event's time, in a chunk of their own."""
        self._add(rf.TOPIC_CALIBRATION, t_ns, publish_ns, rf.encode_json(self.calibration.to_dict()))
        self._add(rf.TOPIC_TAGMAP, t_ns, publish_ns, rf.encode_json(self.tagmap.to_dict()))
        self._add(rf.TOPIC_CAMERA_CALIBRATION, t_ns, publish_ns,
                  rf.encode_camera_calibration(t_ns, self.calibration.camera))
        self._writer.flush()

    def _encode(self, topic: str, t_ns: int, payload) -> tuple[bytes, int]:
        if topic == rf.TOPIC_IMU:
            return rf.encode_imu(payload), 0
        if topic == rf.TOPIC_IMAGE:
            frame, encoded = payload
            if encoded is None:
                encoded = rf.encode_pixels(frame.image, self.image_format, jpeg_quality=self.jpeg_quality)
            return rf.encode_image(t_ns, encoded), int(frame.seq) & 0xFFFFFFFF
        return rf.encode_pose(t_ns, payload), 0

    def _run(self) -> None:
        last_sync = time.monotonic()
        last_disk_check = 0.0
        chunk_t0: int | None = None
        header_written = False
        try:
            while True:
                try:
                    item = self._queue.get(timeout=0.1)
                except queue.Empty:
                    item = None
                if item is _STOP:
                    break
                if item is not None:
                    topic, t_ns, publish_ns, payload = item
                    if not header_written:
                        self._write_header_docs(t_ns, publish_ns)
                        header_written = True
                    data, seq = self._encode(topic, t_ns, payload)
                    self._add(topic, t_ns, publish_ns, data, seq)
                    chunk_t0 = t_ns if chunk_t0 is None else chunk_t0
                    if t_ns - chunk_t0 >= self._chunk_span_ns:
                        self._writer.flush()
                        chunk_t0 = None
                now = time.monotonic()
                if now - last_sync >= self._flush_interval_s:
                    self._writer.flush()
                    os.fsync(self._fh.fileno())
                    chunk_t0 = None
                    last_sync = now
                if now - last_disk_check >= 1.0:
                    last_disk_check = now
                    free = shutil.disk_usage(self.path.parent).free
                    if free < self.min_free_bytes:
                        log.warning("only %.0f MB free: stopping the recording %s", free / 1e6, self.path)
                        self._stop_accepting("disk_full")
                        break
        except Exception as exc:  # noqa: BLE001 - the pipeline must survive a failing disk
            log.exception("recording to %s failed", self.path)
            self._error = f"{type(exc).__name__}: {exc}"
            self._stop_accepting("error")
        finally:
            self._finish()

    def _stop_accepting(self, state: str) -> None:
        with self._lock:
            self._accepting = False
            self._state = state
        # Anything still queued is lost: count it, and unblock blocking producers.
        while True:
            try:
                item = self._queue.get_nowait()
            except queue.Empty:
                break
            if item is not _STOP:
                self.dropped[item[0]] += 1

    def _finish(self) -> None:
        try:
            self._writer.finish()
            self._fh.flush()
            os.fsync(self._fh.fileno())
        except Exception as exc:  # noqa: BLE001
            log.exception("finishing %s", self.path)
            self._error = self._error or f"{type(exc).__name__}: {exc}"
            self._state = "error"
        finally:
            try:
                self._fh.close()
            except OSError:
                log.exception("closing %s", self.path)
        if self._state == "recording":
            self._state = "stopped"
        log.info("recording %s %s: %d messages, %d dropped", self.path, self._state,
                 sum(self.written.values()), sum(self.dropped.values()))

    # -- control ---------------------------------------------------------------------------------
    def close(self, timeout: float = 30.0) -> dict:
        """Write what is queued, finish the file (summary, index) and return ``status()``."""
        with self._lock:
            was_accepting = self._accepting
            self._accepting = False
        if was_accepting and self._thread.is_alive():
            self._queue.put(_STOP)
        self._thread.join(timeout)
        if self._thread.is_alive():
            log.error("recorder thread did not finish within %.0f s", timeout)
        return self.status()

    @property
    def active(self) -> bool:
        return self._thread.is_alive() and self._accepting

    def status(self) -> dict:
        """JSON-ready state, counts per topic, drops per topic, queue depth and file size."""
        try:
            size = self.path.stat().st_size
        except OSError:
            size = None
        span = None if self._t_first is None else round((self._t_last - self._t_first) / 1e9, 3)
        state = self._state if (self._thread.is_alive() or self._state != "recording") else "stopped"
        return {
            "state": state,
            "path": str(self.path),
            "name": self.path.name,
            "started_at": self.started_at,
            "duration_s": span,
            "bytes": size,
            "messages": dict(self.written),
            "dropped": dict(self.dropped),
            "dropped_total": int(sum(self.dropped.values())),
            "queue": self._queue.qsize(),
            "max_queue": self._max_queue,
            "image_format": self.image_format,
            "error": self._error,
        }

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
