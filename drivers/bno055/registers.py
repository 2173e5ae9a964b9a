"""BNO055 register map, UART framing bytes, LSB scales and timings, each citing its datasheet section.

Datasheet: Bosch Sensortec, "BNO055 Intelligent 9-axis absolute orientation sensor",
BST-BNO055-DS000-14, rev. 1.4, June 2016 (the thesis's reference [14]).
"""

from __future__ import annotations

import math

from core.samples import CalibLevels

# --- UART protocol (4.7 "UART protocol", tables 4-9 .. 4-11) ---------------------------------
START_BYTE = 0xAA          # every host command starts with it
CMD_WRITE = 0x00           # AA 00 reg len data... -> EE status
CMD_READ = 0x01            # AA 01 reg len -> BB len data... | EE status
RESP_READ_OK = 0xBB        # read success header: BB len data...
RESP_STATUS = 0xEE         # status header: EE status (write ack, or read failure)
MAX_LEN = 128              # 4.7: at most 128 bytes per read or write
MIN_LEN = 1

STATUS_WRITE_SUCCESS = 0x01
STATUS_READ_FAIL = 0x02
STATUS_WRITE_FAIL = 0x03
STATUS_REGMAP_INVALID_ADDRESS = 0x04
STATUS_REGMAP_WRITE_DISABLED = 0x05
STATUS_WRONG_START_BYTE = 0x06
STATUS_BUS_OVER_RUN_ERROR = 0x07
STATUS_MAX_LENGTH_ERROR = 0x08
STATUS_MIN_LENGTH_ERROR = 0x09
STATUS_RECEIVE_CHARACTER_TIMEOUT = 0x0A

STATUS_NAMES: dict[int, str] = {
    STATUS_WRITE_SUCCESS: "WRITE_SUCCESS",
    STATUS_READ_FAIL: "READ_FAIL",
    STATUS_WRITE_FAIL: "WRITE_FAIL",
    STATUS_REGMAP_INVALID_ADDRESS: "REGMAP_INVALID_ADDRESS",
    STATUS_REGMAP_WRITE_DISABLED: "REGMAP_WRITE_DISABLED",
    STATUS_WRONG_START_BYTE: "WRONG_START_BYTE",
    STATUS_BUS_OVER_RUN_ERROR: "BUS_OVER_RUN_ERROR",
    STATUS_MAX_LENGTH_ERROR: "MAX_LENGTH_ERROR",
    STATUS_MIN_LENGTH_ERROR: "MIN_LENGTH_ERROR",
    STATUS_RECEIVE_CHARACTER_TIMEOUT: "RECEIVE_CHARACTER_TIMEOUT",
}

# The chip drops a half-received frame when two of its bytes are more than this apart (4.7;
# the Linux serdev driver, drivers/iio/imu/bno055/bno055_ser_core.c, waits 40-50 ms after a
# failure for the same reason).
CHAR_TIMEOUT_S = 0.030
UART_BAUD = 115200         # 4.7: 115200 8N1 is the chip's fixed UART setting
BITS_PER_BYTE = 10         # 8N1: start + 8 data + stop


def status_name(status: int | None) -> str:
    """Datasheet name of a UART status byte ("UNKNOWN" for anything else)."""
    return STATUS_NAMES.get(status, "UNKNOWN") if status is not None else "NONE"


def byte_time_s(baudrate: int = UART_BAUD) -> float:
    """Time one 8N1 byte takes on the wire, s."""
    return BITS_PER_BYTE / float(baudrate)


