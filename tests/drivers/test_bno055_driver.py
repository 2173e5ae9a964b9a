"""The BNO055 driver against the emulator over a real pty: samples, every status code, every fault."""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from drivers.bno055 import registers as reg
from drivers.bno055.driver import BNO055
from drivers.bno055.errors import Bno055Error, CalibrationRejected, ChipReset
from drivers.errors import BusOverRun, DeviceNotFound, ReplyTimeout, TransportError
from tests.drivers import bno055_fixtures as fx

pytestmark = pytest.mark.timeout(60)

OFFSETS = bytes((0xF6, 0xFF, 0x0A, 0x00, 0xE2, 0xFF, 0x7B, 0x01, 0x3C, 0xFE, 0x10, 0x00,
                 0xFF, 0xFF, 0x01, 0x00, 0x00, 0x00, 0xE8, 0x03, 0x1F, 0x03))


@contextlib.contextmanager
def chip(**emu_kw):
    """An emulator and an opened driver on it."""
    emu_kw.setdefault("motion", fx.rotating_motion(rate_rps=0.0))
    with fx.emulator(**emu_kw) as emu:
        bno = BNO055(emu.port, boot_timeout_s=1.5)
        bno.open()
        try:
            yield emu, bno
        finally:
            bno.close()


def test_sample_has_every_field_in_si_units():
    truth = fx.rotating_motion(rate_rps=0.0)(0)
    with chip() as (_, bno):
        t0 = time.monotonic_ns()
        s = bno.read_sample()
        assert t0 < s.t_ns <= time.monotonic_ns()
    assert np.allclose(s.accel, truth.accel, atol=0.5 / 100)
    assert np.allclose(s.gyro, truth.gyro, atol=np.radians(0.5 / 16))
    assert np.allclose(s.mag, truth.mag, atol=0.5 / 16)
    assert np.allclose(s.lin_accel, truth.lin_accel, atol=0.5 / 100)
    assert np.allclose(s.gravity, truth.gravity, atol=0.5 / 100)
    assert np.allclose(s.quat_wxyz, truth.quat_wxyz, atol=2.0 / 2**14)
    assert s.temp_c == 21.0
    assert s.calib == fx.LEVELS
    rec = s.to_record()
    assert set(rec) == {"t_ns", "accel", "gyro", "mag", "quat_wxyz", "gravity", "lin_accel", "temp_c",
                        "calib"}


def test_one_transaction_per_sample():
    with chip() as (emu, bno):
        before = emu.stats["frames"]
        for _ in range(10):
            bno.read_sample()
        assert emu.stats["frames"] - before == 10


@pytest.mark.parametrize("code", [reg.STATUS_READ_FAIL, reg.STATUS_WRONG_START_BYTE,
                                  reg.STATUS_BUS_OVER_RUN_ERROR, reg.STATUS_RECEIVE_CHARACTER_TIMEOUT])
def test_transient_status_is_retried(code):
    with chip() as (emu, bno):
        retries = bno.stats["retries"]
        emu.force_status(code, count=2)
        s = bno.read_sample()
        assert s.calib == fx.LEVELS
        assert bno.stats["retries"] - retries == 2


def test_transient_status_on_a_write_is_retried():
    with chip() as (emu, bno):
        emu.force_status(reg.STATUS_WRITE_FAIL)
        emu.force_status(reg.STATUS_BUS_OVER_RUN_ERROR)
        bno.set_offsets(OFFSETS)
        assert bno.get_offsets() == OFFSETS


@pytest.mark.parametrize("code,op", [(reg.STATUS_REGMAP_INVALID_ADDRESS, "read"),
                                     (reg.STATUS_REGMAP_WRITE_DISABLED, "write"),
                                     (reg.STATUS_MAX_LENGTH_ERROR, "read"),
                                     (reg.STATUS_MIN_LENGTH_ERROR, "write")])
