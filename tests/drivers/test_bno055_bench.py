"""The UART benchmark's bookkeeping (its figures are for `seapose bench`, not asserted tightly here)."""

from __future__ import annotations

import pytest

from drivers.bno055 import registers as reg
from drivers.bno055.bench import measure_live_hz, measure_uart_hz, tagged_motion

pytestmark = pytest.mark.timeout(60)


def test_tagged_motion_carries_the_step_index_exactly():
    s = tagged_motion(1234 * 10_000_000 + 3)
    assert round(s.accel[0] * reg.ACC_LSB_PER_MS2) == 1234
    assert round(s.mag[0] * reg.MAG_LSB_PER_UT) == 1234


def test_burst_and_per_vector_figures():
    burst = measure_uart_hz(1.0)                           # emulator in its own process
    assert burst["isolated"] is True
    assert burst["pattern"] == "burst" and burst["read_failures"] == 0
    assert burst["torn_fraction"] == 0.0
    assert 20.0 < burst["imu_uart_hz"] <= 101.0           # the chip's 100 Hz is the ceiling (loose:
    # the emulator shares this machine's CPU; the figure itself is for `seapose bench`)
    assert burst["reads_hz"] >= burst["imu_uart_hz"]
    assert isinstance(burst["reads_over_10ms"], int)
    per = measure_uart_hz(1.0, pattern="per_vector", isolated=False)
    assert per["torn_fraction"] > 0.2                      # 8 transactions span fusion steps
    assert per["reads_over_10ms"] is None                  # a set of 8 always takes longer
    assert per["imu_uart_hz"] < burst["imu_uart_hz"]


def test_live_source_figure():
    live = measure_live_hz(1.0)
    assert live["state"] == "running"
    assert 20.0 < live["imu_live_hz"] <= live["samples_hz"] + 1e-9
    # The chip's 100 Hz is the ceiling, plus the few steps the reader had in flight when the window
    # opened (a loaded host delivered 101.3 in 1 s: one such step and a short window).
    assert live["imu_live_hz"] <= 100.0 + 5.0 / live["seconds"]


def test_injected_overruns_are_absorbed():
    r = measure_uart_hz(1.0, fault_rate_07=0.05, seed=2, isolated=False)
    assert r["overruns_injected"] > 0 and r["uart"]["overrun"] == r["overruns_injected"]
    assert r["read_failures"] == 0


def test_bad_arguments():
    with pytest.raises(ValueError):
        measure_uart_hz(0.1, pattern="sideways")
    with pytest.raises(ValueError):
        measure_uart_hz(0.1, fault_rate_07=1.5)
