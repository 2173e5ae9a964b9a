"""The BNO055 sample: one 51-byte burst of registers 0x08..0x3A decoded into an ``ImuSample``."""

from __future__ import annotations

import logging
import struct

import numpy as np

from core.samples import ImuSample
from drivers.bno055 import registers as reg
from drivers.bno055.errors import Bno055Error, ChipReset
from drivers.bno055.registers import decode_calib_stat

log = logging.getLogger(__name__)

BURST = struct.Struct("<3h3h3h3h4h3h3hb6B")   # 0x08..0x3A, 51 bytes
assert BURST.size == reg.BURST_LEN


def decode_burst(raw: bytes, t_ns: int, fusion_mode: bool) -> ImuSample:
    """The sample in ``raw`` (the burst from ``reg.BURST_START``), stamped ``t_ns``.

    ``fusion_mode``: the chip was put in a fusion mode, so an all-zero quaternion means it was
    reset. Raises ``Bno055Error`` on a SYS_STATUS system error and ``ChipReset`` on such a reset.
    """
    v = BURST.unpack(raw)
    sys_status, sys_err = v[27], v[28]
    if sys_status == reg.SYS_STATUS_ERROR:
        raise Bno055Error(reg.SYS_STATUS, None, f"system error, SYS_ERR 0x{sys_err:02X} "
                          f"{reg.SYS_ERR_NAMES.get(sys_err, 'unknown')}")
    if fusion_mode and not any(v[12:16]):
        # CONFIG (where a reset leaves the chip) zeroes every output; a fused quaternion is
        # never all zero. (SYS_STATUS alone is not trusted: firmware 0x0311 is reported to
        # show odd values while calibrating.)
        raise ChipReset(reg.SYS_STATUS, None, f"fusion output is all zero (SYS_STATUS {sys_status} "
                        f"{reg.SYS_STATUS_NAMES.get(sys_status, 'unknown')}): the chip was reset")
    accel = np.array(v[0:3], float) / reg.ACC_LSB_PER_MS2
    mag = np.array(v[3:6], float) / reg.MAG_LSB_PER_UT
    gyro = np.array(v[6:9], float) / reg.GYR_LSB_PER_DPS * reg.DEG
    q = np.array(v[12:16], float) / reg.QUA_LSB
    n = float(np.linalg.norm(q))
    q = q / n if n > 0.5 else np.array([1.0, 0.0, 0.0, 0.0])
    lin = np.array(v[16:19], float) / reg.LIA_LSB_PER_MS2
    grav = np.array(v[19:22], float) / reg.GRV_LSB_PER_MS2
    return ImuSample(t_ns=t_ns, accel=accel, gyro=gyro, mag=mag, quat_wxyz=q, gravity=grav,
                     lin_accel=lin, temp_c=float(v[22]) / reg.TEMP_LSB_PER_C,
                     calib=decode_calib_stat(v[23]))
