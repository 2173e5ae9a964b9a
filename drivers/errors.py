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