def test_permanent_status_raises_at_once_naming_register_and_status(code, op):
    with chip() as (emu, bno):
        frames = emu.stats["frames"]
        emu.force_status(code)
        with pytest.raises(Bno055Error) as ei:
            if op == "read":
                bno.read_sample()
            else:
                bno.write_registers(reg.PAGE_ID, b"\x00")
        where = reg.BURST_START if op == "read" else reg.PAGE_ID
        assert ei.value.status == code and ei.value.register == where
        assert reg.status_name(code) in str(ei.value) and f"0x{where:02X}" in str(ei.value)
        assert emu.stats["frames"] - frames == 1            # no retry
        bno.read_sample()                                    # and the link is fine


@pytest.mark.parametrize("code,op", [(reg.STATUS_WRITE_SUCCESS, "read"), (reg.STATUS_WRITE_FAIL, "read"),
                                     (reg.STATUS_REGMAP_WRITE_DISABLED, "read"), (0x00, "read"),
                                     (0x42, "read"), (reg.STATUS_READ_FAIL, "write"), (0x42, "write")])
def test_a_status_that_cannot_answer_the_request_is_not_believed(code, op):
    # e.g. line noise "EE 05" before a read's reply: re-synchronise and retry, do not raise
    with chip() as (emu, bno):
        framing = bno.stats["framing"]
        emu.force_status(code)
        if op == "read":
            bno.read_sample()
        else:
            bno.write_registers(reg.PAGE_ID, b"\x00")
        assert bno.stats["framing"] - framing == 1


def test_persistent_overrun_raises_bus_overrun():
    with chip() as (emu, bno):
        emu.force_status(reg.STATUS_BUS_OVER_RUN_ERROR, count=bno.retries + 1)
        with pytest.raises(BusOverRun) as ei:
            bno.read_sample()
        assert isinstance(ei.value, TransportError) and ei.value.register == reg.BURST_START
        emu.force_status(reg.STATUS_READ_FAIL, count=bno.retries + 1)
        with pytest.raises(Bno055Error) as ei:
            bno.read_sample()
        assert ei.value.status == reg.STATUS_READ_FAIL
        bno.read_sample()


def test_real_chip_refusals():
    with chip() as (_, bno):
        with pytest.raises(Bno055Error) as ei:
            bno.read_registers(0x7F, 2)                      # runs past the register map
        assert ei.value.status == reg.STATUS_REGMAP_INVALID_ADDRESS
        with pytest.raises(Bno055Error) as ei:
            bno.write_registers(reg.ACC_OFFSET_X_LSB, OFFSETS)   # NDOF: write disabled
        assert ei.value.status == reg.STATUS_REGMAP_WRITE_DISABLED
        with pytest.raises(Bno055Error) as ei:
            bno.write_registers(reg.CHIP_ID, b"\x00")       # read-only; 0x03 is retried, then raised
        assert ei.value.status == reg.STATUS_WRITE_FAIL
        with pytest.raises(ValueError):
            bno.read_registers(0x00, 129)                    # refused before it is sent


def test_garbage_and_dropped_bytes_never_give_wrong_data():
    truth = fx.rotating_motion(rate_rps=0.0)(0)
    with chip(seed=3) as (emu, bno):
        emu.faults.garbage_rate = 0.1
        emu.faults.drop_rate = 0.1
        for _ in range(40):
            s = bno.read_sample()
            assert np.allclose(s.accel, truth.accel, atol=0.006)
            assert np.allclose(s.quat_wxyz, truth.quat_wxyz, atol=2.0 / 2**14)
        assert emu.stats["garbage_sent"] > 0 and emu.stats["bytes_dropped"] > 0
        assert bno.stats["framing"] + bno.stats["timeouts"] > 0


def test_stall_times_out_in_bounded_time_then_recovers():
    with chip() as (emu, bno):
        emu.stall(1.5)
        t0 = time.monotonic()
        with pytest.raises(ReplyTimeout):
            bno.read_sample()
        assert time.monotonic() - t0 < 1.2
        time.sleep(max(0.0, 1.5 - (time.monotonic() - t0)))
        bno.read_sample()


