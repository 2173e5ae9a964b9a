"""BNO055 register-level operations: reset, boot wait, configuration, modes, offsets, axis map, self test.

Built on the retried register access of ``link.RegisterLinkMixin``; each step names its
datasheet section.
"""

from __future__ import annotations

import logging
import time

from calibration_store.schema import axis_map_problem
from core.samples import CalibLevels
from drivers.bno055 import protocol
from drivers.bno055 import registers as reg
from drivers.bno055.errors import Bno055Error, CalibrationRejected
from drivers.bno055.link import PORT_ERRORS
from drivers.bno055.registers import decode_calib_stat
from drivers.errors import DeviceNotFound, DriverError, FramingError, ReplyTimeout

log = logging.getLogger(__name__)

_PROBE_TIMEOUT_S = 0.02     # CHIP_ID probes while the chip boots


def check_axis_remap(config: int, sign: int) -> None:
    """Raise ValueError unless ``config``/``sign`` are a valid AXIS_MAP_CONFIG/SIGN (datasheet 3.4)."""
    problem = axis_map_problem(config, sign)
    if problem is not None:
        raise ValueError(f"axis map {problem[0]} {problem[1]}")


class ChipOperationsMixin:
    """The set-up steps and register-level operations of ``drivers.bno055.driver.BNO055``.

    Uses the driver's register access (``read_registers``, ``write_registers``,
    ``_require_port``, ``_port_failed``), its ``_lock``, ``_mode``, ``_pin``, ``_cancel``,
    ``_broken``, ``reset_pin``, ``timeout``, ``boot_timeout_s``, ``external_crystal``,
    ``calibration_error`` and ``stats``.
    """

    # ------------------------------------------------------------------ set-up steps
    def _reset(self) -> None:
        if self.reset_pin is not None and self._pin is None:
            from drivers.bno055.gpio import ResetPin

            try:
                self._pin = ResetPin(self.reset_pin)
            except DeviceNotFound as e:
                log.warning("%s; resetting the BNO055 through SYS_TRIGGER instead", e)
                self.reset_pin = None
        if self._pin is not None:
            self._pin.pulse()
        else:
            try:
                self.set_mode(reg.MODE_CONFIG)
            except DriverError as e:
                log.info("BNO055 did not take CONFIG before reset (%s); resetting anyway", e)
            port = self._require_port()
            log.info("BNO055 reset through SYS_TRIGGER.RST_SYS")
            try:
                port.reset_input_buffer()
                protocol.send(port, protocol.encode_write(reg.SYS_TRIGGER, bytes([reg.TRIG_RST_SYS])))
            except PORT_ERRORS as e:
                raise self._port_failed(e) from e
        self._mode = reg.MODE_CONFIG
        time.sleep(0.02)   # the chip answers nothing from here until it has booted (~650 ms)

    def _wait_for_chip(self) -> None:
        """Poll CHIP_ID until it answers (boot takes 650 ms) and check it is 0xA0.

        Probes use a short timeout and no re-synchronisation: a booting chip drops whole frames,
        so there is nothing to wait out, and the first answer after boot is seen within ~20 ms.
        """
        port = self._require_port()
        deadline = time.monotonic() + self.boot_timeout_s
        frame = protocol.encode_read(reg.CHIP_ID, 1)
        last = "no reply"
        chip = None
        try:
            port.timeout = _PROBE_TIMEOUT_S
            while chip is None:
                self.stats["transactions"] += 1
                try:
                    port.reset_input_buffer()
                    protocol.send(port, frame)
                    reply = protocol.receive_read(port, 1)
                except (ReplyTimeout, FramingError) as e:
                    last = str(e)
                    reply = None
                except PORT_ERRORS as e:
                    raise self._port_failed(e) from e
                if isinstance(reply, bytes):
                    chip = reply[0]
                    break
                if isinstance(reply, int):
                    last = f"status 0x{reply:02X} {reg.status_name(reply)}"
                if time.monotonic() > deadline:
                    raise DeviceNotFound(f"no BNO055 answered on {self.port_url!r} within "
                                         f"{self.boot_timeout_s:.1f} s ({last})")
                if self._cancel.is_set():
                    raise DeviceNotFound(f"waiting for the BNO055 on {self.port_url!r} cancelled")
                time.sleep(0.005)
        finally:
            if self._broken is None:
                port.timeout = self.timeout
        if chip != reg.CHIP_ID_VALUE:
            raise DeviceNotFound(f"device on {self.port_url!r} has CHIP_ID 0x{chip:02X}, "
                                 f"not a BNO055 (0x{reg.CHIP_ID_VALUE:02X})")
        time.sleep(0.002)
        port.reset_input_buffer()

    def _still_configured(self, axis_remap: tuple[int, int] | None) -> bool:
        mode = self.read_registers(reg.OPR_MODE, 1)[0]
        if mode != reg.MODE_NDOF:
            return False
        if self.read_registers(reg.UNIT_SEL, 1)[0] != reg.UNIT_SEL_SI:
            return False
        if axis_remap is not None and tuple(self.read_registers(reg.AXIS_MAP_CONFIG, 2)) != tuple(axis_remap):
            return False
        return True

    def _configure(self, offsets: bytes | None, axis_remap: tuple[int, int] | None,
                   strict: bool = True) -> None:
        if self.read_registers(reg.OPR_MODE, 1)[0] == reg.MODE_CONFIG:
            self._mode = reg.MODE_CONFIG          # freshly booted: no 19 ms switch needed
        else:
            self.set_mode(reg.MODE_CONFIG, force=True)
        self.write_registers(reg.PAGE_ID, b"\x00")
        self.write_registers(reg.PWR_MODE, bytes([reg.PWR_NORMAL]))
        self.write_registers(reg.UNIT_SEL, bytes([reg.UNIT_SEL_SI]))
        if axis_remap is not None:
            self.write_registers(reg.AXIS_MAP_CONFIG, bytes(axis_remap))
        if offsets is not None:
            self.write_registers(reg.ACC_OFFSET_X_LSB, bytes(offsets))
        if self.external_crystal:
            self.write_registers(reg.SYS_TRIGGER, bytes([reg.TRIG_CLK_SEL]))
            self._wait_clock_settled()
        # read back what must stick; write again (twice at most) if the chip dropped it
        self.calibration_error = None
        for _ in range(2):
            bad = []
            if axis_remap is not None and self.read_registers(reg.AXIS_MAP_CONFIG, 2) != bytes(axis_remap):
                bad.append((reg.AXIS_MAP_CONFIG, bytes(axis_remap)))
            if offsets is not None and self.get_offsets() != bytes(offsets):
                bad.append((reg.ACC_OFFSET_X_LSB, bytes(offsets)))
            if not bad:
                break
            for r, data in bad:
                log.warning("BNO055 register 0x%02X did not read back; writing it again", r)
                self.write_registers(r, data)
        else:
            r, data = bad[0]
            back = self.read_registers(r, len(data))
            msg = f"wrote {data.hex(' ')} but the chip kept {back.hex(' ')}"
            if strict:
                raise CalibrationRejected(r, None, msg)
            log.warning("BNO055 register 0x%02X: %s; going on with what the chip kept", r, msg)
            self.calibration_error = f"register 0x{r:02X}: {msg}"
        self.set_mode(reg.MODE_NDOF)

    def _wait_fusion_output(self, limit_s: float = 1.0) -> None:
        """Wait until the fusion puts out a quaternion (so a zero one later means a reset)."""
        deadline = time.monotonic() + limit_s
        while not any(self.read_registers(reg.QUA_DATA_W_LSB, 8)):
            if time.monotonic() > deadline:
                log.warning("BNO055 fusion output still zero %.1f s after NDOF", limit_s)
                return
            time.sleep(0.005)

    def _wait_clock_settled(self, limit_s: float = 1.0) -> None:
        deadline = time.monotonic() + limit_s
        while self.read_registers(reg.SYS_CLK_STATUS, 1)[0] & reg.CLK_STATUS_BUSY:
            if time.monotonic() > deadline:
                raise Bno055Error(reg.SYS_CLK_STATUS, None, f"clock source still switching after {limit_s} s")
            time.sleep(0.005)

    # ------------------------------------------------------------------ public operations
    def set_mode(self, mode: int, *, force: bool = False) -> None:
        """Write OPR_MODE and wait the switching time (19 ms to CONFIG, 7 ms from it; datasheet 3.3);
        into a fusion mode, also until the first fused output is there."""
        if mode not in reg.VALID_MODES:
            raise ValueError(f"operation mode 0x{mode:02X} is not one of datasheet table 3-5")
        with self._lock:
            if mode == self._mode and not force:
                return
            self.write_registers(reg.OPR_MODE, bytes([mode]))
            time.sleep(reg.ANY_TO_CONFIG_S if mode == reg.MODE_CONFIG else reg.CONFIG_TO_ANY_S)
            self._mode = mode
            if mode in reg.FUSION_MODES:
                self._wait_fusion_output()

    def calibration_levels(self) -> CalibLevels:
        """CALIB_STAT as levels 0..3 (datasheet 4.3.54)."""
        return decode_calib_stat(self.read_registers(reg.CALIB_STAT, 1)[0])

    def get_offsets(self) -> bytes:
        """The 22 calibration bytes, registers 0x55..0x6A (readable in any mode)."""
        return self.read_registers(reg.ACC_OFFSET_X_LSB, reg.N_OFFSETS)

    def set_offsets(self, data: bytes) -> None:
        """Write the 22 calibration bytes in CONFIG (datasheet 3.11.4), check them, restore the mode."""
        data = bytes(data)
        if len(data) != reg.N_OFFSETS:
            raise ValueError(f"offsets must be {reg.N_OFFSETS} bytes, got {len(data)}")
        self._write_in_config(reg.ACC_OFFSET_X_LSB, data)

    def set_axis_remap(self, config: int, sign: int) -> None:
        """Write AXIS_MAP_CONFIG/SIGN in CONFIG (datasheet 3.4), check them, restore the mode."""
        check_axis_remap(config, sign)
        self._write_in_config(reg.AXIS_MAP_CONFIG, bytes((config, sign)))

    def _write_in_config(self, register: int, data: bytes) -> None:
        with self._lock:
            previous = self._mode
            self.set_mode(reg.MODE_CONFIG)
            try:
                self.write_registers(register, data)
                back = self.read_registers(register, len(data))
                if back != data:
                    raise CalibrationRejected(register, None, f"wrote {data.hex(' ')} but the chip kept "
                                              f"{back.hex(' ')}")
            finally:
                self.set_mode(previous)

    def self_test(self, limit_s: float = 1.0) -> dict:
        """Run the built-in self test (SYS_TRIGGER bit 0, in CONFIG; datasheet 3.9.2).

        Returns
        -------
        dict
            ``st_result`` (ST_RESULT byte), ``acc``/``mag``/``gyr``/``mcu`` (bool, passed),
            ``passed`` (all four), ``sys_err`` and its name.
        """
        with self._lock:
            previous = self._mode
            self.set_mode(reg.MODE_CONFIG)
            try:
                trig = reg.TRIG_SELF_TEST | (reg.TRIG_CLK_SEL if self.external_crystal else 0)
                self.write_registers(reg.SYS_TRIGGER, bytes([trig]))
                deadline = time.monotonic() + limit_s
                time.sleep(0.01)
                while self.read_registers(reg.SYS_STATUS, 1)[0] == reg.SYS_STATUS_SELF_TEST:
                    if time.monotonic() > deadline:
                        raise Bno055Error(reg.SYS_STATUS, None, f"self test still running after {limit_s} s")
                    time.sleep(0.02)
                st = self.read_registers(reg.ST_RESULT, 1)[0]
                err = self.read_registers(reg.SYS_ERR, 1)[0]
            finally:
                self.set_mode(previous)
        return {"st_result": st, "acc": bool(st & reg.ST_ACC), "mag": bool(st & reg.ST_MAG),
                "gyr": bool(st & reg.ST_GYR), "mcu": bool(st & reg.ST_MCU),
                "passed": (st & reg.ST_ALL_PASSED) == reg.ST_ALL_PASSED,
                "sys_err": err, "sys_err_name": reg.SYS_ERR_NAMES.get(err, "unknown")}

    def system_status(self) -> dict:
        """SYS_STATUS, SYS_ERR, ST_RESULT, clock and mode (datasheet 4.3.55 .. 4.3.61), named."""
        st, _int_sta, clk, status, err = self.read_registers(reg.ST_RESULT, 5)
        mode = self.read_registers(reg.OPR_MODE, 1)[0]
        return {"sys_status": status, "sys_status_name": reg.SYS_STATUS_NAMES.get(status, "unknown"),
                "sys_err": err, "sys_err_name": reg.SYS_ERR_NAMES.get(err, "unknown"),
                "self_test": st, "clock_busy": bool(clk & reg.CLK_STATUS_BUSY), "mode": mode}

