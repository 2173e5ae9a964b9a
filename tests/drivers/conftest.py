"""Fixtures of the driver tests: a fake serial port (pyserial's ``loop://``), and a booted BNO055
emulator with a raw port on it (helpers that take arguments stay in ``bno055_fixtures``)."""

from __future__ import annotations

import logging
from collections.abc import Iterator

import pytest
import serial

from drivers.bno055.emulator import Bno055Emulator
from tests.drivers import bno055_fixtures as fx

log = logging.getLogger(__name__)


@pytest.fixture
def fake_serial() -> Iterator[serial.SerialBase]:
    """A ``loop://`` port (what is written is read back), 50 ms read timeout; closed after."""
    port = serial.serial_for_url("loop://", timeout=0.05)
    try:
        yield port
    finally:
        port.close()


@pytest.fixture
def emu() -> Iterator[Bno055Emulator]:
    """A BNO055 emulator on a pty, level and at rest, with the fast boot of ``fx.FAST_BOOT_S``."""
    with fx.emulator() as e:
        yield e


@pytest.fixture
def chip_port(emu) -> Iterator[serial.SerialBase]:
    """A plain pyserial port on ``emu`` once it has booted."""
    with fx.raw_port(emu) as p:
        yield p