def test_reset_mid_session_is_detected_and_open_restores_offsets():
    # a running StepClock: the driver's own waits pass in real time, the chip's boot is skipped
    with chip(boot_s=0.1, clock=fx.StepClock(running=True)) as (emu, bno):
        bno.set_offsets(OFFSETS)
        emu.reset_chip()
        emu.clock.advance(0.15)
        with pytest.raises(ChipReset):
            bno.read_sample()
        assert bno.open(reset=False, offsets=OFFSETS, axis_remap=(0x24, 0)) is True
        assert bno.get_offsets() == OFFSETS
        bno.read_sample()


def test_reopen_without_reset_keeps_a_running_chip():
    with chip() as (emu, bno):
        bno.close()
        assert bno.open(reset=False, axis_remap=(0x24, 0)) is False
        bno.read_sample()


def test_disconnect_raises_transport_error_and_reopen_works():
    with chip() as (emu, bno):
        emu.disconnect()
        with pytest.raises(TransportError):
            bno.read_sample()
        assert bno.link_failed
        with pytest.raises(TransportError):
            bno.read_sample()                                # stays failed until reopened
        with pytest.raises(DeviceNotFound):
            bno.open()                                       # unplugged: no port
        emu.reconnect()
        bno.open(reset=False, offsets=OFFSETS)
        assert bno.get_offsets() == OFFSETS
        bno.read_sample()


def test_device_not_found():
    with pytest.raises(DeviceNotFound):
        BNO055("/nonexistent/ttyBNO").open()
    with pytest.raises(DeviceNotFound):                      # loop://: only our own echo comes back
        BNO055("loop://", boot_timeout_s=0.3).open()
    with fx.emulator() as emu:
        time.sleep(emu.boot_s + 0.02)
        emu.p0[reg.CHIP_ID] = 0x55
        with pytest.raises(DeviceNotFound, match="0x55"):
            BNO055(emu.port).open(reset=False)


def test_offsets_round_trip_and_mode_is_restored():
    with chip() as (_, bno):
        bno.set_offsets(OFFSETS)
        assert bno.get_offsets() == OFFSETS
        assert bno.system_status()["mode"] == reg.MODE_NDOF
        with pytest.raises(ValueError):
            bno.set_offsets(OFFSETS[:21])


def test_open_restores_offsets_in_an_order_that_keeps_them():
    # a clock-source change drops offset writes while it settles; open() writes the offsets first
    with fx.emulator(clk_switch_s=0.1, autocal_s=0.05) as emu:
        bno = BNO055(emu.port)
        bno.open(offsets=OFFSETS, axis_remap=(0x24, 0))
        time.sleep(0.1)                                      # past the chip's own calibration time
        assert bno.get_offsets() == OFFSETS
        # the other order loses them
        bno.set_mode(reg.MODE_CONFIG)
        bno.write_registers(reg.SYS_TRIGGER, b"\x00")        # clock source change ...
        bno.write_registers(reg.ACC_OFFSET_X_LSB, fx.profile(6))     # ... then offsets
        assert bno.get_offsets() == OFFSETS
        bno.close()


def test_axis_remap():
    truth = fx.rotating_motion(rate_rps=0.0)(0)
    with chip() as (_, bno):
        bno.set_axis_remap(0x21, 0x04)                       # x <- -y, y <- x
        s = bno.read_sample()
        assert np.allclose(s.accel, [-truth.accel[1], truth.accel[0], truth.accel[2]], atol=0.006)
        with pytest.raises(ValueError):
            bno.set_axis_remap(0x00, 0)                      # X, Y, Z all from x
        with pytest.raises(ValueError):
            bno.set_axis_remap(0x24, 8)


@pytest.mark.parametrize("st,passed", [(0x0F, True), (0x0B, False)])
def test_self_test_and_system_status(st, passed):
    with chip(st_result=st) as (_, bno):
        r = bno.self_test()
        assert r["st_result"] == st and r["passed"] is passed and r["gyr"] is passed
        assert r["sys_err"] == (0 if passed else 3)
        s = bno.system_status()
        assert s["mode"] == reg.MODE_NDOF and s["sys_status"] == reg.SYS_STATUS_FUSION
        assert s["sys_status_name"] == "sensor fusion algorithm running"
        bno.read_sample()


