"""The exceptions every driver raises (drivers raise, they never exit)."""

from __future__ import annotations

from core.errors import SeaposeError


class DriverError(SeaposeError):
    """Base of every error a sensor driver raises."""


class TransportError(DriverError):
    """The link failed: the port is gone, a reply timed out, or a frame was garbled past the retries."""


class BusOverRun(TransportError):
    """The BNO055 kept answering 0x07 BUS_OVER_RUN_ERROR after every retry (datasheet 4.7)."""

    def __init__(self, register: int, attempts: int):
        super().__init__(f"BNO055 register 0x{register:02X}: status 0x07 BUS_OVER_RUN_ERROR "
                         f"after {attempts} attempts")
        self.register = register
        self.status = 0x07
        self.attempts = attempts


class DeviceNotFound(DriverError):
    """No device at the port, or the device there is not what was expected (e.g. CHIP_ID != 0xA0)."""


class Bno055Error(DriverError):
    """The BNO055 refused a request: names the register and the status code the chip replied.

    Attributes
    ----------
    register : int
        Register address of the request (page as selected when it was sent).
    status : int or None
        The chip's status byte (datasheet 4.7, table "UART response status"), None when the
        problem is not a status reply (e.g. a value that did not read back).
    """

    def __init__(self, register: int, status: int | None, message: str):
        from drivers.bno055.registers import status_name

        what = f" status 0x{status:02X} {status_name(status)}:" if status is not None else ""
        super().__init__(f"BNO055 register 0x{register:02X}:{what} {message}")
        self.register = register
        self.status = status


class ChipReset(Bno055Error):
    """The chip left its fusion mode by itself (it was reset or lost power): it must be set up again."""


class ReplyTimeout(TransportError):
    """No (complete) reply arrived within the timeout."""


class FramingError(TransportError):
    """A reply arrived but is malformed: wrong start byte, wrong length, or cut short.

    Attributes
    ----------
    received : bytes
        What arrived, for the log.
    """

    def __init__(self, message: str, received: bytes = b""):
        super().__init__(f"{message} (received {received.hex(' ') or 'nothing'})")
        self.received = received


class CalibrationRejected(Bno055Error):
    """Offsets or an axis map written into the chip did not read back (e.g. a value out of the
    datasheet's range, which the chip does not store)."""
