"""The pose filter's IMU history: late frames applied at their own time, later states re-propagated.

A camera frame reaches the filter up to ~35 ms after the IMU samples of its exposure, so the
filter keeps (readings, state, covariance) for ``FilterOptions.history_s`` and, when a frame or
a late sample arrives, puts a point at its time and re-propagates everything after it.

The covariance is propagated lazily: a step advances the nominal state at once and keeps what
the covariance step needs (``fusion.propagate.covariance_step``); an entry's covariance is
computed when it is first read (a frame's update at its time, an estimate, the state machine's
checks), from its predecessor's, so each step's 24 x 24 propagation runs at most once per state
it starts from. Re-propagation after a late frame then redoes only the nominal part of the later
steps; their covariances follow when something asks for them. The result is the same, bit for
bit, as propagating the covariance at every step (``tests/fusion/test_filter_history.py``).
"""

from __future__ import annotations

import bisect
import logging
import threading

import numpy as np

from fusion.filter_types import FusedEstimate
from fusion.propagate import covariance_step, nominal_step, readings_at
from fusion.state import P_SL, TH_SL, V_SL, NominalState

log = logging.getLogger(__name__)

# The pipeline thread steps and updates entries while outputs' threads read estimates (their
# covariance resolved on read): a pending covariance is resolved, set or re-stepped under this.
_RESOLVE_LOCK = threading.Lock()


class HistoryEntry:
    """One point of the history: readings at ``t_ns`` and the state after everything applied there.

    Attributes
    ----------
    t_ns : int                      IMU clock, ns
    accel, gyro : numpy.ndarray (3,)  readings at ``t_ns`` (interpolated at a frame's point)
    x : NominalState or None        nominal state (None before initialisation)
    P : numpy.ndarray (DIM, DIM) or None  error-state covariance, computed when first read
    q_att : numpy.ndarray (4,) or None  a BNO055 attitude applied here
    frame : tuple or None           (observations, tag_pose) applied here
    imu : bool                      a real IMU sample (False: a point made at a frame's time)
    gap_s : float or None           the IMU silence before this entry, s, when it is a gap: its
                                    widening is applied at every step into it, re-propagation too
    """

    __slots__ = ("t_ns", "accel", "gyro", "x", "_P", "_pending", "q_att", "frame", "imu", "gap_s")

    def __init__(self, t_ns: int, accel: np.ndarray, gyro: np.ndarray, x: NominalState | None = None,
                 P: np.ndarray | None = None, q_att: np.ndarray | None = None, frame: tuple | None = None,
                 imu: bool = True):
        self.t_ns = t_ns
        self.accel = accel
        self.gyro = gyro
        self.x = x
        self._P = P
        # (entry stepped from, its state, the step's kinematics, dt s, ImuNoise, gap widening or None)
        self._pending: tuple | None = None
        self.q_att = q_att
        self.frame = frame
        self.imu = imu
        self.gap_s: float | None = None

    @property
    def P(self) -> np.ndarray | None:
        if self._pending is not None:
            with _RESOLVE_LOCK:
                if self._pending is not None:
                    self._resolve()
        return self._P

    @P.setter
    def P(self, P: np.ndarray | None) -> None:
        with _RESOLVE_LOCK:
            self._pending = None
            self._P = P

    @property
    def covariance_pending(self) -> bool:
        """True while the covariance waits to be read (for tests and diagnostics)."""
        return self._pending is not None

    def step_from(self, prev: HistoryEntry, dt: float, noise, gap: tuple | None = None) -> None:
        """Advance the nominal state from ``prev`` over ``dt`` s (readings: the mean of the two
        entries'); the covariance is left pending. ``gap``: (inflate function, gap s), the widening
        of an IMU gap, applied after the step."""
        self.x, kin = nominal_step(prev.x, 0.5 * (prev.accel + self.accel), 0.5 * (prev.gyro + self.gyro),
                                   dt, noise.gravity)
        with _RESOLVE_LOCK:  # pending first: a reader in between resolves it rather than see None
            self._pending = (prev, prev.x, kin, dt, noise, gap)
            self._P = None

    def _resolve(self) -> None:
        # Walk back to the newest entry whose covariance is known, then step forward: a loop, not
        # recursion (an unread history can be a few hundred entries long).
        chain = [self]
        e = self._pending[0]
        while e._pending is not None:
            chain.append(e)
            e = e._pending[0]
        for e in reversed(chain):
            src, x_src, kin, dt, noise, gap = e._pending
            P = covariance_step(x_src, src._P, kin, dt, noise)
            if gap is not None:
                P = gap[0](P, gap[1])
            e._P = P
            e._pending = None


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

    def _step(self, prev: HistoryEntry, e: HistoryEntry) -> None:
        """Step ``e``'s nominal state from ``prev``; its covariance follows when read, widened by
        ``e.gap_s`` of IMU silence when ``e`` ends (or lies in) a gap."""
        gap = e.gap_s
        e.step_from(prev, (e.t_ns - prev.t_ns) * 1e-9, self.options.noise,
                    None if gap is None else (self._gap_inflated, gap))

    def _append(self, e: HistoryEntry) -> None:
        self._hist.append(e)
        self._times.append(e.t_ns)
        horizon = e.t_ns - int(self.options.history_s * 1e9)
        if self._times[0] < horizon and len(self._times) > 64:
            k = bisect.bisect_left(self._times, horizon)
            k = min(k, len(self._times) - 2)
            if k > 0:
                # The new oldest entry must not lean on the ones dropped: its covariance now
                # (nothing to do when it has been read already, as it is while frames arrive).
                self._hist[k].P  # noqa: B018 - read for its side effect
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
        prev, nxt = self._hist[k], self._next(k)
        e = HistoryEntry(t, *readings_at(prev, nxt, t), imu=False)
        if nxt is not None and nxt.gap_s is not None:
            # a point inside a gap: widened for the silence so far (the gap's end keeps its own,
            # whole: conservative where the two would overlap)
            e.gap_s = (t - prev.t_ns) * 1e-9
        self._step(prev, e)
        return e

    def _repropagate(self, k: int) -> None:
        """Recompute the states after entry ``k`` (re-applying their measurements); the
        covariances only where a measurement needs them, the others when read."""
        for i in range(k + 1, len(self._hist)):
            e = self._hist[i]
            self._step(self._hist[i - 1], e)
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
