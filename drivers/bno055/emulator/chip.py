"""The emulated BNO055 chip: its register map, its time-dependent semantics, one transaction.

``Bno055Chip`` knows nothing of wires: it takes a decoded host frame (command, register,
length, data) and gives back the reply payload, or None for a reset. Every time it consults
comes from its ``clock`` (monotonic seconds, ``time.monotonic`` by default), so a test can
inject a clock it advances by hand and pass the datasheet's waits (650 ms boot, mode switches,
the self test, the clock switch, the chip's own calibration) without sleeping.

Modelled from the datasheet: chip ids; CONFIG zeroes the outputs and is the only mode in
which UNIT_SEL, PWR_MODE, the axis map, the SIC matrix and the calibration block 0x55..0x6A
can be written (OPR_MODE, PAGE_ID and the interrupt registers in any mode, 3.3); mode switch
times (7 ms / 19 ms, 3.3); CALIB_STAT; the self test (SYS_TRIGGER bit 0, ST_RESULT,
SYS_STATUS 4); reset with no reply and ``boot_s`` of silence; the 1..128 length limits
(0x08/0x09); invalid addresses (0x04); the range check of the calibration values (3.6.4);
fused outputs at 100 Hz from a motion source (``outputs``).

Modelled from reports, not from the datasheet: a clock-source change (SYS_TRIGGER.CLK_SEL)
that drops offset writes made while it settles, and the chip's own calibration writing its
learnt offsets over a zero profile ``autocal_s`` after fusion starts.

Not checkable without a chip, so chosen and named here: which status a write to a read-only
register gets (0x03) and to a CONFIG-only one outside CONFIG (0x05); that an invalid axis
placement is acknowledged and ignored; how long the clock switch and the self test take; what
the chip answers while a mode switch is under way (here: the old mode, for half the
datasheet's switch time).
"""

from __future__ import annotations

import collections
import logging
import random
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import replace

from calibration_store.schema import axis_map_problem
from drivers.bno055 import registers as reg
from drivers.bno055.chip_calibration import ChipCalibration
from drivers.bno055.emulator.faults import Faults
from drivers.bno055.emulator.outputs import Motion, block_key, encode_outputs, static_motion

log = logging.getLogger(__name__)

Clock = Callable[[], float]

_TRUTH_KEPT = 60000      # fusion steps remembered for sample_times: 10 min at 100 Hz


class Bno055Chip:
    """The BNO055's registers and their semantics, driven one transaction at a time.

    Parameters
    ----------
    motion : callable (t_ns) -> ImuSample, or None
        What the chip senses, sampled at each 10 ms fusion step (``t_ns`` on ``clock``). Its
        vectors are in the imu frame of ``mount_axis`` (the axis map the host is expected to
        set); None is a level chip at rest (``static_motion``).
    faults : Faults or None
        Initial fault switches (``.faults`` afterwards).
    seed : int
        Seeds the fault draws and the chip's learnt offsets.
    boot_s : float
        Silence after a reset or power-up (650 ms on the chip, table 0-2).
    mount_axis : (config, sign)
        Axis map under which ``motion``'s vectors are expressed.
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
        ``1 / (100 Hz * (1 + clock_error))`` s of ``clock`` (the chip has no timestamps, so
        the host must track its period; 0.02 is a chip 2 % fast).
    clock : callable () -> float
        Monotonic seconds; every deadline of the chip is on it. ``time.monotonic`` (the host's
        clock) unless a test injects one it advances itself.

    Attributes
    ----------
    last_read_epoch : int or None
        Fusion step served by the latest data read.
    stats : dict
        Counters of frames, reads, writes, errors sent, resets and line faults.
    """

    def __init__(self, motion: Motion | None = None, *, faults: Faults | None = None, seed: int = 0,
                 boot_s: float = reg.POWER_ON_S, mount_axis: tuple[int, int] = (0x24, 0x00),
                 autocal_s: float | None = 2.0, clk_switch_s: float = 0.03, self_test_s: float = 0.1,
                 st_result: int = 0x0F, self_calibrate: bool = False, clock_error: float = 0.0,
                 clock: Clock = time.monotonic):
        if not -0.2 < clock_error < 0.2:
            raise ValueError(f"clock_error must lie within +-0.2, got {clock_error!r}")
        if not callable(clock):
            raise TypeError(f"clock must be a callable returning monotonic seconds, got {clock!r}")
        self.clock = clock
        self.chip_cal = ChipCalibration() if self_calibrate else None
        self.motion: Motion = motion if motion is not None else static_motion(seed)
        self.faults = faults if faults is not None else Faults()
        self.boot_s = float(boot_s)
        self.mount_axis = tuple(mount_axis)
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
        self._lock = threading.RLock()
        self.stats = {"frames": 0, "reads": 0, "writes": 0, "errors_sent": 0, "resets": 0,
                      "garbage_sent": 0, "bytes_dropped": 0}
        self.last_read_epoch: int | None = None    # fusion step served by the latest data read
        # register key -> chip times (monotonic ns) of the fusion steps that produced it, oldest
        # evicted first: the truth that host-side stamping is measured against
        self._truth: dict[tuple[int, ...], list[int]] = {}
        self._truth_order: collections.deque[tuple[int, ...]] = collections.deque()
        self._power_on()

    # ------------------------------------------------------------------ switches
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

    def reset_chip(self) -> None:
        """A reset in the middle of a session (brown-out, nRESET glitch): registers to reset
        values, outputs zero, CONFIG mode, silent for ``boot_s``."""
        with self._lock:
            self._power_on()
        log.info("emulator: chip reset")

    def booting(self, now: float) -> bool:
        """Whether the chip is still silent after its last power-up or reset at ``now``."""
        with self._lock:
            return now < self._boot_until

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
        self._boot_until = self.clock() + self.boot_s
        self.stats["resets"] = self.stats.get("resets", 0) + 1
        if self.chip_cal is not None:
            self.chip_cal.reset()  # the chip forgets its calibration at power-off

    # ------------------------------------------------------------------ one transaction
    def transact(self, cmd: int, register: int, length: int, data: bytes, overrun: bool) -> bytes | None:
        """Execute one received frame at ``clock()``; returns the reply payload (``EE status``
        or ``BB length data``), or None when the frame reset the chip (no reply)."""
        with self._lock:
            forced = self.faults.forced.pop(0) if self.faults.forced else None
            now = self.clock()
            self._advance(now)
        if cmd not in (reg.CMD_READ, reg.CMD_WRITE):
            return bytes((reg.RESP_STATUS, reg.STATUS_WRONG_START_BYTE))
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
            return bytes((reg.RESP_STATUS, status))
        if cmd == reg.CMD_READ:
            self.stats["reads"] += 1
            with self._lock:
                out = self._read(register, length, now)
            return bytes((reg.RESP_READ_OK, length)) + out
        self.stats["writes"] += 1
        with self._lock:
            status = self._write(register, data, now)
        if status is None:       # reset: no reply (the kernel driver notes the same)
            return None
        return bytes((reg.RESP_STATUS, status))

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
        key = block_key(block)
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

    def _encode(self, s) -> bytes:
        """``encode_outputs`` of one sample under the current registers and mode."""
        return encode_outputs(s, units=self.p0[reg.UNIT_SEL], axis_config=self.p0[reg.AXIS_MAP_CONFIG],
                              axis_sign=self.p0[reg.AXIS_MAP_SIGN], mount_axis=self.mount_axis,
                              mode=self.mode)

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
