"""The errors only the BNO055 raises: the chip refused a request, reset itself, or dropped a value."""

from __future__ import annotations

from drivers.bno055.registers import status_name
from drivers.errors import DriverError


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
        what = f" status 0x{status:02X} {status_name(status)}:" if status is not None else ""
        super().__init__(f"BNO055 register 0x{register:02X}:{what} {message}")
        self.register = register
        self.status = status


class ChipReset(Bno055Error):
    """The chip left its fusion mode by itself (it was reset or lost power): it must be set up again."""


class CalibrationRejected(Bno055Error):
    """Offsets or an axis map written into the chip did not read back (e.g. a value out of the
    datasheet's range, which the chip does not store)."""
