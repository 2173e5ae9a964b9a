"""The output protocol: ``start(context)``, ``on_imu``, ``on_frame``, ``health()``, ``close()``.

A runtime (the server's ``app.runtime.Runtime``, ``seapose record``, ``seapose replay``) calls,
on its one pipeline thread:

- ``start(context)`` before the first event, and again with a new context when the calibration
  or the tag map in force changes;
- ``on_imu(sample)`` after the filter has propagated on ``sample``; ``context.estimate()`` gives
  the fused estimate at that sample (built on demand: an output that does not ask costs nothing);
- ``on_frame(frame, result)`` after the frame went through the pipeline: ``result`` is a
  ``fusion.pipeline.FrameResult`` carrying the fused estimate (``fused_T_world_cam``) and the
  tag-only pose (``tag_pose``);
- ``close()`` once at the end.

``health()`` may be called from any thread: one JSON-ready line for ``/api/v1/status``
(``OutputHealth.to_dict``: state, rate, counts, errors, last error).
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

from calibration_store.schema import Calibration, TagMap
from core.samples import Frame, ImuSample
from drivers.sources import RateMeter
from fusion.pipeline import FrameResult

log = logging.getLogger(__name__)

_NO_ITEM = object()  # the worker woke for a tick, not for an event


@dataclass(frozen=True)
class OutputContext:
    """What an output knows of the run.

    Attributes
    ----------
    calibration : Calibration
        The calibration in force.
    tagmap : TagMap
        The tag map in force.
    estimate : callable () -> fusion.filter.FusedEstimate or None
        The fused estimate at the latest IMU sample. Call it only from ``on_imu`` / ``on_frame``
        (it reads the filter, which belongs to the pipeline thread).
    recent_estimate : callable (max_age_s) -> fusion.filter.FusedEstimate or None, optional
        An estimate at most ``max_age_s`` old, shared with whoever asked before (the server's
        snapshot); for a pose shown at a display rate. None: ``estimate`` is all there is. The
        same thread rule.
    """

    calibration: Calibration
    tagmap: TagMap
    estimate: Callable[[], object | None]
    recent_estimate: Callable[[float], object | None] | None = None


@runtime_checkable
class Output(Protocol):
    """A consumer of the pipeline's results; see the module docstring for the call order."""

    name: str

    def start(self, context: OutputContext) -> None: ...

    def on_imu(self, sample: ImuSample) -> None: ...

    def on_frame(self, frame: Frame, result: FrameResult) -> None: ...

    def health(self) -> dict: ...

    def close(self) -> None: ...


class OutputHealth:
    """The counters behind an output's health line; ticked on one thread, read on any."""

    def __init__(self) -> None:
        self.rate = RateMeter()
        self.counts: Counter[str] = Counter()
        self.errors = 0
        self.last_error: str | None = None
        self._lock = threading.Lock()

    def sent(self, what: str = "sent") -> None:
        self.rate.tick()
        with self._lock:
            self.counts[what] += 1

    def count(self, what: str) -> None:
        with self._lock:
            self.counts[what] += 1

    def failed(self, exc: BaseException) -> None:
        with self._lock:
            self.errors += 1
            self.last_error = f"{type(exc).__name__}: {exc}"

    def to_dict(self, state: str) -> dict:
        with self._lock:
            return {"state": state, "rate_hz": self.rate.hz(), "counts": dict(self.counts),
                    "errors": self.errors, "last_error": self.last_error}


