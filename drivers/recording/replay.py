"""``ReplayRig``: a recording played back behind the ``Rig`` interface, at real time, faster, or as
fast as possible, with seek (the file is read by ``drivers.recording.reader.Recording``)."""

from __future__ import annotations

import logging
import os
import threading
import time
from collections import Counter
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import numpy as np

from calibration_store.schema import Calibration, TagMap
from core.geometry import Pose
from core.samples import Event, Frame
from drivers.recording import format as rf
from drivers.recording.reader import EVENT_CODES, TOPIC_CODES, Recording

log = logging.getLogger(__name__)


def _usable_cpus() -> int:
    """CPUs this process may run on (its affinity where the OS has one, e.g. under ``taskset``)."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


class ReplayRig:
    """A recording played back behind the ``drivers.sources.Rig`` interface.

    Parameters
    ----------
    path : str or Path
        A seapose ``.mcap`` recording (complete or cut short).
    speed : float or None
        None: as fast as the consumer takes events; 1.0: real time; 2.0: twice as fast.
    loop : bool
        Start again at the end; times keep increasing (each pass is shifted by the
        recording's span plus one IMU period), so filters see a continuous clock.
    prefetch : int or None
        Frames decompressed ahead on a worker thread (0: none, all in the caller's thread).
        None: 4 when this process may run on more than one CPU, else 0 (on one CPU the thread
        only adds switching: measured 10.1x against 10.4x real time for `seapose replay`).

    Attributes
    ----------
    calibration : Calibration
        From the file's ``/calibration``, with ``/camera/calibration``'s intrinsics.
    tagmap : TagMap
        From the file's ``/tagmap``.
    warnings : list of str
        Truncation or damage found while indexing.
    """

    def __init__(self, path: str | Path, *, speed: float | None = None, loop: bool = False,
                 prefetch: int | None = None):
        if speed is not None and not speed > 0:
            raise ValueError(f"speed must be > 0 or None, got {speed!r}")
        self.recording = Recording(path)
        self.path = self.recording.path
        self.speed = speed
        self.loop = loop
        if prefetch is None:
            prefetch = 4 if _usable_cpus() > 1 else 0
        self.prefetch = max(0, int(prefetch))
        self.calibration: Calibration = self.recording.calibration
        self.tagmap: TagMap = self.recording.tagmap
        self.warnings = self.recording.warnings
        self._lock = threading.Lock()
        self._closed = threading.Event()
        self._seek_to: int | None = None
        self._pos = 0
        self._loops = 0
        self._offset_ns = 0
        self._state = "ready"
        self._n = Counter()
        self._t_now: int | None = None
        self._active = 0
        rec = self.recording
        imu_t = rec.log_time[rec.code == TOPIC_CODES[rf.TOPIC_IMU]]
        period = int(np.median(np.diff(imu_t))) if len(imu_t) > 1 else 10_000_000
        self._loop_shift_ns = rec.t_last - rec.t_first + max(period, 1)
        self.duration_s = (rec.t_last - rec.t_first) / 1e9
        n_frames = rec.count(rf.TOPIC_IMAGE)
        self._msgs_per_frame = max(1, int(np.ceil(len(rec) / max(1, n_frames))))
        log.info("replaying %s: %.1f s, %d IMU samples, %d frames%s", self.path.name, self.duration_s,
                 rec.count(rf.TOPIC_IMU), rec.count(rf.TOPIC_IMAGE),
                 " (cut short)" if rec.truncated else "")

    # -- Rig -------------------------------------------------------------------------------------
    def events(self) -> Iterator[Event]:
        """``ImuSample`` and ``Frame`` objects in arrival order, paced by ``speed``.

        Frames ``prefetch`` ahead are decompressed on a worker thread while the consumer
        works (OpenCV's decoder releases the GIL); the events are the same either way.
        """
        from concurrent.futures import ThreadPoolExecutor

        self._state = "playing"
        self._active += 1
        pool = ThreadPoolExecutor(1, thread_name_prefix="seapose-replay") if self.prefetch else None
        try:
            yield from self._play(pool)
        finally:
            if pool is not None:
                pool.shutdown(wait=True, cancel_futures=True)
            self._active -= 1
            if self._closed.is_set() and not self._active:
                self.recording.close()

    def _play(self, pool) -> Iterator[Event]:
        rec = self.recording
        n = len(rec)
        is_event = np.isin(rec.code, EVENT_CODES)
        imu_code = TOPIC_CODES[rf.TOPIC_IMU]
        frame_pos = np.flatnonzero(rec.code == TOPIC_CODES[rf.TOPIC_IMAGE])
        ahead: dict[int, object] = {}  # message index -> Future of (t, data, pixels) or exception
        next_frame = 0  # index into frame_pos of the next frame to submit
        anchor: tuple[float, int] | None = None
        while not self._closed.is_set():
            with self._lock:
                jumped = False
                if self._seek_to is not None:
                    self._pos = int(np.searchsorted(rec.key, self._seek_to, side="left"))
                    self._seek_to = None
                    jumped = True
                i = self._pos
                if i >= n:
                    if not self.loop:
                        break
                    self._loops += 1
                    self._offset_ns = self._loops * self._loop_shift_ns
                    self._pos = i = 0
                    jumped = True
                self._pos = i + 1
            if jumped:
                anchor = None
                ahead.clear()
                next_frame = int(np.searchsorted(frame_pos, i))
            if not is_event[i]:
                continue
            is_imu = rec.code[i] == imu_code
            if pool is not None and not is_imu:
                next_frame = max(next_frame, int(np.searchsorted(frame_pos, i)))
                limit = i + self._msgs_per_frame * self.prefetch
                while next_frame < len(frame_pos) and frame_pos[next_frame] <= limit:
                    j = int(frame_pos[next_frame])
                    ahead[j] = pool.submit(rf.decode_pixels, rf.decode_image(rec.message(j).data)[1])
                    next_frame += 1
            if self.speed is not None:
                key = int(rec.key[i])
                if anchor is None:
                    anchor = (time.monotonic(), key)
                wait = anchor[0] + (key - anchor[1]) / 1e9 / self.speed - time.monotonic()
                if wait > 0 and self._closed.wait(wait):
                    break
            event = self._decode(i, is_imu, ahead.pop(i, None))
            if event is None:
                continue
            self._t_now = event.t_ns
            yield event
        self._state = "closed" if self._closed.is_set() else "ended"

    def _decode(self, i: int, is_imu: bool, pixels=None) -> Event | None:
        rec = self.recording
        msg = rec.message(i)
        try:
            if is_imu:
                event: Event = rf.decode_imu(msg.data)
                if event.t_ns != msg.log_time:
                    event = replace(event, t_ns=msg.log_time)
                self._n["imu"] += 1
            else:
                if pixels is not None:
                    image = pixels.result()
                else:
                    image = rf.decode_pixels(rf.decode_image(msg.data)[1])
                seq = msg.sequence if rec.use_sequence else int(rec.frame_ordinal[i])
                event = Frame(t_ns=msg.log_time, image=image, seq=seq,
                              T_world_cam_true=rec.ground_truth(msg.log_time))
                self._n["frames"] += 1
        except rf.RecordingError as exc:
            self._n["bad_messages"] += 1
            if self._n["bad_messages"] <= 5:
                log.warning("skipping a bad message at %d ns: %s", msg.log_time, exc)
            return None
        if self._offset_ns:
            event = replace(event, t_ns=event.t_ns + self._offset_ns)
        return event

    def seek(self, t_ns: int) -> None:
        """Continue with the first event arriving at or after ``t_ns`` (the recording's own clock)."""
        with self._lock:
            self._seek_to = int(t_ns)

    def ground_truth(self, t_ns: int) -> Pose | None:
        """Recorded ``T_world_cam`` at ``t_ns`` (as the events carry it), or None."""
        if self._offset_ns and t_ns - self._offset_ns >= self.recording.t_first:
            t_ns -= self._offset_ns
        return self.recording.ground_truth(t_ns)

    @property
    def has_ground_truth(self) -> bool:
        return self.recording.has_ground_truth

    def status(self) -> dict:
        rec = self.recording
        pos = None if self._t_now is None else round((self._t_now - self._offset_ns - rec.t_first) / 1e9, 3)
        return {
            "state": self._state,
            "kind": "replay",
            "path": str(self.path),
            "speed": self.speed,
            "loop": self.loop,
            "loops": self._loops,
            "position_s": pos,
            "duration_s": round(self.duration_s, 3),
            "imu_samples": self._n["imu"],
            "frames": self._n["frames"],
            "bad_messages": self._n["bad_messages"],
            "truncated": rec.truncated,
            "warnings": list(self.warnings),
        }

    def close(self) -> None:
        """End ``events()`` (from any thread) and release the file once no generator uses it."""
        self._closed.set()
        self._state = "closed"
        if not self._active:
            self.recording.close()

    def __enter__(self) -> ReplayRig:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
