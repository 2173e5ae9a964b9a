"""The BNO055 driver over a UART (pyserial): open, close and the sample read of one chip.

The jobs it composes: ``link`` (validated, retried register access behind one lock),
``operations`` (reset, configuration, modes, offsets, axis map, self test) and ``burst`` (the
51-byte sample burst decoded). Every name imports from here as before.
"""

from __future__ import annotations

import logging
import threading
import time

import serial

from core.samples import ImuSample
from drivers.bno055 import registers as reg
from drivers.bno055.burst import decode_burst
from drivers.bno055.link import PORT_ERRORS, TIMEOUT_RETRIES, RegisterLinkMixin
from drivers.bno055.operations import ChipOperationsMixin, check_axis_remap
from drivers.bno055.registers import decode_calib_stat, encode_calib_stat
from drivers.errors import DeviceNotFound

log = logging.getLogger(__name__)


class BNO055(RegisterLinkMixin, ChipOperationsMixin):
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
                except PORT_ERRORS:
                    log.debug("closing %s failed", self.port_url, exc_info=True)
                self._port = None
            if self._pin is not None:
                self._pin.close()
                self._pin = None

    # ------------------------------------------------------------------ the sample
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
        return decode_burst(raw, time.monotonic_ns(), self._mode in reg.FUSION_MODES)


__all__ = ["BNO055", "TIMEOUT_RETRIES", "check_axis_remap", "decode_calib_stat", "encode_calib_stat"]
