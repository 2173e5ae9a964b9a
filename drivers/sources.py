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

from core.samples import Event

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
