"""The live IMU source against the emulator over a pty: rate, status, and recovery from every fault."""

from __future__ import annotations

import contextlib
import json
import time

import pytest

from calibration_store.schema import Calibration, ImuCalibration
from calibration_store.store import CalibrationStore
from core.samples import ImuSource
from drivers.bno055 import registers as reg
from drivers.bno055.live import LiveImuSource
from tests.drivers import bno055_fixtures as fx

pytestmark = pytest.mark.timeout(60)

CAL = ImuCalibration(bno055_offsets=fx.profile(3), axis_config=0x21, axis_sign=0x04,
                     levels={"sys": 3, "gyro": 3, "accel": 3, "mag": 3})


@contextlib.contextmanager
def live(boot_s: float = reg.POWER_ON_S, calibration=CAL, **emu_kw):
    """A live source on an emulator in its own process (the chip does not share our interpreter)."""
    with fx.emulator_process(boot_s=boot_s, **emu_kw) as emu:
        src = LiveImuSource(emu.port, calibration=calibration)
        try:
            first = src.read(timeout=boot_s + 1.5)
            assert first is not None, src.status()
            yield emu, src
        finally:
            src.close()
        assert src.status()["state"] == "closed"


def recovery_s(src: LiveImuSource, t_end: float, limit: float = 3.0) -> float:
    """Seconds from ``t_end`` (monotonic) to the first sample whose bytes arrived after it."""
    deadline = time.monotonic() + limit
    while time.monotonic() < deadline:
        s = src.read(timeout=0.05)
        if s is not None and s.t_ns >= t_end * 1e9:
            return s.t_ns / 1e9 - t_end
    raise AssertionError(f"no sample within {limit} s of the fault ending: {src.status()}")


def drain(src: LiveImuSource) -> None:
    while src.read(timeout=0) is not None:
        pass


def test_steady_rate_status_and_protocol():
    with live(boot_s=0.05) as (_, src):
        assert isinstance(src, ImuSource)
        drain(src)
        t0 = time.monotonic()
        got = []
        while time.monotonic() - t0 < 1.0:
            s = src.read(timeout=0.1)
            if s is not None:
                got.append(s)
        assert 60 <= len(got) <= 105          # 100 Hz; loose, as the emulator shares a busy CPU
        ts = [s.t_ns for s in got]
        assert all(b > a for a, b in zip(ts, ts[1:], strict=False))
        st = src.status()
        assert st["state"] == "running" and 60 <= st["rate_hz"] <= 105
        for k in ("samples", "dropped", "read_failures", "chip_resets", "reconnects", "uart",
                  "last_error", "calib", "port"):
            assert k in st
        json.dumps(st)
        assert src.get_offsets() == CAL.bno055_offsets


FAULTS = {
    "stall": (lambda emu: emu.stall(0.4), None, 0.4),
    "chip_reset": (lambda emu: emu.reset_chip(), None, 0.0),
    "unplug_replug": (lambda emu: emu.disconnect(), lambda emu: emu.reconnect(), 0.3),
    "overrun_storm": (lambda emu: emu.set_faults(overrun_rate=1.0),
                      lambda emu: emu.set_faults(overrun_rate=0.0), 0.3),
    "garbage": (lambda emu: emu.set_faults(garbage_rate=1.0),
                lambda emu: emu.set_faults(garbage_rate=0.0), 0.3),
    "dropped_bytes": (lambda emu: emu.set_faults(drop_rate=1.0),
                      lambda emu: emu.set_faults(drop_rate=0.0), 0.3),
    "refusals": (lambda emu: emu.force_status(reg.STATUS_REGMAP_INVALID_ADDRESS, count=5), None, 0.0),
}


@pytest.mark.parametrize("name", sorted(FAULTS))
def test_recovers_within_one_second_of_each_fault(name):
    start, end, window = FAULTS[name]
    with live() as (emu, src):
        sent = emu.stats["errors_sent"]
        start(emu)
        time.sleep(window)
        if end is not None:
            end(emu)
        if name == "refusals":       # queued refusals go out with the next reads: wait for them
            deadline = time.monotonic() + 10.0
            while emu.stats["errors_sent"] - sent < 5:
                assert time.monotonic() < deadline, emu.stats
                time.sleep(0.01)
        t_end = time.monotonic()
        if name == "chip_reset":     # skip samples still in flight when the reset happened
            rec = recovery_s(src, t_end + 0.05) + 0.05
            assert src.status()["chip_resets"] + src.status()["transport_errors"] >= 1
        else:
            rec = recovery_s(src, t_end)
        assert rec < 1.0, (name, rec, src.status())
        st = src.status()
        assert st["state"] == "running"
        assert src._thread.is_alive()
        deadline = time.monotonic() + 5.0     # the fault was seen (the status may lag a read behind)
        while st["last_error"] is None and st["uart"]["retries"] == 0:
            assert time.monotonic() < deadline, st
            time.sleep(0.05)
            st = src.status()
        # the calibration is in the chip again (a reset or power cycle had wiped it)
        assert src.get_offsets() == CAL.bno055_offsets
        assert src._driver.read_registers(reg.AXIS_MAP_CONFIG, 2) == bytes((0x21, 0x04))


