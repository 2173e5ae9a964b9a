"""The BNO055's own sample clock, tracked from when its samples reach the host.

The chip has no timestamps: its fusion outputs change every ``1/100 Hz`` of its internal
oscillator (datasheet 3.6.3, table 3-14), which is off by a percent or so, and the host only
sees when a reply carrying a new output arrived over the UART (after the wire time, kernel
and scheduling delays, or not at all during a stall). ``ChipClock`` puts each new sample on
the chip's grid ``t(k) = alpha + k * T``:

- Causality gives hard bounds. The chip latched the sample it returned after the request was
  sent and before the reply's last byte could leave it, so with ``s`` the send time and ``a``
  the arrival time, ``s + request wire time <= latch <= a - reply wire time``; and the sample
  it returned was produced at or before the latch, while the next one was not yet.
- The grid line is the lower envelope of ``a - reply wire time`` over a window of seconds: a
  linear program (the line below every point, as high as it can be at the window's centre)
  whose answer is an edge of the points' lower convex hull. Delays only push points up, so
  latency spikes and a starved reader never pull the line; its period tracks the oscillator.
- Slots are counted exactly where that is possible: when the previous read (which still
  returned the old outputs, or the previous sample) latched less than one shortest period
  before this one, exactly one sample was produced in between. Such *anchors* alone feed the
  envelope, so a wrong guess elsewhere can never drag the period with it (a slot count taken
  from a drifting line would agree with that line and lock a wrong period in).
- Elsewhere (reads farther apart, a stall) a sample takes the smallest slot the line and the
  causal bounds allow. Slots skipped are samples the host missed: a 120 ms stall becomes a
  120 ms gap at its place, not a burst of late samples.

The period is observable only through reads closer together than the chip's period: the
source polls at about twice the chip's rate for that. A host starved for long stretches
(reads 10 ms or more apart) keeps the last period and phase it learnt.

References
----------
Bosch Sensortec, BNO055 data sheet BST-BNO055-DS000-14, 3.6.3 (fusion output rate 100 Hz).
S. B. Moon, P. Skelly, D. Towsley, "Estimation and removal of clock skew from network delay
measurements", IEEE INFOCOM 1999 (the linear-programming lower-envelope fit used here).
"""

from __future__ import annotations

import collections
import logging
import math
from dataclasses import dataclass

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ChipStamp:
    """Where one sample sits on the chip's grid.

    Attributes
    ----------
    t_ns : int
        Estimated time the chip produced the sample, on the host's monotonic clock, ns.
    slot : int
        Grid index since the model (re)started.
    missed : int
        Chip samples between the previous stamped sample and this one that the host never saw.
    """

    t_ns: int
    slot: int
    missed: int


_PHASE_SLOTS = 100       # the last second of samples fixes the phase


def _lower_hull(pts: list[tuple[int, float]]) -> list[tuple[int, float]]:
    """Lower convex hull of points sorted by strictly increasing x (Andrew's monotone chain)."""
    hull: list[tuple[int, float]] = []
    for p in pts:
        while len(hull) >= 2:
            (x1, y1), (x2, y2) = hull[-2], hull[-1]
            if (x2 - x1) * (p[1] - y1) - (y2 - y1) * (p[0] - x1) <= 0:
                hull.pop()
            else:
                break
        hull.append(p)
    return hull


