"""The emulator's timing faults and truth, and the live source's chip-clock stamps measured with them."""

from __future__ import annotations

import struct
import time

import pytest

from core.samples import ImuSample
from drivers.bno055 import protocol
from drivers.bno055 import registers as reg
from drivers.bno055.emulator import Bno055Emulator, Faults, sample_key
from drivers.bno055.stamping import measure_stamping, stamping_errors
from tests.drivers import bno055_fixtures as fx

pytestmark = pytest.mark.timeout(90)


def test_clock_error_is_the_chip_rate_and_out_of_range_is_refused():
    assert Bno055Emulator(clock_error=0.02).fusion_hz == pytest.approx(102.0)
    assert Bno055Emulator(clock_error=-0.03).fusion_hz == pytest.approx(97.0)
    with pytest.raises(ValueError, match="clock_error"):
        Bno055Emulator(clock_error=0.5)


def test_jitter_delays_every_transaction():
    """Sleeps are never shorter than asked: 20 reads with a 10 ms mean extra delay take longer
    than their wire time by at least what the (seeded) draws add up to, far above nothing."""
    with fx.emulator(faults=Faults(jitter_s=0.01), seed=3) as emu, fx.raw_port(emu) as port:
        frame = protocol.encode_read(reg.CHIP_ID, 1)
        t0 = time.monotonic()
        for _ in range(20):
            assert fx.xfer(port, frame, 3)[:2] == bytes((reg.RESP_READ_OK, 1))
        per_read = (time.monotonic() - t0) / 20
    assert per_read > 7 * reg.byte_time_s() + 0.004


def test_sample_times_name_the_fusion_step_of_a_decoded_sample():
    emu = Bno055Emulator(motion=fx.rotating_motion(), clock_error=0.01)
    emu.mode = reg.MODE_NDOF
    emu._fusion_t0 = 10.0                      # fusion started at t = 10 s (monotonic)
    emu.p0[reg.UNIT_SEL] = 0x00                # m/s^2, dps, as the driver sets it
    emu._fill_outputs(10.5)                    # step 50 of a 101 Hz chip
    raw = bytes(emu.p0[reg.ACC_DATA_X_LSB:reg.ACC_DATA_X_LSB + 45])
    v = struct.unpack("<22h", raw[:44])
    s = ImuSample(t_ns=0, accel=[x / reg.ACC_LSB_PER_MS2 for x in v[0:3]],
                  mag=[x / reg.MAG_LSB_PER_UT for x in v[3:6]],
                  gyro=[x / reg.GYR_LSB_PER_DPS * reg.DEG for x in v[6:9]],
                  lin_accel=[x / reg.LIA_LSB_PER_MS2 for x in v[16:19]])
    (times,) = emu.sample_times([sample_key(s)])
    assert times == [int((10.0 + 50 / 101.0) * 1e9)]
    assert emu.sample_times([(0,) * 12]) == [[]]


def test_stamping_errors_match_by_key_and_count_repeats_and_misses():
    class Truth:
        def sample_times(self, keys):
            return [[int(k[0]) * 10_000_000] for k in keys]

    keys = [(k,) + (0,) * 11 for k in (1, 2, 2, 5, 6)]
    stamps = [10_000_000, 21_000_000, 21_000_001, 50_000_000, 60_500_000]
    out = stamping_errors(stamps, keys, Truth())
    assert out["n"] == 5 and out["unmatched"] == 0
    assert out["repeated"] == 1 and out["missed"] == 2
    assert out["abs_error_ms"]["max"] == pytest.approx(1.0, abs=1e-6)
    assert out["longest_gap_ms"] == pytest.approx(29.0, abs=1e-3)


def test_live_source_stamps_new_samples_on_the_chip_grid_through_jitter_and_a_stall():
    """End to end over a pty against an emulator in its own process, 2 % fast, with 0.5 ms mean
    UART jitter and a 120 ms stall: every delivered sample is a distinct fusion step of the
    chip, in order, and the stall is a gap, not a burst. (How close the stamps are depends on
    how often a busy host gets to poll: the chip-clock unit tests hold the figures on a known
    time line, and ``python -m drivers.bno055.stamping`` measures them here.)"""
    out = measure_stamping(4.0, stamping="chip", jitter_s=0.0005, clock_error=0.02, stall_s=(0.12,))
    assert out["n"] > 20 and out["unmatched"] == 0   # wiring, not rate: the CPU may be busy
    assert out["repeated"] == 0                       # a fusion step read twice is delivered once
    assert out["true_rate_hz"] == pytest.approx(102.0, abs=0.5)
    assert out["longest_gap_ms"] >= 100.0             # the stall, at its place
    assert out["chip_clock"]["samples"] >= out["n"]
