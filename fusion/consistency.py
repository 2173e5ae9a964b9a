"""Consistency of the tag innovations over time: the pixel noise the images really have.

Every tag the filter sees gives a normalised innovation squared (NIS, 8 dof: four corners)
before the per-tag gate. For a consistent filter its median is that of chi-square with 8 dof
(7.34). Turbid water, blur and noise make real corners noisier than a clear-water figure
(measured on the simulated turbid runs: 0.65 px median corner error against 0.06 px in clear
water), and a filter that keeps the clear-water figure gates true tags and reports a
covariance it does not have. The monitor keeps the per-tag NIS of the last ``window_s``
seconds, each rescaled to the configured pixel sigma (``nis * scale**2``: the NIS had the
pixel noise been the base figure; exact when the pixel noise dominates the innovation, an
over-estimate, so a conservative one, when the state's own uncertainty does), and gives the
pixel-noise scale that makes their median consistent, never below 1 (the configured figure)
and never above ``max_scale``. The median, not the mean: a false detection or a moved tag is
one large NIS, not a shift of all of them.

References
----------
Bar-Shalom, Li, Kirubarajan 2001, "Estimation with Applications to Tracking and Navigation",
sec. 5.4 (filter consistency, the NIS test over a sliding window).
"""

from __future__ import annotations

import bisect
import logging
import math
from dataclasses import dataclass

import numpy as np
from scipy.special import chdtri

log = logging.getLogger(__name__)

_MEDIAN_CHI2_8 = float(chdtri(8, 0.5))  # 7.344


@dataclass(frozen=True)
class ConsistencyOptions:
    """Attributes
    ----------
    window_s : float
        Per-tag NIS kept this long, s.
    min_tags : int
        Fewer tag NIS in the window: keep the scale as it is.
    max_scale : float
        Largest pixel-noise scale (8: 4 px corners from a 0.5 px base).
    """

    window_s: float = 10.0
    min_tags: int = 12
    max_scale: float = 8.0

    def __post_init__(self) -> None:
        if not (self.window_s > 0 and self.min_tags >= 1 and self.max_scale >= 1):
            raise ValueError("ConsistencyOptions: window_s > 0, min_tags >= 1, max_scale >= 1")


class ConsistencyMonitor:
    """Sliding window of per-tag NIS (see the module docstring)."""

    def __init__(self, options: ConsistencyOptions | None = None):
        self.options = options or ConsistencyOptions()
        self._t: list[int] = []
        self._nis: list[float] = []  # rescaled to scale 1, in time order
        self._sorted: list[float] = []  # the same values, sorted: the median without a sort a frame
        self.scale = 1.0

    def add(self, t_ns: int, tag_nis: np.ndarray) -> None:
        """Add the per-tag NIS of one frame (computed with the current ``scale``) at ``t_ns``."""
        vals = np.asarray(tag_nis, float)
        vals = vals[np.isfinite(vals)]
        if vals.size == 0:
            return
        k = bisect.bisect_right(self._t, t_ns)
        s2 = self.scale**2
        for v in vals.tolist():
            self._t.insert(k, t_ns)
            self._nis.insert(k, v * s2)
            bisect.insort(self._sorted, v * s2)
            k += 1
        horizon = self._t[-1] - int(self.options.window_s * 1e9)
        cut = bisect.bisect_left(self._t, horizon)
        if cut:
            for v in self._nis[:cut]:
                del self._sorted[bisect.bisect_left(self._sorted, v)]
            del self._t[:cut]
            del self._nis[:cut]
        if len(self._nis) >= self.options.min_tags:
            ratio = self._median() / _MEDIAN_CHI2_8
            new = min(max(math.sqrt(ratio), 1.0), self.options.max_scale)
            if abs(new - self.scale) > 0.25 * self.scale:
                log.info("pixel noise scale %.2f -> %.2f (median tag NIS over %.0f s: %.1f)",
                         self.scale, new, self.options.window_s, ratio * _MEDIAN_CHI2_8)
            self.scale = new

    def reset(self) -> None:
        self._t.clear()
        self._nis.clear()
        self._sorted.clear()
        self.scale = 1.0

    def status(self) -> dict:
        """JSON: the scale, the window's tag count and its median NIS ratio (1 = consistent)."""
        n = len(self._nis)
        ratio = self._median() / _MEDIAN_CHI2_8 / self.scale**2 if n else None
        return {"pixel_noise_scale": round(self.scale, 3), "tags_in_window": n,
                "nis_ratio": None if ratio is None else round(ratio, 3),
                "window_s": self.options.window_s}

    def _median(self) -> float:
        """The window's median, as ``numpy.median`` gives it (the mean of the two middle values
        of an even count), from the sorted copy."""
        v, n = self._sorted, len(self._sorted)
        h = n // 2
        return v[h] if n % 2 else (v[h - 1] + v[h]) / 2.0
