"""The pose filter's IMU history: late frames applied at their own time, later states re-propagated.

A camera frame reaches the filter up to ~35 ms after the IMU samples of its exposure, so the
filter keeps (readings, state, covariance) for ``FilterOptions.history_s`` and, when a frame or
a late sample arrives, puts a point at its time and re-propagates everything after it.
"""

from __future__ import annotations

import bisect
import logging
from dataclasses import dataclass

import numpy as np

from fusion.filter_types import FusedEstimate
from fusion.propagate import propagate, readings_at
from fusion.state import P_SL, TH_SL, V_SL, NominalState

log = logging.getLogger(__name__)


@dataclass
class HistoryEntry:
    """One point of the history: readings at ``t_ns`` and the state after everything applied there."""

    t_ns: int
    accel: np.ndarray
    gyro: np.ndarray
    x: NominalState | None = None
    P: np.ndarray | None = None
    q_att: np.ndarray | None = None  # a BNO055 attitude applied here
    frame: tuple | None = None  # (observations, tag_pose) applied here
    imu: bool = True  # a real IMU sample (False: a point made at a frame's time)


class ImuHistoryMixin:
    """The history operations of ``fusion.filter.PoseFilter``.

    Uses the filter's ``_hist`` (list of ``HistoryEntry``, oldest first), ``_times`` (their
    ``t_ns``, for bisect), ``options``, ``_counts``, and its ``_apply_attitude``,
    ``_apply_frame`` (re-applied on re-propagation) and ``_entry_estimate``.
    """

    def _insert_late_imu(self, t: int, a: np.ndarray, w: np.ndarray) -> bool:
        """A sample older than frame points placed after the newest sample (a frame exposed ahead
        of the IMU): put it before them, let them hold its readings, re-propagate. False when the
        sample is simply out of order (older than another sample)."""
        k = bisect.bisect_left(self._times, t)  # the first point at or after t
        if k == 0 or self._times[k] == t or any(h.imu for h in self._hist[k:]):
            return False
        self._counts["imu"] += 1
        self._hist.insert(k, HistoryEntry(t, a, w))
        self._times.insert(k, t)
        for h in self._hist[k + 1:]:
            h.accel, h.gyro = a, w
        if self._hist[k - 1].x is not None:
            self._repropagate(k - 1)
        return True

    def _gap_inflated(self, P: np.ndarray, gap: float) -> np.ndarray:
        """The covariance after a gap in the IMU stream (a starved host, a UART stall): what the
        rig did in it is unknown beyond the two readings that bound it, an acceleration of
        ``gap_accel_sigma`` and a rate of ``gap_rate_sigma`` held through it."""
        sa, sw = self.options.gap_accel_sigma, self.options.gap_rate_sigma
        P = P.copy()
        k = np.arange(3)
        P[P_SL, P_SL][k, k] += (0.5 * sa * gap * gap) ** 2
        P[V_SL, V_SL][k, k] += (sa * gap) ** 2
        P[P_SL, V_SL][k, k] += 0.5 * sa * sa * gap**3
        P[V_SL, P_SL][k, k] += 0.5 * sa * sa * gap**3
        P[TH_SL, TH_SL][k, k] += (sw * gap) ** 2
        return P

    def _step(self, prev: HistoryEntry, e: HistoryEntry) -> tuple[NominalState, np.ndarray]:
        dt = (e.t_ns - prev.t_ns) * 1e-9
        return propagate(prev.x, prev.P, 0.5 * (prev.accel + e.accel), 0.5 * (prev.gyro + e.gyro), dt,
                         self.options.noise)

    def _append(self, e: HistoryEntry) -> None:
        self._hist.append(e)
        self._times.append(e.t_ns)
        horizon = e.t_ns - int(self.options.history_s * 1e9)
        if self._times[0] < horizon and len(self._times) > 64:
            k = bisect.bisect_left(self._times, horizon)
            k = min(k, len(self._times) - 2)
            if k > 0:
                del self._hist[:k]
                del self._times[:k]


    def _insert(self, t: int) -> int | None:
        """Index of a history entry at time ``t`` (creating it by partial propagation), or None."""
        k = bisect.bisect_right(self._times, t) - 1
        if k < 0 or self._hist[k].x is None:
            return None
        if self._hist[k].t_ns == t:
            return k
        self._hist.insert(k + 1, self._entry_between(k, t))
        self._times.insert(k + 1, t)
        return k + 1

    def _next(self, k: int) -> HistoryEntry | None:
        return self._hist[k + 1] if k + 1 < len(self._hist) else None

    def _entry_between(self, k: int, t: int) -> HistoryEntry:
        """A new entry at ``t`` after history entry ``k``: readings interpolated, state propagated."""
        prev = self._hist[k]
        e = HistoryEntry(t, *readings_at(prev, self._next(k), t), imu=False)
        e.x, e.P = self._step(prev, e)
        return e

    def _repropagate(self, k: int) -> None:
        """Recompute the states after entry ``k`` (re-applying their measurements)."""
        for i in range(k + 1, len(self._hist)):
            e = self._hist[i]
            e.x, e.P = self._step(self._hist[i - 1], e)
            if e.q_att is not None:
                self._apply_attitude(e)
            if e.frame is not None:
                self._apply_frame(e, *e.frame)


    def _estimate_at_time(self, t: int) -> FusedEstimate | None:
        """State at time ``t`` (IMU clock) by propagating from the history, without storing it."""
        k = bisect.bisect_right(self._times, t) - 1
        if k < 0 or self._hist[k].x is None:
            return None
        if self._hist[k].t_ns == t:
            return self._entry_estimate(self._hist[k])
        return self._entry_estimate(self._entry_between(k, t))

