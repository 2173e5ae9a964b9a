"""The emulator's fault switches: what can go wrong on the chip and on the wire.

One dataclass shared by the chip model (``overrun_rate``, ``forced``), the pty transport
(``garbage_rate``, ``drop_rate``, ``jitter_s``) and the process proxy, which sends it to its
child as a dict of these fields.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

log = logging.getLogger(__name__)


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