class QueuedOutput:
    """Base of an output that does I/O: ``on_imu`` / ``on_frame`` only put the event on a bounded
    queue (a full queue drops it and counts ``dropped``; ``blocking`` waits instead, for offline
    runs that must lose nothing), and its own thread calls ``handle(kind, event, result)``.

    Subclasses implement ``handle`` (``kind`` is ``"imu"`` or ``"frame"``; ``result`` is None for
    IMU samples) and may override ``opened`` / ``closed`` for what happens on their thread first
    and last. An exception in ``handle`` is counted in ``health()`` and the output carries on.
    ``handle`` returning False means it chose to send nothing: not counted as ``sent``.
    A subclass that sets ``tick_s`` also gets ``tick()`` on its thread about every ``tick_s``
    seconds, events or not (a link's heartbeat and its incoming messages).
    """

    name = "queued"
    tick_s: float | None = None

    def __init__(self, *, max_queue: int = 256, blocking: bool = False):
        if max_queue < 1:
            raise ValueError("max_queue must be >= 1")
        self.blocking = blocking
        self.context: OutputContext | None = None
        self.stats = OutputHealth()
        self._queue: queue.Queue = queue.Queue(maxsize=max_queue)
        self._thread: threading.Thread | None = None
        self._state = "idle"

    # -- the pipeline thread ----------------------------------------------------------------
    def start(self, context: OutputContext) -> None:
        self.context = context
        if self._thread is None:
            self._state = "running"
            self._thread = threading.Thread(target=self._run, name=f"output-{self.name}", daemon=True)
            self._thread.start()

    def on_imu(self, sample: ImuSample) -> None:
        self._put(("imu", sample, None))

    def on_frame(self, frame: Frame, result: FrameResult) -> None:
        self._put(("frame", frame, result))

    def _put(self, item: tuple) -> None:
        if self._thread is None or self._state != "running":
            self.stats.count("dropped")
            return
        try:
            self._queue.put(item, block=self.blocking)
        except queue.Full:
            self.stats.count("dropped")

    def close(self, timeout: float = 10.0) -> None:
        """Handle what is queued, then stop the thread."""
        if self._thread is None:
            return
        self._state = "closing"
        self._queue.put(None)  # the worker drains the queue before it reaches this
        self._thread.join(timeout)
        if self._thread.is_alive():
            log.error("output %s did not finish within %.0f s", self.name, timeout)
        self._state = "closed"

    def health(self) -> dict:
        h = self.stats.to_dict(self._state)
        h["queue"] = self._queue.qsize()
        return h

    # -- its own thread ---------------------------------------------------------------------
    def opened(self) -> None:
        """Called on the output's thread before the first event."""

    def closed(self) -> None:
        """Called on the output's thread after the last event."""

    def handle(self, kind: str, event, result: FrameResult | None) -> bool | None:
        raise NotImplementedError

    def tick(self) -> None:
        """Called on the output's thread about every ``tick_s`` seconds (if ``tick_s`` is set)."""

    def _next_item(self, next_tick: float) -> tuple[object, float]:
        """The next queued item (or ``_NO_ITEM`` when a tick is due first) and the next tick time."""
        if self.tick_s is None:
            return self._queue.get(), next_tick
        now = time.monotonic()
        if now >= next_tick:
            self._tick_once()
            return _NO_ITEM, now + self.tick_s
        try:
            return self._queue.get(timeout=next_tick - now), next_tick
        except queue.Empty:
            return _NO_ITEM, next_tick

    def _tick_once(self) -> None:
        try:
            self.tick()
        except Exception as exc:  # noqa: BLE001 - counted, shown in status, the output goes on
            if self.stats.errors == 0:
                log.exception("output %s failed in tick", self.name)
            self.stats.failed(exc)

    def _run(self) -> None:
        try:
            self.opened()
        except Exception as exc:  # noqa: BLE001 - an output must never take the pipeline down
            log.exception("output %s failed to open", self.name)
            self.stats.failed(exc)
            self._state = "error"
            return
        next_tick = time.monotonic()
        while True:
            item, next_tick = self._next_item(next_tick)
            if item is _NO_ITEM:
                continue
            if item is None:
                break
            try:
                if self.handle(*item) is not False:
                    self.stats.sent()
            except Exception as exc:  # noqa: BLE001 - counted, shown in status, the output goes on
                if self.stats.errors == 0:
                    log.exception("output %s failed", self.name)
                self.stats.failed(exc)
        try:
            self.closed()
        except Exception as exc:  # noqa: BLE001
            log.exception("output %s failed to close", self.name)
            self.stats.failed(exc)
