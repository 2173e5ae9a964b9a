"""A BNO055 that speaks the UART protocol on a pseudo-terminal, with switchable faults.

One job a module:

- ``outputs``: what the chip senses (a motion source) and how a sample becomes its output
  registers (units, axis remap, LSB scales); ``sample_key`` names a decoded sample.
- ``faults``: the fault switches (``Faults``).
- ``chip``: ``Bno055Chip``, the register map and its time-dependent semantics (modes, reset,
  self test, clock switch, the chip's own calibration), one decoded frame at a time, on an
  injectable ``clock``.
- ``pty_transport``: ``Bno055Emulator``, the chip behind a pty (frame parsing, the character
  timeout, reply pacing at the baud rate, line faults, stall, unplug and replug).
- ``proxy``: ``EmulatorProcess``, the emulator in its own process, and the child's main loop
  (``python -m drivers.bno055.emulator``).

What is modelled from the datasheet, from reports, or chosen here is listed in each module's
docstring.
"""

from __future__ import annotations

import logging

from drivers.bno055.emulator.chip import Bno055Chip, Clock
from drivers.bno055.emulator.faults import Faults
from drivers.bno055.emulator.outputs import Motion, remap_matrix, sample_key, static_motion
from drivers.bno055.emulator.proxy import EmulatorProcess, child_main
from drivers.bno055.emulator.pty_transport import Bno055Emulator

log = logging.getLogger(__name__)

__all__ = ["Bno055Chip", "Bno055Emulator", "Clock", "EmulatorProcess", "Faults", "Motion", "child_main",
           "remap_matrix", "sample_key", "static_motion"]
