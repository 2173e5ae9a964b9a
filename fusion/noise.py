"""IMU noise model of the EKF (BNO055 datasheet figures), in one frozen dataclass."""

from __future__ import annotations

import logging
import math
from dataclasses import asdict, dataclass

from core.units import GRAVITY_M_S2

log = logging.getLogger(__name__)

_G = GRAVITY_M_S2
_DEG = math.pi / 180.0


@dataclass(frozen=True)
class ImuNoise:
    """Continuous-time IMU noise densities and bias random walks.

    Defaults are the BNO055 datasheet figures (section 1.2, "Accelerometer" and
    "Gyroscope" noise densities) and modest bias random walks; override them from
    config when a unit measures differently (an Allan variance plot gives all four).

    Attributes
    ----------
    accel_noise_density : float
        White noise of the specific force, m/s^2/sqrt(Hz) (datasheet 150 ug/sqrt(Hz)).
    gyro_noise_density : float
        White noise of the angular rate, rad/s/sqrt(Hz) (datasheet 0.014 deg/s/sqrt(Hz)).
    accel_bias_random_walk : float
        Accelerometer bias random walk, m/s^3/sqrt(Hz).
    gyro_bias_random_walk : float
        Gyroscope bias random walk, rad/s^2/sqrt(Hz).
    accel_bias_prior : float
        1-sigma of the accelerometer bias at start, m/s^2 (datasheet zero-g offset +-80 mg
        before calibration; a calibrated unit is far better).
    gyro_bias_prior : float
        1-sigma of the gyroscope bias at start, rad/s (datasheet zero-rate offset +-1 deg/s
        before calibration).
    gravity : float
        Magnitude of gravity, m/s^2.
    gyro_scale_noise : float
        Rate-proportional white noise, (rad/s/sqrt(Hz)) per (rad/s) of rate: the gyroscope's
        scale-factor and cross-axis errors (datasheet sensitivity tolerance and cross-axis
        sensitivity, of the order of 1 %), which no bias state follows through a turn.
    accel_scale_noise : float
        The same for the accelerometer, per (m/s^2) of acceleration beyond gravity.
    accel_turn_walk : float
        Those errors acting on gravity: a bias while the attitude holds, which moves as the IMU
        turns. The accelerometer bias walks by this fraction of gravity per sqrt(radian)
        turned. Off (0) by default: the gain states below estimate those errors instead.
    accel_gain_prior : float
        1-sigma at start of each of the nine terms of the accelerometer's sensitivity
        correction ``K`` (scale factors on the diagonal, cross-axis terms off it); 0 keeps ``K``
        at zero (the gain states are then inert).
    accel_gain_random_walk : float
        Their random walk, 1/sqrt(s) (sensitivity drifts with temperature).
    gyro_gain_prior, gyro_gain_random_walk : float
        The same for the gyroscope's sensitivity correction ``G`` (its errors tilt the attitude by
        a fraction of every turn, and a tilt turns gravity into acceleration while coasting).

    References
    ----------
    Bosch Sensortec, BNO055 datasheet BST-BNO055-DS000, table 1-2 / 1-3.
    """

    accel_noise_density: float = 150e-6 * _G  # m/s^2/sqrt(Hz)
    gyro_noise_density: float = 0.014 * _DEG  # rad/s/sqrt(Hz)
    # The bias walks and the scale terms cover what a real BNO055 does beyond white noise and a
    # slow bias (datasheet temperature drifts, 1 % sensitivity tolerance and cross-axis terms):
    # with the simulator's errors alone (2e-4, 2e-5, no scale terms) the filter was consistent on
    # its own simulator and 4-5x overconfident on a datasheet BNO055 (NEES 19 on the turbid run).
    accel_bias_random_walk: float = 1.0e-3  # m/s^3/sqrt(Hz)
    gyro_bias_random_walk: float = 1.0e-4  # rad/s^2/sqrt(Hz)
    accel_bias_prior: float = 0.05  # m/s^2
    gyro_bias_prior: float = 0.2 * _DEG  # rad/s
    gravity: float = _G  # m/s^2
    # With the gain states the filter also learns G; the rate-proportional noise stays at 1 %: at
    # 0.3 % the live stress bench (jittered IMU stamps, gaps) read NEES 5.5 with 6 % of frames
    # beyond 3 sigma, at 1 % NEES 2.0 and 0.4 %.
    gyro_scale_noise: float = 0.01  # (rad/s/sqrt(Hz)) / (rad/s)
    accel_scale_noise: float = 0.01  # (m/s^2/sqrt(Hz)) / (m/s^2)
    accel_turn_walk: float = 0.0  # (m/s^2 / sqrt(rad)) / (m/s^2)
    accel_gain_prior: float = 0.015
    accel_gain_random_walk: float = 1e-4  # 1/sqrt(s)
    gyro_gain_prior: float = 0.01
    gyro_gain_random_walk: float = 1e-4  # 1/sqrt(s)

    def __post_init__(self) -> None:
        for name, value in asdict(self).items():
            zero_ok = name in ("gyro_scale_noise", "accel_scale_noise", "accel_turn_walk", "accel_gain_prior",
                               "accel_gain_random_walk", "gyro_gain_prior", "gyro_gain_random_walk")
            if not (isinstance(value, int | float) and math.isfinite(value) and (value > 0 or
                                                                               (zero_ok and value == 0))):
                raise ValueError(f"ImuNoise.{name} must be a finite number > 0, got {value!r}")

    def to_dict(self) -> dict:
        return {k: float(v) for k, v in asdict(self).items()}

    def log_summary(self) -> None:
        """Log the figures in force (SI units)."""
        log.info("IMU noise: %s", ", ".join(f"{k}={v:.3g}" for k, v in self.to_dict().items()))
