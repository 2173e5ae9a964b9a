"""ChipClock against a simulated chip grid whose every sample time is known: jitter, drift, stalls."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.bno055 import registers as reg
from drivers.bno055.chip_clock import ChipClock

BYTE_S = reg.byte_time_s()
REQ_S, REPLY_S = 4 * BYTE_S, (2 + reg.BURST_LEN) * BYTE_S


def run_host(*, clock_error=0.02, jitter_s=0.0005, host_s=0.0005, stalls=((3.0, 0.12),),
             pause_p=0.0, duration_s=8.0, phase_jump=None, seed=0):
    """A host polling a chip back to back, as LiveImuSource does, on a simulated time line.

    The chip's sample k is produced at ``phi + k * T``; a read latches the newest sample after
    a random processing delay, and its reply arrives after the wire time plus random delays
    (``pause_p``: the reader is also descheduled for 10-50 ms). During a stall the chip
    answers nothing (the host times out after 0.1 s). ``phase_jump`` = (t, dt): the chip
    reboots at t with its grid shifted by dt. Returns per-sample (true time, stamp, true slot,
    stamped slot) after 1 s, and the clock.
    """
    rng = np.random.default_rng(seed)
    T = 0.01 / (1 + clock_error)
    phi = 0.0037
    clk = ChipClock(reg.FUSION_RATE_HZ, request_s=REQ_S, reply_s=REPLY_S)
    t, prev, rows = 0.0, None, []
    while t < duration_s:
        s = t
        if phase_jump is not None and s >= phase_jump[0]:
            phi, phase_jump = phi + phase_jump[1], None
            clk.reset()               # LiveImuSource resets it when it reopens a rebooted chip
            prev = None
        if any(a <= s + REQ_S < a + d for a, d in stalls):
            t = s + 0.1 + 0.01
            continue
        latch = s + REQ_S + rng.exponential(jitter_s / 2)
        k = int(np.floor((latch - phi) / T))
        a = latch + rng.exponential(jitter_s / 2) + REPLY_S + rng.exponential(host_s)
        if rng.random() < pause_p:
            a += rng.uniform(0.01, 0.05)
        st = clk.poll(int(s * 1e9), int(a * 1e9), k != prev)
        prev = k
        if st is not None and s > 1.0:
            rows.append((phi + k * T, st.t_ns * 1e-9, k, st.slot))
        t = a + rng.exponential(host_s)
    return np.array(rows), clk, T


@pytest.mark.parametrize("clock_error", [0.02, -0.03, 0.0])
def test_stamps_within_a_millisecond_with_jitter_drift_and_a_stall(clock_error):
    rows, clk, T = run_host(clock_error=clock_error)
    err_ms = np.abs(rows[:, 1] - rows[:, 0]) * 1e3
    assert np.percentile(err_ms, 50) < 1.0
    assert np.percentile(err_ms, 95) < 2.0
    assert np.mean(err_ms > 5.0) < 0.01            # a rare sample one slot off, never more
    assert err_ms.max() < 1.5 * T * 1e3
    assert clk.rate_hz == pytest.approx(1.0 / T, rel=2e-4)


def test_a_stall_is_a_gap_of_its_true_length_at_its_place():
    rows, clk, T = run_host(stalls=((3.0, 0.12), (5.0, 0.3)))
    true_t, stamp = rows[:, 0], rows[:, 1]
    d_true, d_stamp = np.diff(true_t), np.diff(stamp)
    for g in np.flatnonzero(d_true > 0.1):            # the two stalls (plus the driver's timeout)
        assert d_stamp[g] == pytest.approx(d_true[g], abs=0.002)
        assert stamp[g] == pytest.approx(true_t[g], abs=0.002)
    assert np.sum(d_true > 0.1) == 2
    assert np.all(d_stamp > 0)
    # the slots the stall swallowed are counted as missed samples
    assert clk.counters["missed"] >= int(0.12 / T) + int(0.3 / T)


def test_latency_spikes_and_a_descheduled_reader_do_not_drag_the_grid():
    rows, clk, T = run_host(pause_p=0.05, jitter_s=0.001, host_s=0.0005)
    err_ms = np.abs(rows[:, 1] - rows[:, 0]) * 1e3
    assert np.percentile(err_ms, 95) < 2.0
    assert clk.rate_hz == pytest.approx(1.0 / T, rel=5e-4)


def test_sparse_reads_stay_within_a_period_and_never_go_back():
    # reads farther apart than the chip's period: slots can no longer be counted exactly
    rows, clk, T = run_host(jitter_s=0.003, host_s=0.003, pause_p=0.05, clock_error=0.0)
    err = np.abs(rows[:, 1] - rows[:, 0])
    assert np.all(np.diff(rows[:, 1]) > 0)
    assert np.percentile(err, 50) < T / 2
    assert np.percentile(err, 95) < 1.3 * T
    assert err.max() < 2.5 * T


def test_a_rebooted_chip_gets_a_new_grid():
    rows, clk, T = run_host(phase_jump=(4.0, -0.0046), stalls=())
    after = rows[rows[:, 0] > 4.5]
    err_ms = np.abs(after[:, 1] - after[:, 0]) * 1e3
    assert np.percentile(err_ms, 95) < 2.0


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match="nominal_hz"):
        ChipClock(0.0, request_s=REQ_S, reply_s=REPLY_S)
    with pytest.raises(ValueError, match="tolerance"):
        ChipClock(100.0, request_s=REQ_S, reply_s=REPLY_S, tolerance=0.7)
