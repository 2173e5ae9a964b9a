"""Physical constants in SI units, each written once for the simulator, the filter and the wizards."""

from __future__ import annotations

# Standard gravity (m/s^2, CGPM 1901): the simulated world's g and the filter's gravity model.
GRAVITY_M_S2 = 9.80665
