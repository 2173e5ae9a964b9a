"""The one events-per-second meter of every status: the figure over its window."""

from __future__ import annotations

import time

from drivers.sources import RateMeter


def test_rate_over_the_window():
    m = RateMeter(window_s=2.0)
    assert m.hz() == 0.0
    now = time.monotonic()
    m.tick(now - 3.0)  # outside the window by the time the next ones come
    for k in range(21):  # 20 intervals of 50 ms, the last one now
        m.tick(now - 1.0 + k * 0.05)
    assert m.hz() == 20.0
