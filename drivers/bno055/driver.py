"""The BNO055 driver over a UART (pyserial): validated, retried register access and the sample read.

Every UART access goes through one lock. Each reply is validated (start byte, length, status).
What is transient is retried with re-synchronisation: status 0x07 BUS_OVER_RUN_ERROR and the
read/write failures 0x02/0x03 at once; a timeout, a garbled or lost frame, 0x06 WRONG_START_BYTE
and 0x0A RECEIVE_CHARACTER_TIMEOUT after flushing and waiting out the chip's 30 ms character
timeout. What is not transient (0x04, 0x05, 0x08, 0x09) raises ``Bno055Error`` at once, naming the
register and the status.
"""

from __future__ import annotations

import logging
import struct
import termios
import threading
import time

import numpy as np
import serial

from calibration_store.schema import axis_map_problem
from core.samples import CalibLevels, ImuSample
from drivers.bno055 import protocol
from drivers.bno055 import registers as reg
from drivers.bno055.errors import Bno055Error, CalibrationRejected, ChipReset
from drivers.bno055.registers import decode_calib_stat, encode_calib_stat
from drivers.errors import BusOverRun, DeviceNotFound, DriverError, FramingError, ReplyTimeout, TransportError

log = logging.getLogger(__name__)

# termios.error is no OSError: pyserial's flush raises it when the device has vanished
_PORT_ERRORS = (serial.SerialException, OSError, termios.error)

_BURST = struct.Struct("<3h3h3h3h4h3h3hb6B")   # 0x08..0x3A, 51 bytes
assert _BURST.size == reg.BURST_LEN

_PROBE_TIMEOUT_S = 0.02     # CHIP_ID probes while the chip boots
TIMEOUT_RETRIES = 2         # a chip that answers nothing is not going to answer the 6th time
_RESYNC_WAIT_S = 0.040      # > the chip's 30 ms character timeout (4.7), as the kernel driver does
_TRANSIENT_STATUS = {reg.STATUS_BUS_OVER_RUN_ERROR, reg.STATUS_READ_FAIL, reg.STATUS_WRITE_FAIL}
_RESYNC_STATUS = {reg.STATUS_WRONG_START_BYTE, reg.STATUS_RECEIVE_CHARACTER_TIMEOUT}
# The statuses each kind of request can get (4.7); anything else is line noise or a stale reply,
# so we are out of step with the chip: re-synchronise and retry rather than believe it.
_READ_STATUSES = frozenset({0x02, 0x04, 0x06, 0x07, 0x08, 0x09, 0x0A})
_WRITE_STATUSES = frozenset({0x01, 0x03, 0x04, 0x05, 0x06, 0x07, 0x08, 0x09, 0x0A})


def check_axis_remap(config: int, sign: int) -> None:
    """Raise ValueError unless ``config``/``sign`` are a valid AXIS_MAP_CONFIG/SIGN (datasheet 3.4)."""
    problem = axis_map_problem(config, sign)
    if problem is not None:
        raise ValueError(f"axis map {problem[0]} {problem[1]}")


