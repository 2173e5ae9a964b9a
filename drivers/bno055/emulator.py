"""A BNO055 that speaks the UART protocol on a pseudo-terminal, with switchable faults.

The emulator owns a pty; ``.port`` is a stable symlink to its slave side that pyserial opens
like a real serial device. A thread parses host frames (datasheet 4.7) against a register map
with the chip's semantics and answers with the bytes paced at the baud rate (10 bits a byte).

Modelled from the datasheet: chip ids; CONFIG zeroes the outputs and is the only mode in
which UNIT_SEL, PWR_MODE, the axis map, the SIC matrix and the calibration block 0x55..0x6A
can be written (OPR_MODE, PAGE_ID and the interrupt registers in any mode, 3.3); mode switch
times (7 ms / 19 ms, 3.3); UNIT_SEL units; the axis remap (3.4); CALIB_STAT; the self test
(SYS_TRIGGER bit 0, ST_RESULT, SYS_STATUS 4); reset with no reply and 650 ms of silence; the
30 ms character timeout (0x0A); the 1..128 length limits (0x08/0x09); invalid addresses (0x04);
wrong start bytes (0x06); fused outputs at 100 Hz from a motion source, quantised to the LSB
scales of 3.6.4/3.6.5.

Modelled from reports, not from the datasheet (see the notes in each switch): a clock-source
change (SYS_TRIGGER.CLK_SEL) that drops offset writes made while it settles, the receiver
overrunning on long back-to-back bursts (``rx_burst_limit``), and the chip's own calibration
writing its learnt offsets over a zero profile ``autocal_s`` after fusion starts.

Not checkable without a chip, so chosen and named here: which status a write to a read-only
register gets (0x03) and to a CONFIG-only one outside CONFIG (0x05); that an invalid axis
placement is acknowledged and ignored; the processing latency (``latency_s``); how long the
clock switch and the self test take; the Euler angle convention; what the chip answers while
a mode switch is under way (here: the old mode, for half the datasheet's switch time); the
fusion itself (the motion source supplies the fused quaternion and gravity).
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import errno
import logging
import math
import os
import random
import select
import shutil
import struct
import tempfile
import threading
import time
import tty
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from calibration_store.schema import axis_map_problem
from core.geometry import quat_to_rotmat, rotmat_to_quat
from core.samples import CalibLevels, ImuSample
from drivers.bno055 import registers as reg
from drivers.bno055.chip_calibration import ChipCalibration

log = logging.getLogger(__name__)

Motion = Callable[[int], ImuSample]


@dataclass
class Faults:
    """Fault switches; change them at any time while the emulator runs.

    Attributes
    ----------
    overrun_rate : float
        Probability that a transaction is answered ``EE 07`` (BUS_OVER_RUN_ERROR) and not executed.
    garbage_rate : float
        Probability that 1..3 random bytes go out before a reply (line noise).
    drop_rate : float
        Probability that one byte of a reply is lost on the wire.
    forced : list of int
        Status codes to answer the next transactions with, one each, in order (``force_status``).
    jitter_s : float
        Mean of an extra, exponentially distributed delay of each transaction (capped at ten
        times the mean), s: UART, kernel and USB-bridge latency. A random part of it passes
        before the chip latches its output registers, the rest before the reply goes out, so
        a late request can also read a later fusion step.
    """

    overrun_rate: float = 0.0
    garbage_rate: float = 0.0
    drop_rate: float = 0.0
    forced: list[int] = field(default_factory=list)
    jitter_s: float = 0.0


def remap_matrix(config: int, sign: int) -> np.ndarray:
    """(3, 3) signed permutation of AXIS_MAP_CONFIG/SIGN: ``v_out = M @ v_sensor`` (datasheet 3.4)."""
    M = np.zeros((3, 3))
    for i, (shift, sbit) in enumerate(((0, reg.SIGN_X), (2, reg.SIGN_Y), (4, reg.SIGN_Z))):
        M[i, (config >> shift) & 3] = -1.0 if sign & sbit else 1.0
    return M


def static_motion(seed: int = 0) -> Motion:
    """A level chip at rest with seeded sensor noise: +9.81 m/s^2 on z, calibrated, 25 deg C."""
    rng = np.random.default_rng(seed)

    def sample(t_ns: int) -> ImuSample:
        accel = np.array([0.0, 0.0, 9.81]) + rng.normal(0.0, 0.02, 3)
        gyro = rng.normal(0.0, 0.002, 3)
        mag = np.array([20.0, 0.0, -40.0]) + rng.normal(0.0, 0.3, 3)
        grav = np.array([0.0, 0.0, 9.81])
        return ImuSample(t_ns=t_ns, accel=accel, gyro=gyro, mag=mag,
                         quat_wxyz=np.array([1.0, 0.0, 0.0, 0.0]), gravity=grav,
                         lin_accel=accel - grav, temp_c=25.0, calib=CalibLevels(3, 3, 3, 3))

    return sample


class Bno055Emulator:
    """An emulated BNO055 on a pty.

    Parameters
    ----------
    motion : callable (t_ns) -> ImuSample, or None
        What the chip senses, sampled at each 10 ms fusion step (``t_ns`` monotonic). Its
        vectors are in the imu frame of ``mount_axis`` (the axis map the host is expected to
        set); None is a level chip at rest (``static_motion``).
    baudrate : int
        Wire speed used for byte timing (115200 on the chip).
    faults : Faults or None
        Initial fault switches (``.faults`` afterwards).
    seed : int
        Seeds the fault draws and the chip's learnt offsets.
    boot_s : float
        Silence after a reset or power-up (650 ms on the chip, table 0-2).
    latency_s : float
        Processing time before each reply (not in the datasheet; an assumption).
    mount_axis : (config, sign)
        Axis map under which ``motion``'s vectors are expressed.
    rx_burst_limit : int or None
        Bytes the receiver takes back to back before it overruns (0x07); None: unlimited.
    autocal_s : float or None
        Seconds after fusion starts with an all-zero calibration block when the chip writes
        its own learnt offsets there; None: never.
    clk_switch_s : float
        How long SYS_CLK_STATUS stays busy after a clock-source change; offset writes in that
        window are acknowledged and lost.
    self_test_s : float
        How long the self test runs (SYS_STATUS 4).
    st_result : int
        ST_RESULT after a self test or boot (0x0F: all passed).
    self_calibrate : bool
        CALIB_STAT comes from the chip's own calibration progress (``ChipCalibration``: 0 at
        power-on, rising with the motions made; learnt offsets appear once all are at 3)
        instead of ``motion``'s levels; ``autocal_s`` is then unused.
    clock_error : float
        Relative error of the chip's own oscillator: fusion steps come every
        ``1 / (100 Hz * (1 + clock_error))`` s of the host's clock (the chip has no timestamps,
        so the host must track its period; 0.02 is a chip 2 % fast).

    Attributes
    ----------
    last_read_epoch : int or None
        Fusion step served by the latest data read.
    sample_times(keys)
        The true chip time of served samples (``sample_key``), for stamping tests.
    """

    def __init__(self, motion: Motion | None = None, *, baudrate: int = reg.UART_BAUD,
                 faults: Faults | None = None, seed: int = 0, boot_s: float = reg.POWER_ON_S,
                 latency_s: float = 0.0003, mount_axis: tuple[int, int] = (0x24, 0x00),
                 rx_burst_limit: int | None = None, autocal_s: float | None = 2.0,
                 clk_switch_s: float = 0.03, self_test_s: float = 0.1, st_result: int = 0x0F,
                 self_calibrate: bool = False, clock_error: float = 0.0):
        if not -0.2 < clock_error < 0.2:
            raise ValueError(f"clock_error must lie within +-0.2, got {clock_error!r}")
        self.chip_cal = ChipCalibration() if self_calibrate else None
        self.motion: Motion = motion if motion is not None else static_motion(seed)
        self.baudrate = int(baudrate)
        self.faults = faults if faults is not None else Faults()
        self.boot_s = float(boot_s)
        self.latency_s = float(latency_s)
        self.mount_axis = tuple(mount_axis)
        self.rx_burst_limit = rx_burst_limit
        self.autocal_s = autocal_s
        self.clk_switch_s = float(clk_switch_s)
        self.self_test_s = float(self_test_s)
        self.st_result = int(st_result)
        self.fusion_hz = reg.FUSION_RATE_HZ * (1.0 + float(clock_error))
        self._rng = random.Random(seed)
        lrng = random.Random(seed + 1)
        # plausible learnt values, inside the ranges the chip stores (a calibration saved from this
        # chip must be restorable into it): accel +-80 mg, mag +-400 (25 uT), gyro +-48 (3 dps)
        self.learned_offsets = struct.pack(
            "<9h2h", *(lrng.randint(-80, 80) for _ in range(3)), *(lrng.randint(-400, 400) for _ in range(3)),
            *(lrng.randint(-48, 48) for _ in range(3)), 1000, 480 + lrng.randrange(200))
        self._byte_s = reg.byte_time_s(self.baudrate)
        self._lock = threading.RLock()
        self._dir: str | None = None
        self.port: str = ""
        self._master: int | None = None
        self._slave: int | None = None
        self._thread: threading.Thread | None = None
        self._running = False
        self._connected = False
        self._stall_until = 0.0
        self._reply_extra_s = 0.0
        self.stats = {"frames": 0, "reads": 0, "writes": 0, "errors_sent": 0, "resets": 0,
                      "garbage_sent": 0, "bytes_dropped": 0}
        self.last_read_epoch: int | None = None    # fusion step served by the latest data read
        # register key -> chip times (monotonic ns) of the fusion steps that produced it, oldest
        # evicted first: the truth that host-side stamping is measured against
        self._truth: dict[tuple[int, ...], list[int]] = {}
        self._truth_order: collections.deque[tuple[int, ...]] = collections.deque()
        self._power_on()

    # ------------------------------------------------------------------ life cycle
    def start(self) -> Bno055Emulator:
        """Create the pty and start answering. Returns self."""
        with self._lock:
            if self._running:
                return self
            self._dir = tempfile.mkdtemp(prefix="bno055-emu-")
            self.port = os.path.join(self._dir, "ttyBNO055")
            self._open_pty()
            self._running = True
            self._boot_until = time.monotonic() + self.boot_s
        self._thread = threading.Thread(target=self._serve, name="bno055-emulator", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop the thread, close the pty and remove the port link."""
        with self._lock:
            self._running = False
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        with self._lock:
            self._close_pty()
            if self._dir is not None:
                shutil.rmtree(self._dir, ignore_errors=True)
                self._dir = None

    def __enter__(self) -> Bno055Emulator:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    # ------------------------------------------------------------------ fault switches
    def force_status(self, status: int, count: int = 1) -> None:
        """Answer the next ``count`` transactions with ``EE status`` (none of them executed)."""
        with self._lock:
            self.faults.forced.extend([int(status)] * count)

    def set_faults(self, **switches) -> None:
        """Set ``Faults`` fields, e.g. ``set_faults(overrun_rate=0.02)`` (as ``EmulatorProcess``)."""
        with self._lock:
            for k, v in switches.items():
                if not hasattr(self.faults, k):
                    raise ValueError(f"no fault switch {k!r}")
                setattr(self.faults, k, v)

    def stall(self, seconds: float) -> None:
        """Answer nothing and drop what arrives for ``seconds`` (a hung chip or a loose wire)."""
        with self._lock:
            self._stall_until = time.monotonic() + seconds

    def disconnect(self) -> None:
        """Unplug: the pty goes away, so the host's port fails (EIO) until ``reconnect``."""
        with self._lock:
            self._close_pty()
            self._connected = False
        log.info("emulator: disconnected")

    def reconnect(self, *, power_cycled: bool = True) -> None:
        """Plug back in: a new pty behind the same ``.port`` link; the chip reboots if powered off."""
        with self._lock:
            if power_cycled:
                self._power_on()
                self._boot_until = time.monotonic() + self.boot_s
            self._open_pty()
        log.info("emulator: reconnected (power cycled: %s)", power_cycled)

    def reset_chip(self) -> None:
        """A reset in the middle of a session (brown-out, nRESET glitch): registers to reset
        values, outputs zero, CONFIG mode, silent for ``boot_s``."""
        with self._lock:
            self._power_on()
            self._boot_until = time.monotonic() + self.boot_s
        log.info("emulator: chip reset")

    # ------------------------------------------------------------------ state
    def _power_on(self) -> None:
        self.p0 = bytearray(0x80)
        self.p1 = bytearray(0x80)
        for a, v in reg.PAGE0_RESET.items():
            self.p0[a] = v
        for a, v in reg.PAGE1_RESET.items():
            self.p1[a] = v
        for i in range(16):
            self.p1[reg.P1_UNIQUE_ID + i] = (0x30 + 7 * i) & 0xFF
        self.p0[reg.ST_RESULT] = self.st_result      # power-on self test (3.9.1)
        self.page = 0
        self.mode = reg.MODE_CONFIG
        self._pending_mode: tuple[int, float] | None = None
        self._fusion_t0 = 0.0
        self._autocal_at: float | None = None
        self._clk_busy_until = 0.0
        self._self_test_until = 0.0
        self._epoch_cache: tuple[int, bytes] | None = None
        self._boot_until = time.monotonic() + self.boot_s
        self.stats["resets"] = self.stats.get("resets", 0) + 1
        if getattr(self, "chip_cal", None) is not None:
            self.chip_cal.reset()  # the chip forgets its calibration at power-off

    def _open_pty(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        link = self.port + ".new"
        with contextlib.suppress(FileNotFoundError):
            os.unlink(link)
        os.symlink(os.ttyname(slave), link)
        os.replace(link, self.port)
        self._connected = True

    def _close_pty(self) -> None:
        for fd in (self._master, self._slave):
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._master = self._slave = None
        self._connected = False

    # ------------------------------------------------------------------ serving loop
    def _serve(self) -> None:
        rx: list[tuple[int, float, bool]] = []     # (byte, arrival time, overrun-burst)
        while True:
            with self._lock:
                if not self._running:
                    return
                master = self._master if self._connected else None
            if master is None:
                time.sleep(0.005)
                rx.clear()
                continue
            try:
                ready, _, _ = select.select([master], [], [], 0.005)
            except (OSError, ValueError):
                time.sleep(0.005)
                continue
            now = time.monotonic()
            if ready:
                try:
                    chunk = os.read(master, 4096)
                except OSError as e:
                    if e.errno not in (errno.EAGAIN, errno.EIO):
                        log.debug("emulator read failed", exc_info=True)
                    chunk = b""
                    if e.errno == errno.EIO:     # nobody has the slave open
                        time.sleep(0.005)
                with self._lock:
                    silent = now < self._boot_until or now < self._stall_until
                if silent:
                    rx.clear()
                    continue
                burst = self.rx_burst_limit is not None and len(chunk) > self.rx_burst_limit
                rx.extend((b, now, burst) for b in chunk)
            # character timeout: a frame left half-received for more than 30 ms fails
            if rx and now - rx[-1][1] > reg.CHAR_TIMEOUT_S:
                rx.clear()
                self._reply(bytes((reg.RESP_STATUS, reg.STATUS_RECEIVE_CHARACTER_TIMEOUT)), now, 0)
                continue
            self._consume(rx)

    def _consume(self, rx: list[tuple[int, float, bool]]) -> None:
        """Execute every complete frame at the head of ``rx`` (removing it)."""
        while rx:
            if rx[0][0] != reg.START_BYTE:
                b, t, _ = rx.pop(0)
                self._reply(bytes((reg.RESP_STATUS, reg.STATUS_WRONG_START_BYTE)), t, 1)
                continue
            if len(rx) < 4:
                return
            cmd, register, length = rx[1][0], rx[2][0], rx[3][0]
            n = 4 + length if (cmd == reg.CMD_WRITE and reg.MIN_LEN <= length <= reg.MAX_LEN) else 4
            if len(rx) < n:
                return
            gap = next((i for i in range(1, n) if rx[i][1] - rx[i - 1][1] > reg.CHAR_TIMEOUT_S), None)
            if gap is not None:          # the chip gave up on this frame at byte ``gap``
                t = rx[gap - 1][1] + reg.CHAR_TIMEOUT_S
                del rx[:gap]
                self._reply(bytes((reg.RESP_STATUS, reg.STATUS_RECEIVE_CHARACTER_TIMEOUT)), t, 0)
                continue
            frame = rx[:n]
            del rx[:n]
            overrun = any(o for _, _, o in frame)
            data = bytes(b for b, _, _ in frame[4:])
            self._execute(cmd, register, length, data, frame[0][1], n, overrun)
        return

    def _execute(self, cmd: int, register: int, length: int, data: bytes, t_first: float,
                 n_bytes: int, overrun: bool) -> None:
        self.stats["frames"] += 1
        with self._lock:
            jitter = self.faults.jitter_s
        after_s = 0.0
        if jitter > 0:
            d = min(self._rng.expovariate(1.0 / jitter), 10.0 * jitter)
            before_s = d * self._rng.random()
            after_s = d - before_s
            time.sleep(before_s)
        with self._lock:
            forced = self.faults.forced.pop(0) if self.faults.forced else None
            now = time.monotonic()
            self._advance(now)
        self._reply_extra_s = after_s      # the reply leaves that much later
        if cmd not in (reg.CMD_READ, reg.CMD_WRITE):
            return self._reply(bytes((reg.RESP_STATUS, reg.STATUS_WRONG_START_BYTE)), t_first, n_bytes)
        status: int | None = None
        if forced is not None:
            status = forced
        elif overrun or self._rng.random() < self.faults.overrun_rate:
            status = reg.STATUS_BUS_OVER_RUN_ERROR
        elif length > reg.MAX_LEN:
            status = reg.STATUS_MAX_LENGTH_ERROR
        elif length < reg.MIN_LEN:
            status = reg.STATUS_MIN_LENGTH_ERROR
        elif register + length - 1 > reg.REG_TOP:
            status = reg.STATUS_REGMAP_INVALID_ADDRESS
        if status is not None:
            return self._reply(bytes((reg.RESP_STATUS, status)), t_first, n_bytes)
        if cmd == reg.CMD_READ:
            self.stats["reads"] += 1
            with self._lock:
                out = self._read(register, length, now)
            return self._reply(bytes((reg.RESP_READ_OK, length)) + out, t_first, n_bytes)
        self.stats["writes"] += 1
        with self._lock:
            status = self._write(register, data, now)
        if status is None:       # reset: no reply (the kernel driver notes the same)
            return None
        return self._reply(bytes((reg.RESP_STATUS, status)), t_first, n_bytes)

    def _reply(self, payload: bytes, t_first: float, n_in: int) -> None:
        """Send ``payload`` as the chip would: after the command's own wire time and the
        processing latency, at 10 bits a byte, with the line faults applied."""
        if payload[0] == reg.RESP_STATUS and payload[1] != reg.STATUS_WRITE_SUCCESS:
            self.stats["errors_sent"] += 1
        out = bytearray(payload)
        if self._rng.random() < self.faults.drop_rate and len(out) > 1:
            del out[self._rng.randrange(len(out))]
            self.stats["bytes_dropped"] += 1
        if self._rng.random() < self.faults.garbage_rate:
            g = bytes(self._rng.randrange(256) for _ in range(self._rng.randint(1, 3)))
            out[:0] = g
            self.stats["garbage_sent"] += 1
        # the reply is complete when its last byte would have left the chip's UART; it goes out
        # in one piece then (one wake-up per reply keeps the timing tight on a busy host)
        t = max(time.monotonic(), t_first + n_in * self._byte_s) + self.latency_s + self._reply_extra_s
        self._reply_extra_s = 0.0
        t += len(out) * self._byte_s
        delay = t - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        with self._lock:
            master = self._master if self._connected else None
        if master is None:
            return
        try:
            os.write(master, bytes(out))
        except OSError:          # nobody reading, or the buffer is full: the bytes are lost
            return

    # ------------------------------------------------------------------ register semantics
    def _advance(self, now: float) -> None:
        """Apply what time has finished: a pending mode switch, the clock switch, the self
        test, the chip's own calibration."""
        if self._pending_mode is not None and now >= self._pending_mode[1]:
            mode, t_switch = self._pending_mode
            self._pending_mode = None
            self.mode = mode
            self._epoch_cache = None
            if mode in reg.FUSION_MODES:
                self._fusion_t0 = t_switch
                block = self.p0[reg.ACC_OFFSET_X_LSB:reg.ACC_OFFSET_X_LSB + reg.N_OFFSETS]
                learn = not any(block) and self.autocal_s is not None and self.chip_cal is None
                self._autocal_at = t_switch + self.autocal_s if learn else None
            else:
                self._autocal_at = None
        if self._self_test_until and now >= self._self_test_until:
            self._self_test_until = 0.0
            self.p0[reg.ST_RESULT] = self.st_result
            self.p0[reg.SYS_ERR] = 0 if (self.st_result & 0x0F) == 0x0F else 0x3
        if self._autocal_at is not None and now >= self._autocal_at and self.mode in reg.FUSION_MODES:
            a = reg.ACC_OFFSET_X_LSB
            self.p0[a:a + reg.N_OFFSETS] = self.learned_offsets
            self._autocal_at = None

    def _sys_status(self, now: float) -> int:
        if self._self_test_until:
            return reg.SYS_STATUS_SELF_TEST
        if self.mode == reg.MODE_CONFIG:
            return reg.SYS_STATUS_IDLE
        return reg.SYS_STATUS_FUSION if self.mode in reg.FUSION_MODES else reg.SYS_STATUS_NO_FUSION

    def _read(self, register: int, length: int, now: float) -> bytes:
        if self.page == 1:
            return bytes(self.p1[register:register + length])
        img = self.p0
        lo, hi = register, register + length
        if lo < reg.SYS_ERR + 1 and hi > reg.ACC_DATA_X_LSB:
            self._fill_outputs(now)
            if lo <= reg.QUA_DATA_W_LSB + 7 and hi > reg.ACC_DATA_X_LSB:
                self.last_read_epoch = self._epoch(now) if self.mode != reg.MODE_CONFIG else None
        out = bytes(img[lo:hi])
        if lo <= reg.INT_STA < hi:
            self.p0[reg.INT_STA] = 0       # read-to-clear
        return out

    def _epoch(self, now: float) -> int:
        return int((now - self._fusion_t0) * self.fusion_hz)

    def _fill_outputs(self, now: float) -> None:
        p = self.p0
        p[reg.SYS_STATUS] = self._sys_status(now)
        p[reg.SYS_CLK_STATUS] = reg.CLK_STATUS_BUSY if now < self._clk_busy_until else 0
        if self.mode == reg.MODE_CONFIG:
            p[reg.ACC_DATA_X_LSB:reg.CALIB_STAT] = bytes(reg.CALIB_STAT - reg.ACC_DATA_X_LSB)
            return
        epoch = self._epoch(now)
        if self._epoch_cache is None or self._epoch_cache[0] != epoch:
            t_ns = int((self._fusion_t0 + epoch / self.fusion_hz) * 1e9)
            s = self.motion(t_ns)
            if self.chip_cal is not None:
                s = replace(s, calib=self.chip_cal.update(t_ns * 1e-9, s.accel, s.gyro, s.mag))
                a = reg.ACC_OFFSET_X_LSB
                if self.chip_cal.complete and not any(self.p0[a:a + reg.N_OFFSETS]):
                    self.p0[a:a + reg.N_OFFSETS] = self.learned_offsets
            self._epoch_cache = (epoch, self._encode(s))
            self._log_truth(self._epoch_cache[1], t_ns)
        p[reg.ACC_DATA_X_LSB:reg.CALIB_STAT + 1] = self._epoch_cache[1]

    def _log_truth(self, block: bytes, t_ns: int) -> None:
        key = _register_key(struct.unpack("<22hbB", block)[:22])
        self._truth.setdefault(key, []).append(int(t_ns))
        self._truth_order.append(key)
        while len(self._truth_order) > _TRUTH_KEPT:
            old = self._truth_order.popleft()
            times = self._truth.get(old)
            if times:
                times.pop(0)
                if not times:
                    del self._truth[old]

    def sample_times(self, keys) -> list[list[int]]:
        """The chip times (monotonic ns) of the fusion steps whose outputs match each key of
        ``keys`` (``sample_key`` of a host sample): usually one, several if the outputs repeated,
        none if it is older than the last ``_TRUTH_KEPT`` steps (or never served)."""
        with self._lock:
            return [list(self._truth.get(tuple(int(v) for v in k), ())) for k in keys]

    def _encode(self, s: ImuSample) -> bytes:
        """Quantise one sample to registers 0x08..0x35 under UNIT_SEL, the axis map and the mode."""
        units = self.p0[reg.UNIT_SEL]
        M = remap_matrix(self.p0[reg.AXIS_MAP_CONFIG], self.p0[reg.AXIS_MAP_SIGN]) @ \
            remap_matrix(*self.mount_axis).T
        mode = self.mode
        acc_on = mode in (reg.MODE_ACCONLY, reg.MODE_ACCMAG, reg.MODE_ACCGYRO, reg.MODE_AMG) or \
            mode in reg.FUSION_MODES
        mag_on = mode in (reg.MODE_MAGONLY, reg.MODE_ACCMAG, reg.MODE_MAGGYRO, reg.MODE_AMG,
                          reg.MODE_COMPASS, reg.MODE_M4G, reg.MODE_NDOF_FMC_OFF, reg.MODE_NDOF)
        gyr_on = mode in (reg.MODE_GYROONLY, reg.MODE_ACCGYRO, reg.MODE_MAGGYRO, reg.MODE_AMG,
                          reg.MODE_IMU, reg.MODE_NDOF_FMC_OFF, reg.MODE_NDOF)
        fused = mode in reg.FUSION_MODES

        def i16(x: float) -> int:
            return int(max(-32768, min(32767, round(x))))

        acc_scale = (1.0 / 9.80665 * 1000.0) if units & reg.UNIT_ACC_MG else reg.ACC_LSB_PER_MS2
        gyr_scale = reg.GYR_LSB_PER_RPS if units & reg.UNIT_GYR_RPS else reg.GYR_LSB_PER_DPS / reg.DEG
        acc = M @ s.accel * acc_scale if acc_on else np.zeros(3)
        mag = M @ s.mag * reg.MAG_LSB_PER_UT if mag_on else np.zeros(3)
        gyr = M @ s.gyro * gyr_scale if gyr_on else np.zeros(3)
        if fused:
            R_E_mount = quat_to_rotmat(np.asarray(s.quat_wxyz, float))
            R_E_out = R_E_mount @ M.T
            q = rotmat_to_quat(R_E_out) if np.linalg.det(M) > 0 else np.asarray(s.quat_wxyz, float)
            lia = M @ s.lin_accel * acc_scale
            grv = M @ s.gravity * acc_scale
            eul = _euler_registers(quat_to_rotmat(q), bool(units & reg.UNIT_EUL_RAD))
            quat = q * reg.QUA_LSB
        else:
            lia = grv = eul = np.zeros(3)
            quat = np.zeros(4)
        temp = s.temp_c * 1.8 + 32.0 if units & reg.UNIT_TEMP_F else s.temp_c
        temp_lsb = reg.TEMP_LSB_PER_F if units & reg.UNIT_TEMP_F else reg.TEMP_LSB_PER_C
        from drivers.bno055.driver import encode_calib_stat

        vals = [i16(v) for v in (*acc, *mag, *gyr, *eul, *quat, *lia, *grv)]
        t8 = int(max(-128, min(127, round(temp * temp_lsb))))
        return struct.pack("<22hbB", *vals, t8, encode_calib_stat(s.calib))

    def _write(self, register: int, data: bytes, now: float) -> int | None:
        page = self.page
        writable = reg.WRITABLE_P1 if page == 1 else reg.WRITABLE_P0
        any_mode = reg.WRITABLE_ANY_MODE_P1 if page == 1 else reg.WRITABLE_ANY_MODE_P0
        addrs = range(register, register + len(data))
        if any(a not in writable for a in addrs):
            return reg.STATUS_WRITE_FAIL
        if self.mode != reg.MODE_CONFIG and any(a not in any_mode for a in addrs):
            return reg.STATUS_REGMAP_WRITE_DISABLED
        img = self.p1 if page == 1 else self.p0
        block_before = bytes(self.p0[reg.ACC_OFFSET_X_LSB:reg.ACC_OFFSET_X_LSB + reg.N_OFFSETS])
        for a, v in zip(addrs, data, strict=True):
            if a == reg.PAGE_ID:
                if v in (0, 1):
                    self.page = v
                    self.p0[reg.PAGE_ID] = self.p1[reg.PAGE_ID] = v
                continue
            if page == 1:
                img[a] = v
                continue
            if a == reg.OPR_MODE:
                mode = v & 0x0F
                if mode in reg.VALID_MODES and mode != self.mode:
                    wait = reg.ANY_TO_CONFIG_S if mode == reg.MODE_CONFIG else reg.CONFIG_TO_ANY_S
                    self._pending_mode = (mode, now + wait * 0.5)
                    img[a] = mode
                continue
            if a == reg.SYS_TRIGGER:
                if v & reg.TRIG_RST_SYS:
                    log.info("emulator: reset by SYS_TRIGGER")
                    self._power_on()
                    return None
                if (v & reg.TRIG_CLK_SEL) != (img[a] & reg.TRIG_CLK_SEL):
                    self._clk_busy_until = now + self.clk_switch_s
                if v & reg.TRIG_SELF_TEST:
                    self._self_test_until = now + self.self_test_s
                if v & reg.TRIG_RST_INT:
                    img[reg.INT_STA] = 0
                img[a] = v & reg.TRIG_CLK_SEL       # the other bits self-clear
                continue
            if a == reg.AXIS_MAP_CONFIG and axis_map_problem(v, 0) is not None:
                continue                             # an invalid placement is ignored (3.4)
            in_block = reg.ACC_OFFSET_X_LSB <= a < reg.ACC_OFFSET_X_LSB + reg.N_OFFSETS
            if in_block and now < self._clk_busy_until:
                continue                             # lost while the clock source settles
            img[a] = v
        if page == 0:
            self._range_check(block_before)
            block = bytes(self.p0[reg.ACC_OFFSET_X_LSB:reg.ACC_OFFSET_X_LSB + reg.N_OFFSETS])
            if self.chip_cal is not None and block != block_before and any(block):
                self.chip_cal.restored()
        return reg.STATUS_WRITE_SUCCESS

    def _range_check(self, before: bytes) -> None:
        """Put back each calibration value this write took out of its datasheet range (3.6.4)."""
        for lsb, limit in reg.OFFSET_LIMITS:
            if abs(int.from_bytes(self.p0[lsb:lsb + 2], "little", signed=True)) > limit:
                i = lsb - reg.ACC_OFFSET_X_LSB
                self.p0[lsb:lsb + 2] = before[i:i + 2]


_TRUTH_KEPT = 60000      # fusion steps remembered for sample_times: 10 min at 100 Hz


def _register_key(vals) -> tuple[int, ...]:
    """The register values that identify one fusion step: accel, mag, gyro, linear accel."""
    return tuple(int(v) for v in (*vals[0:9], *vals[16:19]))


def sample_key(s: ImuSample) -> tuple[int, ...]:
    """``_register_key`` of a sample as the driver decoded it (m/s^2, uT, rad/s units), so that
    ``sample_times`` can say when the chip produced it."""
    acc = np.rint(np.asarray(s.accel) * reg.ACC_LSB_PER_MS2)
    mag = np.rint(np.asarray(s.mag) * reg.MAG_LSB_PER_UT)
    gyr = np.rint(np.asarray(s.gyro) / reg.DEG * reg.GYR_LSB_PER_DPS)
    lia = np.rint(np.asarray(s.lin_accel) * reg.LIA_LSB_PER_MS2)
    return tuple(int(v) for v in (*acc, *mag, *gyr, *lia))


def _euler_registers(R_E_imu: np.ndarray, radians: bool) -> np.ndarray:
    """Heading (clockwise from north, 0..360), roll, pitch of ``R_E_imu`` in register units.

    The chip's exact Euler convention (Windows/Android pitch sign, roll/pitch axes) is not
    checked against hardware; seapose does not read these registers.
    """
    yaw = math.atan2(R_E_imu[1, 0], R_E_imu[0, 0])
    pitch = math.asin(max(-1.0, min(1.0, -R_E_imu[2, 0])))
    roll = math.atan2(R_E_imu[2, 1], R_E_imu[2, 2])
    heading = (-yaw) % (2 * math.pi)
    scale = reg.EUL_LSB_PER_RAD if radians else reg.EUL_LSB_PER_DEG / reg.DEG
    return np.array([heading, roll, pitch]) * scale


def _resolve(spec: str):
    """``"package.module:function"`` -> the function."""
    import importlib

    mod, _, name = spec.partition(":")
    return getattr(importlib.import_module(mod), name)


def _child_main() -> int:
    """``python -m drivers.bno055.emulator``: the child of ``EmulatorProcess``.

    Reads one JSON line of set-up ({"motion", "motion_args", "emulator"}) from stdin, answers
    {"ok": port}, then one JSON request ({"method", "args"}) per line, one JSON answer each.
    """
    import json
    import sys

    def answer(ok: bool, value) -> None:
        sys.stdout.write(json.dumps({"ok": value} if ok else {"error": value}) + "\n")
        sys.stdout.flush()

    logging.basicConfig(level=logging.WARNING, format="emulator %(levelname)s %(name)s: %(message)s")
    try:
        setup = json.loads(sys.stdin.readline())
        motion = _resolve(setup["motion"])(*setup.get("motion_args", [])) if setup.get("motion") else None
        kw = dict(setup.get("emulator", {}))
        if kw.get("faults") is not None:
            kw["faults"] = Faults(**kw["faults"])
        if kw.get("mount_axis") is not None:
            kw["mount_axis"] = tuple(kw["mount_axis"])
        emu = Bno055Emulator(motion, **kw).start()
    except Exception as e:  # reported to the parent, which raises
        answer(False, f"{type(e).__name__}: {e}")
        return 1
    answer(True, emu.port)
    try:
        for line in sys.stdin:
            req = json.loads(line)
            method, args = req.get("method"), req.get("args", [])
            if method == "stop":
                break
            try:
                if method == "stats":
                    value = dict(emu.stats)
                elif method == "set_faults":
                    value = emu.set_faults(**args[0])
                elif method == "reconnect":
                    value = emu.reconnect(power_cycled=bool(args[0]))
                elif method == "sample_times":
                    value = emu.sample_times(args[0])
                elif method == "fusion_hz":
                    value = emu.fusion_hz
                elif method == "set_motion_attr":
                    setattr(emu.motion, str(args[0]), args[1])
                    value = None
                elif method in ("force_status", "stall", "disconnect", "reset_chip"):
                    value = getattr(emu, method)(*args)
                else:
                    raise ValueError(f"unknown emulator call {method!r}")
                answer(True, value)
            except Exception as e:  # reported to the caller, which raises
                answer(False, f"{type(e).__name__}: {e}")
    finally:
        emu.stop()
    answer(True, None)
    return 0


class EmulatorProcess:
    """A ``Bno055Emulator`` in its own process: the chip is its own hardware, so it should not
    share an interpreter (and its lock) with the host under test.

    The child is ``python -m drivers.bno055.emulator`` talking JSON lines over its stdin and
    stdout (no multiprocessing, so it works under any ``__main__``).

    Parameters
    ----------
    motion : str or None
        ``"package.module:function"``, called *in the child* as ``function(*motion_args)``; it
        returns the motion callable. None: the emulator's level chip at rest.
    motion_args : list
        JSON-able arguments for it.
    **emulator_kw
        JSON-able ``Bno055Emulator`` keyword arguments (``faults`` as a dict of ``Faults`` fields).

    Attributes
    ----------
    port : str
        The pty link the host opens.
    """

    def __init__(self, motion: str | None = None, motion_args: list | None = None, **emulator_kw):
        import json
        import subprocess
        import sys

        faults = emulator_kw.get("faults")
        if isinstance(faults, Faults):
            emulator_kw["faults"] = dataclasses.asdict(faults)
        root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
        env = dict(os.environ)
        env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        self._json = json
        self._lock = threading.Lock()
        self._proc = subprocess.Popen([sys.executable, "-m", "drivers.bno055.emulator"],
                                      stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, bufsize=1,
                                      env=env, cwd=root)
        try:
            self.port: str = self._request({"motion": motion, "motion_args": list(motion_args or []),
                                            "emulator": emulator_kw}, timeout=60.0)
        except BaseException:
            self._kill()
            raise

    def _request(self, msg: dict, timeout: float = 10.0):
        with self._lock:
            if self._proc.poll() is not None:
                raise RuntimeError(f"the BNO055 emulator process has exited ({self._proc.returncode})")
            self._proc.stdin.write(self._json.dumps(msg) + "\n")
            self._proc.stdin.flush()
            ready, _, _ = select.select([self._proc.stdout], [], [], timeout)
            line = self._proc.stdout.readline() if ready else ""
        if not line:
            raise RuntimeError(f"no answer from the BNO055 emulator process to {msg.get('method', 'set-up')}")
        reply = self._json.loads(line)
        if "error" in reply:
            raise RuntimeError(f"BNO055 emulator process: {reply['error']}")
        return reply["ok"]

    def _call(self, method: str, *args):
        return self._request({"method": method, "args": list(args)})

    @property
    def stats(self) -> dict:
        """The child emulator's counters (a copy)."""
        return self._call("stats")

    def set_faults(self, **switches) -> None:
        """Set ``Faults`` fields, e.g. ``set_faults(overrun_rate=0.02)``."""
        self._call("set_faults", switches)

    def force_status(self, status: int, count: int = 1) -> None:
        self._call("force_status", status, count)

    def stall(self, seconds: float) -> None:
        self._call("stall", seconds)

    def disconnect(self) -> None:
        self._call("disconnect")

    def reconnect(self, *, power_cycled: bool = True) -> None:
        self._call("reconnect", power_cycled)

    def reset_chip(self) -> None:
        self._call("reset_chip")

    def sample_times(self, keys) -> list[list[int]]:
        """``Bno055Emulator.sample_times`` of the child (one request for all keys)."""
        return self._request({"method": "sample_times", "args": [[list(k) for k in keys]]}, timeout=30.0)

    @property
    def fusion_hz(self) -> float:
        """The child chip's true fusion rate (its oscillator error included), Hz."""
        return float(self._call("fusion_hz"))

    def set_motion_attr(self, name: str, value) -> None:
        """Set an attribute of the child's motion object (e.g. a clock offset known only later)."""
        self._call("set_motion_attr", name, value)

    def stop(self) -> None:
        """Stop the child (within a few seconds; killed if it hangs)."""
        try:
            self._call("stop")
        except (RuntimeError, OSError, ValueError):
            pass
        self._kill()

    def _kill(self) -> None:
        import subprocess

        with contextlib.suppress(OSError):
            self._proc.stdin.close()
        try:
            self._proc.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait(timeout=2.0)
        with contextlib.suppress(OSError):
            self._proc.stdout.close()


if __name__ == "__main__":
    import sys

    sys.exit(_child_main())