# --- Register map, page 0 (4.2, table 4-2; descriptions 4.3.x) --------------------------------
CHIP_ID = 0x00             # 4.3.1, reads 0xA0
ACC_ID = 0x01              # 4.3.2, reads 0xFB
MAG_ID = 0x02              # 4.3.3, reads 0x32
GYR_ID = 0x03              # 4.3.4, reads 0x0F
SW_REV_ID_LSB = 0x04       # 4.3.5
SW_REV_ID_MSB = 0x05       # 4.3.6
BL_REV_ID = 0x06           # 4.3.7
PAGE_ID = 0x07             # 4.3.8, on both pages
ACC_DATA_X_LSB = 0x08      # 4.3.9 .. 4.3.14
MAG_DATA_X_LSB = 0x0E      # 4.3.15 .. 4.3.20
GYR_DATA_X_LSB = 0x14      # 4.3.21 .. 4.3.26
EUL_HEADING_LSB = 0x1A     # 4.3.27 .. 4.3.32 (heading, roll, pitch)
QUA_DATA_W_LSB = 0x20      # 4.3.33 .. 4.3.40 (w, x, y, z)
LIA_DATA_X_LSB = 0x28      # 4.3.41 .. 4.3.46
GRV_DATA_X_LSB = 0x2E      # 4.3.47 .. 4.3.52
TEMP = 0x34                # 4.3.53, signed
CALIB_STAT = 0x35          # 4.3.54
ST_RESULT = 0x36           # 4.3.55
INT_STA = 0x37             # 4.3.56
SYS_CLK_STATUS = 0x38      # 4.3.57
SYS_STATUS = 0x39          # 4.3.58
SYS_ERR = 0x3A             # 4.3.59
UNIT_SEL = 0x3B            # 4.3.60
OPR_MODE = 0x3D            # 4.3.61
PWR_MODE = 0x3E            # 4.3.62
SYS_TRIGGER = 0x3F         # 4.3.63
TEMP_SOURCE = 0x40         # 4.3.64
AXIS_MAP_CONFIG = 0x41     # 4.3.65
AXIS_MAP_SIGN = 0x42       # 4.3.66
SIC_MATRIX_0_LSB = 0x43    # 4.3.67 .. (0x43..0x54, soft-iron matrix)
ACC_OFFSET_X_LSB = 0x55    # 4.3.85 .. : calibration block 0x55..0x6A
MAG_OFFSET_X_LSB = 0x5B
GYR_OFFSET_X_LSB = 0x61
ACC_RADIUS_LSB = 0x67
MAG_RADIUS_LSB = 0x69
REG_TOP = 0x7F             # highest address of a page

# Ranges of the calibration block's int16 values (3.6.4 "sensor calibration data"): accel offset
# +-4000 mg in the reset +-4 g range, mag offset +-6400 (1/16 uT), gyro offset +-32000 (1/16 dps
# at 2000 dps), accel radius +-1000, mag radius +-960. A value out of range is not stored (users
# report the register keeping its old value: Bosch community forum, "Cannot restore calibration,
# only MZ is not restoring").
OFFSET_LIMITS: tuple[tuple[int, int], ...] = (
    (0x55, 4000), (0x57, 4000), (0x59, 4000),        # ACC_OFFSET_X/Y/Z
    (0x5B, 6400), (0x5D, 6400), (0x5F, 6400),        # MAG_OFFSET_X/Y/Z
    (0x61, 32000), (0x63, 32000), (0x65, 32000),     # GYR_OFFSET_X/Y/Z
    (0x67, 1000), (0x69, 960),                       # ACC_RADIUS, MAG_RADIUS
)

# Page 1 (4.2, table 4-3)
P1_ACC_CONFIG = 0x08       # 4.4.2, reset 0x0D (+-4 g, 62.5 Hz, normal)
P1_MAG_CONFIG = 0x09       # 4.4.3, reset 0x6D
P1_GYR_CONFIG_0 = 0x0A     # 4.4.4, reset 0x38
P1_GYR_CONFIG_1 = 0x0B     # 4.4.5, reset 0x00
P1_INT_MSK = 0x0F          # 4.4.9, writable in any mode (3.3)
P1_INT_EN = 0x10           # 4.4.10, writable in any mode (3.3)
P1_UNIQUE_ID = 0x50        # 4.4.20, 16 bytes 0x50..0x5F

# Identity values (4.3.1 .. 4.3.4)
CHIP_ID_VALUE = 0xA0
ACC_ID_VALUE = 0xFB
MAG_ID_VALUE = 0x32
GYR_ID_VALUE = 0x0F

# One burst: accel .. CALIB_STAT is 46 bytes (0x08..0x35). Ours reads on to SYS_ERR (0x3A,
# 51 bytes) so every sample also carries ST_RESULT, SYS_CLK_STATUS, SYS_STATUS and SYS_ERR:
# a chip that reset itself shows SYS_STATUS != fusion running in the very next sample.
BURST_START = ACC_DATA_X_LSB
BURST_LEN = SYS_ERR - ACC_DATA_X_LSB + 1     # 51
N_OFFSETS = MAG_RADIUS_LSB + 2 - ACC_OFFSET_X_LSB   # 22 (0x55..0x6A)

# --- Operation modes (3.3, table 3-5) ----------------------------------------------------------
MODE_CONFIG = 0x00
MODE_ACCONLY = 0x01
MODE_MAGONLY = 0x02
MODE_GYROONLY = 0x03
MODE_ACCMAG = 0x04
MODE_ACCGYRO = 0x05
MODE_MAGGYRO = 0x06
MODE_AMG = 0x07
MODE_IMU = 0x08
MODE_COMPASS = 0x09
MODE_M4G = 0x0A
MODE_NDOF_FMC_OFF = 0x0B
MODE_NDOF = 0x0C
FUSION_MODES = frozenset({MODE_IMU, MODE_COMPASS, MODE_M4G, MODE_NDOF_FMC_OFF, MODE_NDOF})
VALID_MODES = frozenset(range(0x0D))