class BNO055:
    """A BNO055 on a serial port, in NDOF fusion mode once opened.

    Parameters
    ----------
    port : str
        Anything ``serial.serial_for_url`` opens: ``/dev/serial0``, a pty, ``loop://``.
    baudrate : int
        115200 on the chip (datasheet 4.7); other values only for emulators.
    reset_pin : int or None
        BCM GPIO wired to nRESET (GPIO18 on the seapose rig); None, or a pin that cannot be
        claimed (no gpiozero, no GPIO: logged once), resets through SYS_TRIGGER.
    timeout : float
        Seconds to wait for each part of a reply (the 51-byte burst takes 4.6 ms on the wire;
        the slack absorbs a host that was not scheduled for a while).
    retries : int
        Extra attempts for a transient failure before raising; a silent chip (no reply at all)
        gets at most ``TIMEOUT_RETRIES`` of them, so it is reported within ~0.5 s.
    external_crystal : bool
        Select the board's 32.768 kHz crystal (SYS_TRIGGER.CLK_SEL), as the Adafruit board has.
    boot_timeout_s : float
        How long to wait for the chip to answer after a reset (power-on takes 650 ms).
    tx_chunk, tx_gap_s : int, float
        Write payloads go out ``tx_chunk`` bytes at a time, ``tx_gap_s`` apart, so a 22-byte
        offsets write does not overrun the chip's receiver.

    Attributes
    ----------
    stats : dict
        Counters: transactions, retries, overrun, timeouts, framing, status_errors, resyncs.
    """

    def __init__(self, port: str, baudrate: int = reg.UART_BAUD, reset_pin: int | None = None,
                 timeout: float = 0.1, *, retries: int = 5, external_crystal: bool = True,
                 boot_timeout_s: float = 2.0, tx_chunk: int = 4, tx_gap_s: float = 0.002):
        self.port_url = port
        self.baudrate = int(baudrate)
        self.reset_pin = reset_pin
        self.timeout = float(timeout)
        self.retries = int(retries)
        self.external_crystal = bool(external_crystal)
        self.boot_timeout_s = float(boot_timeout_s)
        self.tx_chunk = int(tx_chunk)
        self.tx_gap_s = float(tx_gap_s)
        self._lock = threading.RLock()
        self._port: serial.SerialBase | None = None
        self._broken: str | None = None
        self._mode = reg.MODE_CONFIG
        self._pin = None
        self._cancel = threading.Event()
        self.calibration_error: str | None = None
        # when the latest request (the last attempt, after retries) went out: the earliest the chip
        # can have latched what it answers (chip_clock)
        self.last_request_ns: int | None = None
        self.stats = {"transactions": 0, "retries": 0, "overrun": 0, "timeouts": 0, "framing": 0,
                      "status_errors": 0, "resyncs": 0}

    # ------------------------------------------------------------------ life cycle
    def __enter__(self) -> BNO055:
        self.open()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def is_open(self) -> bool:
        return self._port is not None

    def cancel(self) -> None:
        """Make a blocked ``open`` (waiting for the chip to boot) give up soon; from any thread.
        The next ``open`` clears it."""
        self._cancel.set()

    @property
    def link_failed(self) -> bool:
        """True once the port itself failed (unplugged): only closing and reopening helps."""
        return self._broken is not None

    def open(self, *, reset: bool = True, offsets: bytes | None = None,
             axis_remap: tuple[int, int] | None = None, strict: bool = True) -> bool:
        """Open the port and bring the chip to NDOF; True when it (re)wrote the configuration.

        The order keeps restored offsets (datasheet 3.11.4 "reuse of calibration profile"):
        reset -> CONFIG -> page 0, normal power, SI units -> axis remap -> offsets -> clock
        source (after the offsets: a clock-source write before them made them not take effect,
        adafruit/Adafruit_BNO055#28) -> read back and check -> NDOF, where the chip's own
        calibration continues from the restored profile.

        Parameters
        ----------
        reset : bool
            Reset the chip first (through ``reset_pin`` when given, else SYS_TRIGGER.RST_SYS).
            ``False`` (a reconnect) keeps a chip that is still in NDOF with our units and axis
            map as it is, with the calibration it has learnt since; otherwise sets it up again.
        offsets : bytes or None
            22 bytes for registers 0x55..0x6A.
        axis_remap : (config, sign) or None
            AXIS_MAP_CONFIG, AXIS_MAP_SIGN.
        strict : bool
            True: offsets or axis map that do not read back (after one more write) raise
            ``CalibrationRejected``. False: log it, keep what the chip took, set
            ``calibration_error`` and go on to NDOF.

        Raises
        ------
        DeviceNotFound
            The port does not open or the chip does not answer with CHIP_ID 0xA0.
        DriverError
            Anything else that failed past the retries.
        """
        if offsets is not None and len(bytes(offsets)) != reg.N_OFFSETS:
            raise ValueError(f"offsets must be {reg.N_OFFSETS} bytes, got {len(bytes(offsets))}")
        if axis_remap is not None:
            check_axis_remap(*axis_remap)
        with self._lock:
            self.close()
            self._cancel.clear()
            try:
                self._port = serial.serial_for_url(self.port_url, baudrate=self.baudrate,
                                                   timeout=self.timeout, write_timeout=0.5)
            except (serial.SerialException, OSError, ValueError) as e:
                raise DeviceNotFound(f"cannot open BNO055 port {self.port_url!r}: {e}") from e
            self._broken = None
            try:
                if reset:
                    self._reset()
                self._wait_for_chip()
                if not reset and self._still_configured(axis_remap):
                    log.info("BNO055 on %s still in NDOF: resuming without reconfiguring", self.port_url)
                    self._mode = reg.MODE_NDOF
                    return False
                self._configure(offsets, axis_remap, strict)
            except BaseException:
                self.close()
                raise
            log.info("BNO055 on %s ready (NDOF)", self.port_url)
            return True

    def close(self) -> None:
        """Close the port (the chip keeps running). Safe to call twice."""
        with self._lock:
            if self._port is not None:
                try:
                    self._port.close()
                except _PORT_ERRORS:
                    log.debug("closing %s failed", self.port_url, exc_info=True)
                self._port = None
            if self._pin is not None:
                self._pin.close()
                self._pin = None

    # ------------------------------------------------------------------ register access
    def read_registers(self, register: int, length: int) -> bytes:
        """Read ``length`` (1..128) bytes from ``register`` (page 0). Retries what is transient."""
        return self._transact(protocol.encode_read(register, length), register, length)

    def write_registers(self, register: int, data: bytes) -> None:
        """Write ``data`` (1..128 bytes) from ``register`` on. Retries what is transient."""
        self._transact(protocol.encode_write(register, data), register, None)

    def _transact(self, frame: bytes, register: int, read_len: int | None,
                  retries: int | None = None) -> bytes:
        attempts = 1 + (self.retries if retries is None else retries)
        with self._lock:
            port = self._require_port()
            last_status: int | None = None
            last_exc: DriverError | None = None
            silent = 0
            for attempt in range(attempts):
                if attempt:
                    self.stats["retries"] += 1
                self.stats["transactions"] += 1
                try:
                    port.reset_input_buffer()
                    self.last_request_ns = time.monotonic_ns()
                    protocol.send(port, frame, chunk=self.tx_chunk, gap_s=self.tx_gap_s)
                    if read_len is None:
                        status = protocol.receive_status(port)
                        if status == reg.STATUS_WRITE_SUCCESS:
                            return b""
                    else:
                        reply = protocol.receive_read(port, read_len)
                        if isinstance(reply, bytes):
                            return reply
                        status = reply
                except ReplyTimeout as e:
                    self.stats["timeouts"] += 1
                    last_exc, last_status = e, None
                    silent += 1
                    self._resync(port)
                    if silent > TIMEOUT_RETRIES:
                        attempts = attempt + 1
                        break
                    continue
                except FramingError as e:
                    self.stats["framing"] += 1
                    last_exc, last_status = e, None
                    self._resync(port)
                    continue
                except _PORT_ERRORS as e:
                    raise self._port_failed(e) from e
                last_status, last_exc = status, None
                expected = _READ_STATUSES if read_len is not None else _WRITE_STATUSES
                if status not in expected:
                    self.stats["framing"] += 1
                    last_status = None
                    last_exc = FramingError(f"status 0x{status:02X} {reg.status_name(status)} cannot "
                                            f"answer a {'read' if read_len else 'write'}",
                                            bytes((reg.RESP_STATUS, status)))
                    self._resync(port)
                elif status == reg.STATUS_BUS_OVER_RUN_ERROR:
                    self.stats["overrun"] += 1
                    time.sleep(0.001 * attempt)
                elif status in _TRANSIENT_STATUS:
                    self.stats["status_errors"] += 1
                elif status in _RESYNC_STATUS:
                    self.stats["status_errors"] += 1
                    self._resync(port)
                else:
                    self.stats["status_errors"] += 1
                    raise Bno055Error(register, status, "request refused")
                log.debug("BNO055 reg 0x%02X: status 0x%02X, retrying", register, status)
                silent = 0
            if last_status == reg.STATUS_BUS_OVER_RUN_ERROR:
                raise BusOverRun(register, attempts)
            if last_status is not None:
                raise Bno055Error(register, last_status, f"still failing after {attempts} attempts")
            raise type(last_exc)(f"BNO055 register 0x{register:02X}: {last_exc} "
                                 f"(after {attempts} attempts)") from last_exc

    def _port_failed(self, e: BaseException) -> TransportError:
        """The serial port itself failed (unplugged, closed under us): mark the link broken (reopen
        to use it again) and say so."""
        self._broken = str(e)
        return TransportError(f"BNO055 port {self.port_url!r} failed: {e}")

    def _require_port(self) -> serial.SerialBase:
        if self._port is None:
            raise TransportError(f"BNO055 port {self.port_url!r} is not open")
        if self._broken is not None:
            raise TransportError(f"BNO055 port {self.port_url!r} failed earlier ({self._broken}); reopen")
        return self._port

    def _resync(self, port: serial.SerialBase) -> None:
        """Drop what is in flight and let the chip's 30 ms character timeout end its frame."""
        self.stats["resyncs"] += 1
        try:
            port.reset_input_buffer()
            time.sleep(_RESYNC_WAIT_S)
            port.reset_input_buffer()
        except _PORT_ERRORS as e:
            raise self._port_failed(e) from e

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
            except _PORT_ERRORS as e:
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
                except _PORT_ERRORS as e:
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

    def read_sample(self) -> ImuSample:
        """One IMU sample, every ``/imu`` field, from one 51-byte burst (0x08..0x3A).

        ``t_ns`` is the monotonic time at which the reply had fully arrived.

        Raises
        ------
        ChipReset
            The fusion output is all zero, as in CONFIG, where a reset or power loss leaves the
            chip: it must be opened again.
        Bno055Error
            SYS_STATUS reports a system error (SYS_ERR named).
        TransportError
            The link failed past the retries.
        """
        raw = self.read_registers(reg.BURST_START, reg.BURST_LEN)
        t_ns = time.monotonic_ns()
        v = _BURST.unpack(raw)
        sys_status, sys_err = v[27], v[28]
        if sys_status == reg.SYS_STATUS_ERROR:
            raise Bno055Error(reg.SYS_STATUS, None, f"system error, SYS_ERR 0x{sys_err:02X} "
                              f"{reg.SYS_ERR_NAMES.get(sys_err, 'unknown')}")
        if self._mode in reg.FUSION_MODES and not any(v[12:16]):
            # CONFIG (where a reset leaves the chip) zeroes every output; a fused quaternion is
            # never all zero. (SYS_STATUS alone is not trusted: firmware 0x0311 is reported to
            # show odd values while calibrating.)
            raise ChipReset(reg.SYS_STATUS, None, f"fusion output is all zero (SYS_STATUS {sys_status} "
                            f"{reg.SYS_STATUS_NAMES.get(sys_status, 'unknown')}): the chip was reset")
        accel = np.array(v[0:3], float) / reg.ACC_LSB_PER_MS2
        mag = np.array(v[3:6], float) / reg.MAG_LSB_PER_UT
        gyro = np.array(v[6:9], float) / reg.GYR_LSB_PER_DPS * reg.DEG
        q = np.array(v[12:16], float) / reg.QUA_LSB
        n = float(np.linalg.norm(q))
        q = q / n if n > 0.5 else np.array([1.0, 0.0, 0.0, 0.0])
        lin = np.array(v[16:19], float) / reg.LIA_LSB_PER_MS2
        grav = np.array(v[19:22], float) / reg.GRV_LSB_PER_MS2
        return ImuSample(t_ns=t_ns, accel=accel, gyro=gyro, mag=mag, quat_wxyz=q, gravity=grav,
                         lin_accel=lin, temp_c=float(v[22]) / reg.TEMP_LSB_PER_C,
                         calib=decode_calib_stat(v[23]))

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


__all__ = ["BNO055", "check_axis_remap", "decode_calib_stat", "encode_calib_stat"]
