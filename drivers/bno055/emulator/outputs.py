"""The emulated BNO055's sensor outputs: what the chip senses and how it lands in its registers.

A motion source (``t_ns -> ImuSample``) stands for the world and the fusion; this module turns
one sample into the output block 0x08..0x35 under UNIT_SEL, the axis map (3.4) and the
operating mode, quantised to the LSB scales of 3.6.4/3.6.5, and names a sample by the register
values that identify it (``sample_key``), so stamping tests can ask when the chip made it.

Not checkable without a chip, so chosen here: the Euler angle convention; the fusion itself
(the motion source supplies the fused quaternion and gravity).
"""

from __future__ import annotations

import logging
import math
import struct
from collections.abc import Callable

import numpy as np

from core.geometry import quat_to_rotmat, rotmat_to_quat
from core.samples import CalibLevels, ImuSample
from drivers.bno055 import registers as reg

log = logging.getLogger(__name__)

Motion = Callable[[int], ImuSample]

# the output block 0x08..0x35: 22 int16 vectors, the temperature, CALIB_STAT
OUTPUT_BLOCK = "<22hbB"


def remap_matrix(config: int, sign: int) -> np.ndarray:
    """(3, 3) signed permutation of AXIS_MAP_CONFIG/SIGN: ``v_out = M @ v_sensor`` (datasheet 3.4)."""
    M = np.zeros((3, 3))
    for i, (shift, sbit) in enumerate(((0, reg.SIGN_X), (2, reg.SIGN_Y), (4, reg.SIGN_Z))):
        M[i, (config >> shift) & 3] = -1.0 if sign & sbit else 1.0
    return M


def static_motion(seed: int = 0) -> Motion:
    """A level chip at rest with seeded sensor noise: +9.81 m/s^2 on z, calibrated, 25 deg C."""
    rng = np.random.default_rng(seed)

    def sample(t_ns: int) -> ImuSample:
        accel = np.array([0.0, 0.0, 9.81]) + rng.normal(0.0, 0.02, 3)
        gyro = rng.normal(0.0, 0.002, 3)
        mag = np.array([20.0, 0.0, -40.0]) + rng.normal(0.0, 0.3, 3)
        grav = np.array([0.0, 0.0, 9.81])
        return ImuSample(t_ns=t_ns, accel=accel, gyro=gyro, mag=mag,
                         quat_wxyz=np.array([1.0, 0.0, 0.0, 0.0]), gravity=grav,
                         lin_accel=accel - grav, temp_c=25.0, calib=CalibLevels(3, 3, 3, 3))

    return sample