class ChipClock:
    """Period and phase of the chip's sample grid, from send and arrival times of new samples.

    Parameters
    ----------
    nominal_hz : float
        The chip's nominal output rate (100 Hz in the fusion modes).
    request_s, reply_s : float
        Wire time of the read request and of its reply at the baud rate, s (the causal bounds).
    tolerance : float
        Largest relative error of the chip's oscillator accepted for the period (0.05: 5 %).
    window_s : float
        Span of the recent samples the envelope is fitted on, s.
    refit_every : int
        Samples between two fits once the window holds a few hundred (every sample before).

    Attributes
    ----------
    counters : dict
        ``samples``, ``anchors`` (samples whose slot was counted exactly), ``missed`` (slots
        skipped), ``clamped`` (stamps the line put outside the sample's causal bounds, moved
        inside them), ``resets`` (model started again), ``fits``, ``inconsistent`` (an anchor no
        slot could explain: the model restarts from it).
    """

    def __init__(self, nominal_hz: float, *, request_s: float, reply_s: float, tolerance: float = 0.05,
                 window_s: float = 10.0, refit_every: int = 20):
        if not nominal_hz > 0:
            raise ValueError(f"nominal_hz must be > 0, got {nominal_hz!r}")
        if not 0 < tolerance < 0.5:
            raise ValueError(f"tolerance must lie in (0, 0.5), got {tolerance!r}")
        self.nominal_period_ns = 1e9 / float(nominal_hz)
        self.request_ns = float(request_s) * 1e9
        self.reply_ns = float(reply_s) * 1e9
        self.tolerance = float(tolerance)
        self.window_ns = float(window_s) * 1e9
        self.refit_every = int(refit_every)
        self.counters = {"samples": 0, "anchors": 0, "clamped": 0, "missed": 0, "resets": 0, "fits": 0,
                         "inconsistent": 0}
        self.reset()

    # ------------------------------------------------------------------ model
    def reset(self) -> None:
        """Forget the grid (the chip rebooted or the link was reopened: a new phase)."""
        self._alpha_ns: float | None = None      # line value at slot 0 (upper bound of the latch)
        self._period_ns = self.nominal_period_ns
        self._pts: collections.deque[tuple[int, float]] = collections.deque()
        self._slot = -1
        self._last_t_ns: int | None = None
        self._last_lower: float | None = None    # earliest latch of the previous read
        self._chained = False                    # the slot count since the last anchor is exact
        self._since_fit = 0
        self.counters["resets"] += 1

    @property
    def rate_hz(self) -> float:
        """The chip's output rate as estimated now, Hz."""
        return 1e9 / self._period_ns

    def _line(self, k: int) -> float:
        return self._alpha_ns + k * self._period_ns

    def poll(self, t_sent_ns: int, t_arrived_ns: int, new: bool) -> ChipStamp | None:
        """Account for one successful read; place it on the grid if its outputs are ``new``.

        Parameters
        ----------
        t_sent_ns : int
            Monotonic time just before the read request (the attempt that succeeded) was
            written, ns.
        t_arrived_ns : int
            Monotonic time its reply had fully arrived, ns.
        new : bool
            The outputs differ from the previous read's (a repeat means the chip had produced
            nothing new by then, which bounds where its next sample can lie).

        Returns
        -------
        ChipStamp or None
            None for a repeat.
        """
        upper = float(t_arrived_ns) - self.reply_ns       # latest possible latch
        lower = float(t_sent_ns) + self.request_ns        # earliest possible latch
        bracket_lo, self._last_lower = self._last_lower, lower
        if not new:
            return None
        self.counters["samples"] += 1
        if self._alpha_ns is None:
            self._alpha_ns = upper
            self._slot = 0
            self._chained = True
            self._add(0, upper)
            return self._finish(0, 0)
        T = self._period_ns
        # the chip moved on between the previous read's latch and this one's: when those are
        # closer than the shortest possible period, exactly one sample was produced in between
        tight = bracket_lo is not None and upper - bracket_lo < self.nominal_period_ns * (1 - self.tolerance)
        k_hi = math.floor((upper - self._alpha_ns) / T + 0.05)   # the latest slot the line allows
        if tight and self._chained:
            k = self._slot + 1
        elif tight:
            # the first anchor after reads far apart: its slot from the line, which may also
            # correct the count guessed for the samples in between (never the stamps given)
            k = max(k_hi, self._pts[-1][0] + 1) if self._pts else k_hi
        else:
            # the slot in force at the earliest possible latch (the delays that stretch a read
            # are mostly the host's, after the latch), within what the line allows; not
            # fitted, so a slot off by one here costs one stamp, never the grid
            k = max(self._slot + 1, math.floor((lower - self._alpha_ns) / T))
            if k_hi >= self._slot + 1:
                k = min(k, k_hi)
        self._chained = tight
        if tight and upper < self._line(k) - 0.5 * T:
            self.counters["inconsistent"] += 1
            log.info("chip clock: a sample %.1f ms ahead of its grid; starting the grid again",
                     (self._line(k) - upper) / 1e6)
            self._alpha_ns = upper - k * T
            self._pts.clear()
        missed = max(0, k - self._slot - 1)
        self._slot = k
        if tight:
            self.counters["anchors"] += 1
            self._add(k, upper)
            return self._finish(k, missed)
        # a line not checked by an anchor for a while may have drifted: the sample was produced
        # after the previous read's latch and no more than a period before this one's
        earliest = lower - self.nominal_period_ns * (1 + self.tolerance)
        if bracket_lo is not None:
            earliest = max(earliest, bracket_lo)
        return self._finish(k, missed, clamp=(earliest, upper))

    def _finish(self, k: int, missed: int, clamp: tuple[float, float] | None = None) -> ChipStamp:
        t_line = self._line(k)
        if clamp is not None and not clamp[0] < t_line <= clamp[1]:
            self.counters["clamped"] += 1
            t_line = min(max(t_line, clamp[0]), clamp[1])
        t = int(round(t_line))
        if self._last_t_ns is not None and t <= self._last_t_ns:
            t = self._last_t_ns + 1          # never backwards, whatever a refit did to the line
        self._last_t_ns = t
        self.counters["missed"] += missed
        return ChipStamp(t, k, missed)

    def _add(self, k: int, upper: float) -> None:
        self._pts.append((k, upper))
        while self._pts and upper - self._pts[0][1] > self.window_ns:
            self._pts.popleft()
        # lower the line at once when a point undercuts it (a faster-than-ever arrival)
        if upper < self._line(k):
            self._alpha_ns = upper - k * self._period_ns
        self._since_fit += 1
        if len(self._pts) < 200 or self._since_fit >= self.refit_every:
            self._fit()

    def _fit(self) -> None:
        """The line below every point in the window that is highest at the window's mean slot."""
        self._since_fit = 0
        pts = list(self._pts)
        if len(pts) < 2:
            return
        self.counters["fits"] += 1
        lo, hi = self.nominal_period_ns * (1 - self.tolerance), self.nominal_period_ns * (1 + self.tolerance)
        k_mean = sum(k for k, _ in pts) / len(pts)
        hull = _lower_hull(pts)
        slope = None
        for (x1, y1), (x2, y2) in zip(hull, hull[1:], strict=False):
            if x1 <= k_mean <= x2:
                slope = (y2 - y1) / (x2 - x1)
                break
        if slope is None:
            slope = self._period_ns
        # an oscillator is never that far off: a short or odd window, stay within the tolerance
        slope = min(max(slope, lo), hi)
        self._period_ns = slope
        # the phase from the recent points only, so that a slope still uncertain (a short
        # window) extrapolates from where the samples are now
        k_recent = pts[-1][0] - _PHASE_SLOTS
        self._alpha_ns = min(y - k * slope for k, y in pts if k >= k_recent)

    def status(self) -> dict:
        """Estimated rate (Hz) and period (s), the slot reached, and the counters."""
        return {"rate_hz": round(self.rate_hz, 4), "period_s": round(self._period_ns * 1e-9, 9),
                "slot": self._slot, "window_samples": len(self._pts), **self.counters}
