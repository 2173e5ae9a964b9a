"""The doctor's BNO055 check against the emulated sensor on a pseudo-terminal."""

from __future__ import annotations

import pytest

from app.doctor.bno055 import check_bno055
from app.doctor.context import DoctorContext
from app.doctor.result import Status
from drivers.bno055 import emulator
from tests.app.doctor.trees import BOOT_FIXTURES, problems, run_json


@pytest.fixture
def sensor():
    emu = emulator.Bno055Emulator()
    emu.start()
    yield emu
    emu.stop()


def test_answers_chip_id_and_self_test(sensor, tmp_path):
    r = check_bno055(DoctorContext(root=tmp_path, bno055_port=sensor.port))
    assert r.status is Status.OK, r.message
    assert r.details["st_result"] == 0x0F and r.details["passed"] is True


def test_failed_self_test_is_reported(tmp_path):
    emu = emulator.Bno055Emulator(st_result=0x0D)  # magnetometer bit (0x02) cleared
    emu.start()
    try:
        r = check_bno055(DoctorContext(root=tmp_path, bno055_port=emu.port))
    finally:
        emu.stop()
    assert r.status is Status.FAIL
    assert r.details["mag"] is False and "power-cycle" in r.fix.text


def test_silent_sensor_is_a_wiring_problem(sensor, tmp_path):
    sensor.stall(30.0)  # a loose wire: nothing answers
    r = check_bno055(DoctorContext(root=tmp_path, bno055_port=sensor.port))
    assert r.status is Status.FAIL
    assert "GPIO15" in r.fix.text and "GPIO18" in r.fix.text


def test_missing_port_is_skipped(tmp_path):
    r = check_bno055(DoctorContext(root=tmp_path, bno055_port=str(tmp_path / "ttyNOPE")))
    assert r.status is Status.SKIP


def test_through_the_command(sensor, capsys):
    _, doc = run_json(BOOT_FIXTURES / "bookworm-good", "pi", capsys, "--bno055-port", sensor.port,
                      "--only", "imu")
    (r,) = doc["results"]
    assert r["id"] == "imu.bno055" and r["status"] == "ok"
    assert not problems(doc)
