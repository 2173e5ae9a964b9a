"""UART throughput benchmark: full BNO055 samples per second through the driver against the emulator.

The emulator runs at the real byte timing (10 bits a byte at 115200 baud) and its fusion at
100 Hz. The motion tags each 10 ms fusion step with its index in five vectors (accel, mag, gyro,
linear acceleration, gravity x), so the host counts *distinct* samples from the data it
received, and sees a "torn" sample when one set of reads mixes two fusion steps.

Patterns: ``burst`` (ours, one 51-byte read per sample) and ``per_vector`` (one read per vector
and one each for temperature and CALIB_STAT, as the Adafruit libraries do: 8 transactions).

Run ``python -m drivers.bno055.bench`` for all three figures as JSON.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import sys
import time
from collections.abc import Iterator

import numpy as np

from core.samples import CalibLevels, ImuSample
from drivers.bno055 import registers as reg
from drivers.bno055.driver import BNO055
from drivers.bno055.emulator import Bno055Emulator, EmulatorProcess, Faults
from drivers.errors import DriverError

log = logging.getLogger(__name__)

_STEP_NS = int(1e9 / reg.FUSION_RATE_HZ)
_TAG_MOD = 3000
_PER_VECTOR = ((reg.ACC_DATA_X_LSB, 6), (reg.MAG_DATA_X_LSB, 6), (reg.GYR_DATA_X_LSB, 6),
               (reg.QUA_DATA_W_LSB, 8), (reg.LIA_DATA_X_LSB, 6), (reg.GRV_DATA_X_LSB, 6),
               (reg.TEMP, 1), (reg.CALIB_STAT, 1))


def tagged_motion(t_ns: int) -> ImuSample:
    """A chip at rest whose x components carry the fusion step index ``k`` (exact in LSBs)."""
    k = (t_ns // _STEP_NS) % _TAG_MOD
    accel = np.array([k / reg.ACC_LSB_PER_MS2, 0.0, 9.81])
    grav = np.array([k / reg.GRV_LSB_PER_MS2, 0.0, 9.81])
    return ImuSample(t_ns=t_ns, accel=accel, gyro=np.array([k / reg.GYR_LSB_PER_DPS * reg.DEG, 0.0, 0.0]),
                     mag=np.array([k / reg.MAG_LSB_PER_UT, 0.0, -40.0]),
                     quat_wxyz=np.array([1.0, 0.0, 0.0, 0.0]), gravity=grav,
                     lin_accel=np.array([k / reg.LIA_LSB_PER_MS2, 0.0, 0.0]), temp_c=25.0,
                     calib=CalibLevels(3, 3, 3, 3))


def _tag(raw: bytes) -> int:
    """Step index from the x component (first int16) of a vector read."""
    return int.from_bytes(raw[0:2], "little", signed=True)


class _LocalEmulator:
    """The emulator in this process (shares the interpreter with the driver)."""

    def __init__(self, baudrate: int, seed: int):
        self.emu = Bno055Emulator(tagged_motion, baudrate=baudrate, seed=seed, boot_s=0.1,
                                  faults=Faults()).start()
        self.port = self.emu.port

    def set_overrun_rate(self, rate: float) -> None:
        self.emu.faults.overrun_rate = rate

    def errors_sent(self) -> int:
        return self.emu.stats["errors_sent"]

    def stop(self) -> None:
        self.emu.stop()


def _tagged_factory():
    """``EmulatorProcess`` motion factory: the tagged motion."""
    return tagged_motion


class _ProcessEmulator:
    """The emulator in a child process, as the real chip is separate hardware."""

    def __init__(self, baudrate: int, seed: int):
        self._emu = EmulatorProcess("drivers.bno055.bench:_tagged_factory", baudrate=baudrate, seed=seed,
                                    boot_s=0.1)
        self.port = self._emu.port

    def set_overrun_rate(self, rate: float) -> None:
        self._emu.set_faults(overrun_rate=rate)

    def errors_sent(self) -> int:
        return int(self._emu.stats["errors_sent"])

    def stop(self) -> None:
        self._emu.stop()


@contextlib.contextmanager
def _emulator(isolated: bool, baudrate: int, seed: int) -> Iterator[_LocalEmulator | _ProcessEmulator]:
    emu = _ProcessEmulator(baudrate, seed) if isolated else _LocalEmulator(baudrate, seed)
    try:
        yield emu
    finally:
        emu.stop()


def measure_uart_hz(seconds: float, *, fault_rate_07: float = 0.0, pattern: str = "burst",
                    baudrate: int = reg.UART_BAUD, seed: int = 0, isolated: bool = True) -> dict:
    """Full samples per second through ``BNO055`` against ``Bno055Emulator`` over a pty.

    Parameters
    ----------
    seconds : float
        Measuring time (after the chip is up).
    fault_rate_07 : float
        Probability that the emulator answers a transaction with 0x07 BUS_OVER_RUN_ERROR.
    pattern : {"burst", "per_vector"}
    baudrate : int
    seed : int
    isolated : bool
        Run the emulator in its own process (default), as the chip is its own hardware;
        False keeps it in this process (quicker to start, but it shares the interpreter).

    Returns
    -------
    dict
        ``imu_uart_hz`` (distinct fusion steps received complete, per s; 100 is the chip's
        limit), ``reads_hz`` (complete sample reads per s), ``torn_fraction`` (share of sample
        sets that mixed fusion steps), ``read_failures``, ``reads_over_10ms`` (burst reads stalled
        long enough to let a fusion step pass; None for the per-vector sets, which take longer),
        ``uart`` (driver counters),
        ``overruns_injected``, ``loadavg_1min`` (this machine's load: the emulator shares it).
    """
    if pattern not in ("burst", "per_vector"):
        raise ValueError(f"pattern must be 'burst' or 'per_vector', got {pattern!r}")
    if not 0.0 <= fault_rate_07 < 1.0:
        raise ValueError(f"fault_rate_07 must be in [0, 1), got {fault_rate_07!r}")
    with _emulator(isolated, baudrate, seed) as emu:
        bno = BNO055(emu.port, baudrate, retries=8)
        bno.open()
        try:
            emu.set_overrun_rate(fault_rate_07)
            errors_before = emu.errors_sent()
            before = dict(bno.stats)
            seen: set[int] = set()
            reads = torn = failures = slow = 0
            t0 = time.monotonic()
            while time.monotonic() - t0 < seconds:
                t_read = time.monotonic()
                try:
                    if pattern == "burst":
                        s = bno.read_sample()
                        tags = {int(round(s.accel[0] * reg.ACC_LSB_PER_MS2))}
                    else:
                        parts = [bno.read_registers(a, n) for a, n in _PER_VECTOR]
                        tags = {_tag(parts[i]) for i in (0, 1, 2, 4, 5)}
                except DriverError as e:
                    failures += 1
                    log.warning("bench read failed: %s", e)
                    continue
                reads += 1
                # A read spans ~6 ms of wire time; one over 10 ms was stalled (by this host: a
                # fusion step can pass unread), which is what keeps the figure under 100.
                slow += time.monotonic() - t_read > 0.010
                if len(tags) > 1:
                    torn += 1
                    continue
                seen.add(tags.pop())
            elapsed = time.monotonic() - t0
            uart = {k: bno.stats[k] - before[k] for k in bno.stats}
            emu.set_overrun_rate(0.0)
            injected = emu.errors_sent() - errors_before
        finally:
            bno.close()
    return {
        "pattern": pattern,
        "imu_uart_hz": round(len(seen) / elapsed, 2),
        "reads_hz": round(reads / elapsed, 2),
        "torn_fraction": round(torn / reads, 4) if reads else None,
        "read_failures": failures,
        "reads_over_10ms": int(slow) if pattern == "burst" else None,
        "fault_rate_07": fault_rate_07,
        "seconds": round(elapsed, 3),
        "baudrate": baudrate,
        "isolated": isolated,
        "overruns_injected": injected,
        "uart": uart,
        "loadavg_1min": round(os.getloadavg()[0], 2),
    }


def measure_live_hz(seconds: float, *, baudrate: int = reg.UART_BAUD, seed: int = 0) -> dict:
    """Distinct fusion steps per second delivered by ``LiveImuSource`` (the server's IMU path, which
    paces its reads at the fusion rate) against the emulator in its own process."""
    from drivers.bno055.live import LiveImuSource

    with _emulator(True, baudrate, seed) as emu:
        src = LiveImuSource(emu.port, baudrate=baudrate, boot_timeout_s=3.0)
        try:
            deadline = time.monotonic() + 5.0
            while src.status()["state"] != "running" and time.monotonic() < deadline:
                time.sleep(0.02)
            while src.read(0.0) is not None:  # what queued while the chip came up is not timed
                pass
            seen: set[int] = set()
            n = 0
            t0 = time.monotonic()
            while time.monotonic() - t0 < seconds:
                s = src.read(0.2)
                if s is not None:
                    n += 1
                    seen.add(int(round(s.accel[0] * reg.ACC_LSB_PER_MS2)))
            elapsed = time.monotonic() - t0
            st = src.status()
        finally:
            src.close()
    return {"imu_live_hz": round(len(seen) / elapsed, 2), "samples_hz": round(n / elapsed, 2),
            "transactions": st["uart"]["transactions"], "state": st["state"],
            "seconds": round(elapsed, 3)}


def uart_bench_summary(seconds: float = 5.0) -> dict:
    """The figures of ``seapose bench``: ours, ours with 2% 0x07, the per-vector baseline, and
    what the live source delivers.

    Returns
    -------
    dict
        ``imu_uart_hz``, ``imu_uart_hz_2pct_0x07``, ``imu_uart_hz_per_vector``, ``imu_live_hz``
        (distinct complete samples per s) and ``details`` (each measurement's own result).
    """
    ours = measure_uart_hz(seconds)
    faulty = measure_uart_hz(seconds, fault_rate_07=0.02)
    per = measure_uart_hz(seconds, pattern="per_vector")
    live = measure_live_hz(seconds)
    return {"imu_uart_hz": ours["imu_uart_hz"], "imu_uart_hz_2pct_0x07": faulty["imu_uart_hz"],
            "imu_uart_hz_per_vector": per["imu_uart_hz"], "imu_live_hz": live["imu_live_hz"],
            "details": {"burst": ours, "burst_2pct_0x07": faulty, "per_vector": per, "live": live}}


def main(argv: list[str] | None = None) -> int:
    """Print ``uart_bench_summary`` as one JSON object (optional argument: seconds per figure)."""
    seconds = float(argv[0]) if argv else 5.0
    sys.stdout.write(json.dumps(uart_bench_summary(seconds), indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