# Mode switching times (3.3, table 3-6)
CONFIG_TO_ANY_S = 0.007    # from CONFIGMODE to any operation mode
ANY_TO_CONFIG_S = 0.019    # from any operation mode to CONFIGMODE

# --- Power modes (3.2.x, table 3-1) --------------------------------------------------------------
PWR_NORMAL = 0x00
PWR_LOW = 0x01
PWR_SUSPEND = 0x02

# --- Start-up (table 0-2 electrical characteristics: POR to CONFIG 650 ms typ.; 3.2 POR) --------
POWER_ON_S = 0.650         # POR / reset -> CONFIG mode, typical
NRESET_PULSE_S = 0.010     # 3.2: nRESET low for at least 20 ns resets; we hold it 10 ms

# --- SYS_TRIGGER bits (4.3.63) -------------------------------------------------------------------
TRIG_SELF_TEST = 0x01
TRIG_RST_SYS = 0x20        # reset: the chip sends no acknowledgement
TRIG_RST_INT = 0x40
TRIG_CLK_SEL = 0x80        # 1: external 32 kHz crystal
SELF_TEST_S = 0.400        # BIST duration we allow (our allowance, not a datasheet figure)

# --- SYS_CLK_STATUS (4.3.57): bit 0 = 1 while a clock-source change is in progress ----------------
CLK_STATUS_BUSY = 0x01

# --- SYS_STATUS values (4.3.58) ------------------------------------------------------------------
SYS_STATUS_NAMES: dict[int, str] = {
    0: "idle",
    1: "system error",
    2: "initializing peripherals",
    3: "system initialization",
    4: "executing self-test",
    5: "sensor fusion algorithm running",
    6: "system running without fusion algorithm",
}
SYS_STATUS_IDLE = 0
SYS_STATUS_ERROR = 1
SYS_STATUS_SELF_TEST = 4
SYS_STATUS_FUSION = 5
SYS_STATUS_NO_FUSION = 6

# --- SYS_ERR values (4.3.59) ---------------------------------------------------------------------
SYS_ERR_NAMES: dict[int, str] = {
    0x0: "no error",
    0x1: "peripheral initialization error",
    0x2: "system initialization error",
    0x3: "self test result failed",
    0x4: "register map value out of range",
    0x5: "register map address out of range",
    0x6: "register map write error",
    0x7: "BNO low power mode not available for selected operation mode",
    0x8: "accelerometer power mode not available",
    0x9: "fusion algorithm configuration error",
    0xA: "sensor configuration error",
}

# --- ST_RESULT bits (4.3.55): 1 = passed ----------------------------------------------------------
ST_ACC = 0x01
ST_MAG = 0x02
ST_GYR = 0x04
ST_MCU = 0x08
ST_ALL_PASSED = 0x0F

# --- CALIB_STAT layout (4.3.54): 2 bits each, 3 = fully calibrated -------------------------------
CALIB_SYS_SHIFT = 6
CALIB_GYR_SHIFT = 4
CALIB_ACC_SHIFT = 2
CALIB_MAG_SHIFT = 0

# --- UNIT_SEL bits (3.6.1 table 3-11, 4.3.60) ------------------------------------------------------
UNIT_ACC_MG = 0x01         # 0: m/s^2, 1: mg
UNIT_GYR_RPS = 0x02        # 0: deg/s, 1: rad/s
UNIT_EUL_RAD = 0x04        # 0: degrees, 1: radians
UNIT_TEMP_F = 0x10         # 0: Celsius, 1: Fahrenheit
UNIT_ORI_ANDROID = 0x80    # 0: Windows, 1: Android orientation convention
UNIT_SEL_RESET = 0x80
UNIT_SEL_SI = 0x00         # what the driver selects: m/s^2, deg/s, degrees, Celsius, Windows