def encode_outputs(s: ImuSample, *, units: int, axis_config: int, axis_sign: int,
                   mount_axis: tuple[int, int], mode: int) -> bytes:
    """Quantise one sample to registers 0x08..0x35 under UNIT_SEL ``units``, the axis map the
    host set (``axis_config``, ``axis_sign``) and ``mode``; ``s``'s vectors are in the imu
    frame of ``mount_axis``."""
    M = remap_matrix(axis_config, axis_sign) @ remap_matrix(*mount_axis).T
    acc_on = mode in (reg.MODE_ACCONLY, reg.MODE_ACCMAG, reg.MODE_ACCGYRO, reg.MODE_AMG) or \
        mode in reg.FUSION_MODES
    mag_on = mode in (reg.MODE_MAGONLY, reg.MODE_ACCMAG, reg.MODE_MAGGYRO, reg.MODE_AMG,
                      reg.MODE_COMPASS, reg.MODE_M4G, reg.MODE_NDOF_FMC_OFF, reg.MODE_NDOF)
    gyr_on = mode in (reg.MODE_GYROONLY, reg.MODE_ACCGYRO, reg.MODE_MAGGYRO, reg.MODE_AMG,
                      reg.MODE_IMU, reg.MODE_NDOF_FMC_OFF, reg.MODE_NDOF)
    fused = mode in reg.FUSION_MODES

    def i16(x: float) -> int:
        return int(max(-32768, min(32767, round(x))))

    acc_scale = (1.0 / 9.80665 * 1000.0) if units & reg.UNIT_ACC_MG else reg.ACC_LSB_PER_MS2
    gyr_scale = reg.GYR_LSB_PER_RPS if units & reg.UNIT_GYR_RPS else reg.GYR_LSB_PER_DPS / reg.DEG
    acc = M @ s.accel * acc_scale if acc_on else np.zeros(3)
    mag = M @ s.mag * reg.MAG_LSB_PER_UT if mag_on else np.zeros(3)
    gyr = M @ s.gyro * gyr_scale if gyr_on else np.zeros(3)
    if fused:
        R_E_mount = quat_to_rotmat(np.asarray(s.quat_wxyz, float))
        R_E_out = R_E_mount @ M.T
        q = rotmat_to_quat(R_E_out) if np.linalg.det(M) > 0 else np.asarray(s.quat_wxyz, float)
        lia = M @ s.lin_accel * acc_scale
        grv = M @ s.gravity * acc_scale
        eul = _euler_registers(quat_to_rotmat(q), bool(units & reg.UNIT_EUL_RAD))
        quat = q * reg.QUA_LSB
    else:
        lia = grv = eul = np.zeros(3)
        quat = np.zeros(4)
    temp = s.temp_c * 1.8 + 32.0 if units & reg.UNIT_TEMP_F else s.temp_c
    temp_lsb = reg.TEMP_LSB_PER_F if units & reg.UNIT_TEMP_F else reg.TEMP_LSB_PER_C
    vals = [i16(v) for v in (*acc, *mag, *gyr, *eul, *quat, *lia, *grv)]
    t8 = int(max(-128, min(127, round(temp * temp_lsb))))
    return struct.pack(OUTPUT_BLOCK, *vals, t8, reg.encode_calib_stat(s.calib))


def register_key(vals) -> tuple[int, ...]:
    """The register values that identify one fusion step: accel, mag, gyro, linear accel."""
    return tuple(int(v) for v in (*vals[0:9], *vals[16:19]))


def block_key(block: bytes) -> tuple[int, ...]:
    """``register_key`` of an encoded output block."""
    return register_key(struct.unpack(OUTPUT_BLOCK, block)[:22])


def sample_key(s: ImuSample) -> tuple[int, ...]:
    """``register_key`` of a sample as the driver decoded it (m/s^2, uT, rad/s units), so that
    ``sample_times`` can say when the chip produced it."""
    acc = np.rint(np.asarray(s.accel) * reg.ACC_LSB_PER_MS2)
    mag = np.rint(np.asarray(s.mag) * reg.MAG_LSB_PER_UT)
    gyr = np.rint(np.asarray(s.gyro) / reg.DEG * reg.GYR_LSB_PER_DPS)
    lia = np.rint(np.asarray(s.lin_accel) * reg.LIA_LSB_PER_MS2)
    return tuple(int(v) for v in (*acc, *mag, *gyr, *lia))


def _euler_registers(R_E_imu: np.ndarray, radians: bool) -> np.ndarray:
    """Heading (clockwise from north, 0..360), roll, pitch of ``R_E_imu`` in register units.

    The chip's exact Euler convention (Windows/Android pitch sign, roll/pitch axes) is not
    checked against hardware; seapose does not read these registers.
    """
    yaw = math.atan2(R_E_imu[1, 0], R_E_imu[0, 0])
    pitch = math.asin(max(-1.0, min(1.0, -R_E_imu[2, 0])))
    roll = math.atan2(R_E_imu[2, 1], R_E_imu[2, 2])
    heading = (-yaw) % (2 * math.pi)
    scale = reg.EUL_LSB_PER_RAD if radians else reg.EUL_LSB_PER_DEG / reg.DEG
    return np.array([heading, roll, pitch]) * scale
