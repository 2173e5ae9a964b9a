"""The one narrow interface behind which the simulated rig, the real devices and recordings sit.

Every backend yields the same two kinds of timestamped event (``core.samples``: ``ImuSample``
and ``Frame``, in DESIGN.md units).

A backend is a ``Rig``: it owns its sensors, knows the calibration and tag map in
force, and hands out events in the order they *arrive* (a frame arrives after the
IMU samples taken during its readout, as on the real Pi), each carrying the
time it was *taken* (``t_ns``). Consumers (fusion, app) never ask which backend
they got; a name -> class table (``drivers.registry``) picks it.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Iterator
from typing import TYPE_CHECKING, Protocol, runtime_checkable

from core.samples import Event, Frame

if TYPE_CHECKING:
    from calibration_store.schema import Calibration, TagMap


@runtime_checkable
class Rig(Protocol):
    """A complete sensor head: IMU + camera + what is known about them.

    ``events()`` yields ``ImuSample`` and ``Frame`` objects in arrival order and
    ends when the source ends (a recording's last message, a simulation's
    duration); live rigs never end until ``close()``.
    """

    calibration: Calibration
    tagmap: TagMap

    def events(self) -> Iterator[Event]: ...

    def status(self) -> dict: ...

    def close(self) -> None: ...


class RateMeter:
    """Events per second over the last ``window_s``, ticked and read from any threads (the one
    rate figure of every source's and the runtime's ``status``)."""

    def __init__(self, window_s: float = 2.0):
        self._t: deque[float] = deque()
        self._window = float(window_s)
        self._lock = threading.Lock()

    def tick(self, t: float | None = None) -> None:
        """One event at monotonic time ``t`` s (None: now)."""
        with self._lock:
            self._t.append(time.monotonic() if t is None else t)
            self._trim(self._t[-1])

    def hz(self) -> float:
        """Events per second in the window (0 with fewer than two)."""
        with self._lock:
            self._trim(time.monotonic())
            if len(self._t) < 2 or self._t[-1] <= self._t[0]:
                return 0.0
            return round((len(self._t) - 1) / (self._t[-1] - self._t[0]), 2)

    def _trim(self, now: float) -> None:
        while self._t and now - self._t[0] > self._window:
            self._t.popleft()


class ArrivalQueue:
    """The arrival-ordered merge of a rig's IMU samples and frames, for a consumer that may lag.

    A pipeline starved of CPU cannot keep up with 30 frames a second, but it can with 100 IMU
    samples: so ``put`` never blocks and never drops a sample to make room for a frame. When
    more than ``max_frames`` frames wait, the oldest waiting frame is dropped (a frame that
    old is of little use to a real-time estimate, and the filter must not lose the IMU that
    bridges it); only past ``max_events`` (a consumer stopped for minutes) does the oldest
    event of any kind go.

    Parameters
    ----------
    max_frames : int
        Frames allowed to wait.
    max_events : int
        Events of any kind allowed to wait.

    Attributes
    ----------
    dropped_frames, dropped_events : int
        Frames dropped for a newer one; events (of any kind) dropped for room.
    """

    def __init__(self, max_frames: int = 4, max_events: int = 20000):
        if max_frames < 1 or max_events < max_frames:
            raise ValueError(f"need 1 <= max_frames <= max_events, got {max_frames}, {max_events}")
        self.max_frames = int(max_frames)
        self.max_events = int(max_events)
        self._q: deque = deque()
        self._frames = 0
        self._cv = threading.Condition()
        self.dropped_frames = 0
        self.dropped_events = 0

    def put(self, ev) -> None:
        """Queue ``ev`` (a ``Frame``, an ``ImuSample``, or any marker object), without blocking."""
        with self._cv:
            if isinstance(ev, Frame):
                if self._frames >= self.max_frames:
                    for i, old in enumerate(self._q):
                        if isinstance(old, Frame):
                            del self._q[i]
                            self._frames -= 1
                            self.dropped_frames += 1
                            break
                self._frames += 1
            self._q.append(ev)
            while len(self._q) > self.max_events:
                if isinstance(self._q.popleft(), Frame):
                    self._frames -= 1
                self.dropped_events += 1
            self._cv.notify()

    def get(self, timeout: float | None = None):
        """The oldest waiting event, or None after ``timeout`` s with none."""
        with self._cv:
            if not self._q:
                self._cv.wait(timeout)
            if not self._q:
                return None
            ev = self._q.popleft()
            if isinstance(ev, Frame):
                self._frames -= 1
            return ev

    def __len__(self) -> int:
        with self._cv:
            return len(self._q)
