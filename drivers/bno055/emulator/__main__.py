"""``python -m drivers.bno055.emulator``: the child process of ``EmulatorProcess``."""

from __future__ import annotations

import logging
import sys

from drivers.bno055.emulator.proxy import child_main

log = logging.getLogger(__name__)

if __name__ == "__main__":
    sys.exit(child_main())