# --- LSB scales (3.6.4 sensor data, 3.6.5 fusion output) -------------------------------------------
ACC_LSB_PER_MS2 = 100.0          # 3.6.4.1 table 3-17: 1 m/s^2 = 100 LSB (1 mg = 1 LSB)
ACC_LSB_PER_MG = 1.0
MAG_LSB_PER_UT = 16.0            # 3.6.4.2 table 3-19: 1 uT = 16 LSB
GYR_LSB_PER_DPS = 16.0           # 3.6.4.3 table 3-22: 1 deg/s = 16 LSB
GYR_LSB_PER_RPS = 900.0          # 3.6.4.3 table 3-22: 1 rad/s = 900 LSB
EUL_LSB_PER_DEG = 16.0           # 3.6.5.4 table 3-29: 1 degree = 16 LSB
EUL_LSB_PER_RAD = 900.0          # 3.6.5.4 table 3-29: 1 radian = 900 LSB
QUA_LSB = float(1 << 14)         # 3.6.5.5 table 3-31: 1 quaternion unit = 2^14 LSB
LIA_LSB_PER_MS2 = 100.0          # 3.6.5.6 table 3-33: 1 m/s^2 = 100 LSB
GRV_LSB_PER_MS2 = 100.0          # 3.6.5.7 table 3-35: 1 m/s^2 = 100 LSB
TEMP_LSB_PER_C = 1.0             # 3.6.5.8 table 3-37: 1 deg C = 1 LSB (signed byte)
TEMP_LSB_PER_F = 2.0             # 3.6.5.8 table 3-37: 1 deg F = 2 LSB
DEG = math.pi / 180.0

# --- Fusion output data rate (3.6.3 table 3-14: fusion modes run at 100 Hz) ------------------------
FUSION_RATE_HZ = 100.0

# --- Axis remap (3.4, tables 3-7/3-8; placements P0..P7 in figure 3-...) ---------------------------
AXIS_MAP_CONFIG_RESET = 0x24     # X->X, Y->Y, Z->Z (P1, the reset placement)
AXIS_MAP_SIGN_RESET = 0x00
SIGN_X = 0x04
SIGN_Y = 0x02
SIGN_Z = 0x01

# Reset values of the writable page-0 registers (table 4-2)
PAGE0_RESET: dict[int, int] = {
    CHIP_ID: CHIP_ID_VALUE, ACC_ID: ACC_ID_VALUE, MAG_ID: MAG_ID_VALUE, GYR_ID: GYR_ID_VALUE,
    SW_REV_ID_LSB: 0x11, SW_REV_ID_MSB: 0x03, BL_REV_ID: 0x15,   # sw 0x0311 = 785, bl 21 (thesis fig 4.8)
    UNIT_SEL: UNIT_SEL_RESET, OPR_MODE: MODE_CONFIG, PWR_MODE: PWR_NORMAL,
    AXIS_MAP_CONFIG: AXIS_MAP_CONFIG_RESET, AXIS_MAP_SIGN: AXIS_MAP_SIGN_RESET,
}   # everything else, the calibration block 0x55..0x6A included, resets to 0x00
PAGE1_RESET: dict[int, int] = {
    P1_ACC_CONFIG: 0x0D, P1_MAG_CONFIG: 0x6D, P1_GYR_CONFIG_0: 0x38, P1_GYR_CONFIG_1: 0x00,
}

# Page-0 registers writable in any operation mode (3.3: "Exceptions ... are the interrupt
# registers (INT and INT_MSK) and the operation mode register (OPR_MODE)"); PAGE_ID is a pointer.
WRITABLE_ANY_MODE_P0 = frozenset({PAGE_ID, OPR_MODE})
WRITABLE_ANY_MODE_P1 = frozenset({PAGE_ID, P1_INT_MSK, P1_INT_EN})
# Page-0 registers writable (in CONFIG): table 4-2, "w" access
WRITABLE_P0 = frozenset({PAGE_ID, UNIT_SEL, OPR_MODE, PWR_MODE, SYS_TRIGGER, TEMP_SOURCE,
                         AXIS_MAP_CONFIG, AXIS_MAP_SIGN}
                        | set(range(SIC_MATRIX_0_LSB, ACC_OFFSET_X_LSB))
                        | set(range(ACC_OFFSET_X_LSB, ACC_OFFSET_X_LSB + N_OFFSETS)))
WRITABLE_P1 = frozenset({PAGE_ID} | set(range(P1_ACC_CONFIG, 0x20)))


def decode_calib_stat(b: int) -> CalibLevels:
    """CALIB_STAT byte -> levels (sys bits 7:6, gyro 5:4, accel 3:2, mag 1:0; datasheet 4.3.54)."""
    return CalibLevels(sys=(b >> CALIB_SYS_SHIFT) & 3, gyro=(b >> CALIB_GYR_SHIFT) & 3,
                       accel=(b >> CALIB_ACC_SHIFT) & 3, mag=(b >> CALIB_MAG_SHIFT) & 3)


def encode_calib_stat(levels: CalibLevels) -> int:
    """Inverse of ``decode_calib_stat``."""
    return ((levels.sys & 3) << CALIB_SYS_SHIFT | (levels.gyro & 3) << CALIB_GYR_SHIFT
            | (levels.accel & 3) << CALIB_ACC_SHIFT | (levels.mag & 3) << CALIB_MAG_SHIFT)