def test_calibration_levels():
    with chip() as (_, bno):
        assert bno.calibration_levels() == fx.LEVELS


def test_one_lock_for_all_uart_access():
    with chip() as (_, bno):
        bno.set_offsets(OFFSETS)
        errors: list[Exception] = []
        checks = [(bno.read_sample, lambda s: s.calib == fx.LEVELS),
                  (bno.calibration_levels, lambda lv: lv == fx.LEVELS),
                  (bno.get_offsets, lambda b: b == OFFSETS)]

        def hammer(fn, ok):
            try:
                for _ in range(30):
                    assert ok(fn())
            except Exception as e:  # noqa: BLE001 - collected for the assertion
                errors.append(e)

        threads = [threading.Thread(target=hammer, args=c) for c in checks]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert not errors


def test_chunked_writes_survive_a_receiver_that_overruns():
    with fx.emulator(rx_burst_limit=8, motion=fx.rotating_motion(0.0)) as emu:
        bno = BNO055(emu.port)
        bno.open(offsets=OFFSETS)
        assert bno.get_offsets() == OFFSETS
        bno.close()
        blunt = BNO055(emu.port, tx_chunk=0, retries=2)
        blunt.open(reset=False)
        with pytest.raises(BusOverRun):
            blunt.set_offsets(bytes(22))                     # 26 bytes back to back
        blunt.close()


def test_a_profile_the_chip_refuses():
    bad = bytearray(fx.profile(8))
    bad[20:22] = (0xFF, 0x7F)                              # MAG_RADIUS 32767 > 960
    with fx.emulator() as emu:
        bno = BNO055(emu.port)
        with pytest.raises(CalibrationRejected) as ei:
            bno.open(offsets=bytes(bad))
        assert ei.value.register == reg.ACC_OFFSET_X_LSB and not bno.is_open
        assert bno.open(offsets=bytes(bad), strict=False) is True
        assert "0x55" in bno.calibration_error
        assert bno.get_offsets()[:20] == bytes(bad[:20])
        bno.read_sample()
        with pytest.raises(CalibrationRejected):
            bno.set_offsets(bytes(bad))
        bno.close()


def test_driver_against_an_emulator_in_its_own_process():
    from drivers.bno055.emulator import EmulatorProcess

    emu = EmulatorProcess("drivers.bno055.bench:_tagged_factory", boot_s=0.05, faults={"overrun_rate": 0.0})
    try:
        bno = BNO055(emu.port)
        bno.open(offsets=OFFSETS)
        assert bno.get_offsets() == OFFSETS
        s = bno.read_sample()
        assert s.calib.sys == 3
        emu.force_status(reg.STATUS_BUS_OVER_RUN_ERROR, 2)
        bno.read_sample()
        assert bno.stats["overrun"] == 2
        emu.set_faults(garbage_rate=0.2)
        for _ in range(10):
            bno.read_sample()
        emu.set_faults(garbage_rate=0.0)
        assert emu.stats["garbage_sent"] > 0
        # the chip stands in for hardware: above the host's priority where that may be raised
        from drivers.bno055.emulator.proxy import CHIP_NICE
        probe = f"import os; os.setpriority(os.PRIO_PROCESS, 0, {CHIP_NICE})"
        may = subprocess.run([sys.executable, "-c", probe], capture_output=True).returncode == 0
        assert emu.stats["nice"] == (CHIP_NICE if may else os.getpriority(os.PRIO_PROCESS, 0))
        with pytest.raises(RuntimeError, match="no fault switch"):
            emu.set_faults(sideways=1.0)
        emu.reset_chip()
        time.sleep(0.1)
        with pytest.raises(ChipReset):
            bno.read_sample()
        bno.close()
    finally:
        emu.stop()
    assert emu._proc.poll() is not None                     # the child is gone
