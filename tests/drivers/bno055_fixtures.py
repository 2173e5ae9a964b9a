"""Helpers for the BNO055 tests: a running emulator, a raw port to it, known motions."""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Iterator

import numpy as np
import serial

from core.geometry import quat_from_rotvec, quat_to_rotmat
from core.samples import CalibLevels, ImuSample
from drivers.bno055 import registers as reg
from drivers.bno055.emulator import Bno055Emulator

FAST_BOOT_S = 0.05      # most tests do not need the chip's 650 ms boot


class StepClock:
    """Monotonic seconds for the emulator's ``clock`` that the test moves on with ``advance``,
    so the datasheet's waits (boot, mode switch, self test) pass without sleeping for them.

    Frozen (``running=False``): only ``advance`` moves it, so what happens at a given chip time
    is exact. Running: the host's monotonic clock plus everything advanced, for tests where a
    driver also waits in real time.
    """

    def __init__(self, *, running: bool = False, start_s: float = 1000.0):
        self._running = running
        self._lock = threading.Lock()
        self._offset = start_s - (time.monotonic() if running else 0.0)

    def __call__(self) -> float:
        with self._lock:
            return self._offset + (time.monotonic() if self._running else 0.0)

    def advance(self, seconds: float) -> None:
        if seconds < 0:
            raise ValueError(f"a monotonic clock cannot go back ({seconds} s)")
        with self._lock:
            self._offset += seconds


def skip(emu: Bno055Emulator, seconds: float) -> None:
    """Let ``seconds`` of chip time pass: advance an injected ``StepClock``, else sleep."""
    if isinstance(getattr(emu, "clock", None), StepClock):
        emu.clock.advance(seconds)
    else:
        time.sleep(seconds)


@contextlib.contextmanager
def emulator(**kw) -> Iterator[Bno055Emulator]:
    kw.setdefault("boot_s", FAST_BOOT_S)
    emu = Bno055Emulator(**kw).start()
    try:
        yield emu
    finally:
        emu.stop()


@contextlib.contextmanager
def emulator_process(**kw):
    """An emulator in its own process (as the chip is its own hardware), level and at rest."""
    from drivers.bno055.emulator import EmulatorProcess

    kw.setdefault("boot_s", FAST_BOOT_S)
    emu = EmulatorProcess(**kw)
    try:
        yield emu
    finally:
        emu.stop()


@contextlib.contextmanager
def raw_port(emu: Bno055Emulator, timeout: float = 0.2) -> Iterator[serial.SerialBase]:
    """A plain pyserial port on the emulator, once it has booted."""
    skip(emu, emu.boot_s + 0.02)
    port = serial.serial_for_url(emu.port, baudrate=reg.UART_BAUD, timeout=timeout)
    try:
        yield port
    finally:
        port.close()


def xfer(port: serial.SerialBase, frame: bytes, n_reply: int, settle_s: float = 0.0) -> bytes:
    """Send ``frame`` and read up to ``n_reply`` bytes."""
    port.reset_input_buffer()
    port.write(frame)
    if settle_s:
        time.sleep(settle_s)
    return port.read(n_reply)


LEVELS = CalibLevels(3, 2, 1, 0)


def rotating_motion(rate_rps: float = 0.5, temp_c: float = 21.0, levels: CalibLevels = LEVELS):
    """A chip turning about z at ``rate_rps`` with exact, noise-free vectors (the motion callable)."""

    def truth(t_ns: int) -> ImuSample:
        q = quat_from_rotvec(np.array([0.0, 0.3, rate_rps * t_ns * 1e-9]))
        R = quat_to_rotmat(q)
        grav = R.T @ np.array([0.0, 0.0, 9.81])
        lin = np.array([0.12, -0.34, 0.05])
        return ImuSample(t_ns=t_ns, accel=grav + lin, gyro=np.array([0.01, -0.02, rate_rps]),
                         mag=R.T @ np.array([20.0, 0.0, -40.0]), quat_wxyz=q, gravity=grav,
                         lin_accel=lin, temp_c=temp_c, calib=levels)

    return truth


def i16(b: bytes, i: int) -> int:
    return int.from_bytes(b[2 * i:2 * i + 2], "little", signed=True)


def profile(seed: int) -> bytes:
    """A plausible 22-byte calibration block, every value inside its datasheet range."""
    import struct

    rng = np.random.default_rng(seed)
    acc = rng.integers(-80, 80, 3)
    mag = rng.integers(-600, 600, 3)
    gyr = rng.integers(-5, 5, 3)
    return struct.pack("<11h", *acc, *mag, *gyr, 1000, int(rng.integers(500, 900)))
