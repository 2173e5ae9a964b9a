"""The live IMU source in its own process: samples, status, calibration calls and shutdown over the pipe."""

from __future__ import annotations

import json
import time
from dataclasses import replace

import pytest

from calibration_store.schema import ImuCalibration
from core.samples import ImuSource
from drivers.bno055.reader_process import READER_NICE, ImuReaderProcess
from drivers.errors import DriverError
from tests.drivers import bno055_fixtures as fx

pytestmark = pytest.mark.timeout(90)

CAL = ImuCalibration(bno055_offsets=fx.profile(3), axis_config=0x21, axis_sign=0x04,
                     levels={"sys": 3, "gyro": 3, "accel": 3, "mag": 3})


def test_samples_status_calibration_and_close():
    with fx.emulator_process() as emu:
        src = ImuReaderProcess(emu.port, calibration=CAL)
        try:
            assert isinstance(src, ImuSource)
            first = src.read(timeout=20.0)   # a slow, busy host takes seconds to open the chip
            assert first is not None, src.status()
            got = [src.read(timeout=1.0) for _ in range(20)]
            ts = [first.t_ns] + [s.t_ns for s in got if s is not None]
            assert len(ts) == 21 and all(b > a for a, b in zip(ts, ts[1:], strict=False))
            assert src.latest() is not None
            st = src.status()
            json.dumps(st)
            assert st["state"] == "running" and st["stamping"] == "chip"
            assert st["process"]["alive"] and "chip_clock" in st
            # the reader runs at READER_NICE, or says why not (no CAP_SYS_NICE)
            prio = st["reader_priority"]
            assert (prio["nice"] == READER_NICE and prio["priority_error"] is None) or \
                (prio["nice"] > READER_NICE and "priority" in prio["priority_error"])
            assert src.get_offsets() == CAL.bno055_offsets
            new = replace(CAL, bno055_offsets=fx.profile(5))
            src.set_calibration(new)
            with pytest.raises(ValueError):
                src.set_calibration(replace(CAL, bno055_offsets=b"\x00" * 3))
            assert src.snapshot_calibration().axis_config == CAL.axis_config
        finally:
            src.close()
        left = [src.read(timeout=0.5) for _ in range(1001)]       # what was queued, then nothing
        assert left[-1] is None
        assert not src.status()["process"]["alive"]
        with pytest.raises(DriverError):
            src.get_offsets()


def test_a_missing_port_is_an_error_state_in_status():
    src = ImuReaderProcess("/nonexistent/ttyNONE", boot_timeout_s=0.2)
    try:
        assert src.read(timeout=1.0) is None
        deadline = time.monotonic() + 20.0      # the child may still be starting on a busy host
        while (st := src.status())["state"] != "error" and time.monotonic() < deadline:
            time.sleep(0.1)
        assert st["state"] == "error" and st["open_failures"] >= 1 and st["process"]["alive"]
    finally:
        src.close()


def test_raise_priority_sets_and_reports_niceness():
    """In a child (the test's own process keeps its priority): raising niceness is always allowed;
    lowering it below the current is allowed only with CAP_SYS_NICE, and said when refused."""
    import subprocess
    import sys

    code = ("import json, os; from drivers.bno055.reader_process import raise_priority; "
            "print(json.dumps([raise_priority(15), raise_priority(5)]))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
    up, down = json.loads(out.stdout)
    assert up == {"nice": 15, "priority_error": None}
    assert (down == {"nice": 5, "priority_error": None}
            or (down["nice"] == 15 and "nice 5" in down["priority_error"]))
