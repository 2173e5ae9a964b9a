"""BNO055 register access over the UART: one lock, every reply validated, what is transient retried.

Each reply is validated (start byte, length, status). What is transient is retried with
re-synchronisation: status 0x07 BUS_OVER_RUN_ERROR and the read/write failures 0x02/0x03 at
once; a timeout, a garbled or lost frame, 0x06 WRONG_START_BYTE and 0x0A
RECEIVE_CHARACTER_TIMEOUT after flushing and waiting out the chip's 30 ms character timeout.
What is not transient (0x04, 0x05, 0x08, 0x09) raises ``Bno055Error`` at once, naming the
register and the status. The framing itself is ``protocol``'s.
"""

from __future__ import annotations

import logging
import termios
import time

import serial

from drivers.bno055 import protocol
from drivers.bno055 import registers as reg
from drivers.bno055.errors import Bno055Error
from drivers.errors import BusOverRun, DriverError, FramingError, ReplyTimeout, TransportError

log = logging.getLogger(__name__)

# termios.error is no OSError: pyserial's flush raises it when the device has vanished
PORT_ERRORS = (serial.SerialException, OSError, termios.error)

TIMEOUT_RETRIES = 2         # a chip that answers nothing is not going to answer the 6th time
_RESYNC_WAIT_S = 0.040      # > the chip's 30 ms character timeout (4.7), as the kernel driver does
_TRANSIENT_STATUS = {reg.STATUS_BUS_OVER_RUN_ERROR, reg.STATUS_READ_FAIL, reg.STATUS_WRITE_FAIL}
_RESYNC_STATUS = {reg.STATUS_WRONG_START_BYTE, reg.STATUS_RECEIVE_CHARACTER_TIMEOUT}
# The statuses each kind of request can get (4.7); anything else is line noise or a stale reply,
# so we are out of step with the chip: re-synchronise and retry rather than believe it.
_READ_STATUSES = frozenset({0x02, 0x04, 0x06, 0x07, 0x08, 0x09, 0x0A})
_WRITE_STATUSES = frozenset({0x01, 0x03, 0x04, 0x05, 0x06, 0x07, 0x08, 0x09, 0x0A})


class RegisterLinkMixin:
    """The register access of ``drivers.bno055.driver.BNO055``.

    Uses the driver's ``_lock``, ``_port`` (None while closed), ``_broken`` (why the port
    failed), ``port_url``, ``retries``, ``tx_chunk``/``tx_gap_s``, ``stats`` and
    ``last_request_ns``.
    """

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
                except PORT_ERRORS as e:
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
        except PORT_ERRORS as e:
            raise self._port_failed(e) from e