@pytest.mark.parametrize("code", range(0x02, 0x0B))
def test_every_status_code_in_a_row_leaves_the_source_running(code):
    with live(boot_s=0.05) as (emu, src):
        sent = emu.stats["errors_sent"]
        emu.force_status(code, count=8)          # more than one read's retries
        t_end = time.monotonic()
        while emu.stats["errors_sent"] - sent < 8:
            time.sleep(0.01)
            assert time.monotonic() - t_end < 5.0
        t_end = time.monotonic()
        assert recovery_s(src, t_end) < 1.0
        assert src.status()["state"] == "running" and src._thread.is_alive()
        assert src.get_offsets() == CAL.bno055_offsets


def test_status_and_read_never_block_during_a_stall():
    # the bounds are far below the 1 s stall, and loose enough for a VM's scheduling jitter
    with live(boot_s=0.05) as (emu, src):
        emu.stall(1.0)
        time.sleep(0.15)
        drain(src)
        for _ in range(10):
            t0 = time.perf_counter()
            src.status()
            assert time.perf_counter() - t0 < 0.1
            t0 = time.perf_counter()
            assert src.read(timeout=0.01) is None
            assert time.perf_counter() - t0 < 0.2


def test_missing_port_is_an_error_state_not_an_exception():
    src = LiveImuSource("/nonexistent/ttyBNO055", calibration=CAL)
    try:
        t0 = time.monotonic()
        assert src.read(timeout=0.3) is None
        assert time.monotonic() - t0 < 0.5
        st = src.status()
        assert st["state"] == "error" and "DeviceNotFound" in st["last_error"]
        assert st["open_failures"] >= 1
    finally:
        t0 = time.monotonic()
        src.close()
        assert time.monotonic() - t0 < 1.0


def test_bad_calibration_is_refused_up_front():
    with pytest.raises(ValueError, match="axis map"):
        LiveImuSource("/nonexistent", calibration=ImuCalibration(axis_config=0x00))
    with pytest.raises(ValueError, match="22 bytes"):
        LiveImuSource("/nonexistent", calibration=ImuCalibration(bno055_offsets=b"\x00" * 5))


def test_reset_pin_without_gpio_falls_back_to_sys_trigger():
    try:
        import gpiozero  # noqa: F401
        pytest.skip("gpiozero is installed here")
    except ImportError:
        pass
    with fx.emulator(boot_s=0.05) as emu:
        src = LiveImuSource(emu.port, reset_pin=18, calibration=CAL)
        try:
            assert src.read(timeout=2.0) is not None
        finally:
            src.close()


def test_close_is_quick_while_waiting_for_a_silent_chip():
    with fx.emulator(boot_s=0.05) as emu:
        emu.stall(5.0)
        src = LiveImuSource(emu.port, calibration=CAL, boot_timeout_s=3.0)
        time.sleep(0.3)
        assert src.status()["state"] == "connecting"
        t0 = time.monotonic()
        src.close()
        assert time.monotonic() - t0 < 0.5


def test_a_refused_calibration_does_not_stop_the_source():
    bad = bytearray(fx.profile(9))
    bad[18:20] = (0x00, 0x40)                              # ACC_RADIUS 16384 > 1000
    cal = ImuCalibration(bno055_offsets=bytes(bad))
    with live(boot_s=0.05, calibration=cal) as (_, src):
        st = src.status()
        assert st["state"] == "running" and "0x55" in st["calibration_error"]
        assert src.read(timeout=0.5) is not None
        src.set_calibration(CAL)                           # a good one is then taken
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline and src.status()["calibration_error"] is not None:
            time.sleep(0.05)
        assert src.status()["calibration_error"] is None
        assert src.get_offsets() == CAL.bno055_offsets


def test_set_calibration_while_running():
    with live(boot_s=0.05) as (_, src):
        new = ImuCalibration(bno055_offsets=fx.profile(4), axis_config=0x24, axis_sign=0)
        src.set_calibration(new)
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline and src.get_offsets() != new.bno055_offsets:
            time.sleep(0.05)
        assert src.get_offsets() == new.bno055_offsets
        assert src.read(timeout=0.5) is not None


def test_calibration_store_round_trip_through_the_chip(tmp_path):
    # Adafruit's webgl_demo file: a bare list of 22 ints
    legacy = [232, 255, 11, 0, 220, 255, 117, 1, 71, 254, 12, 0, 254, 255, 0, 0, 1, 0, 232, 3, 69, 3]
    path = tmp_path / "calibration.json"
    path.write_text(json.dumps(legacy))
    loaded = CalibrationStore(path).load()
    assert loaded.ok and loaded.legacy
    with live(boot_s=0.05, calibration=loaded.calibration.imu) as (_, src):
        assert list(src.get_offsets()) == legacy
        snap = src.snapshot_calibration()
    assert list(snap.bno055_offsets) == legacy
    cal = Calibration(imu=snap)
    CalibrationStore(path).save(cal)
    again = CalibrationStore(path).load()
    assert again.ok and not again.legacy
    d = json.loads(path.read_text())
    assert d["imu"]["bno055_offsets"] == legacy
    assert d["imu"]["axis_map"] == {"config": 0x24, "sign": 0}
    assert set(d["imu"]["levels"]) == {"sys", "gyro", "accel", "mag"}
