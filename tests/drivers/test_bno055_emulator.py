"""The BNO055 emulator's chip semantics, driven with raw frames over its pty (no driver involved)."""

from __future__ import annotations

import time

import numpy as np
import pytest

from drivers.bno055 import registers as reg
from drivers.bno055.emulator import Bno055Chip
from drivers.bno055.protocol import encode_read, encode_write
from tests.drivers import bno055_fixtures as fx

pytestmark = pytest.mark.timeout(30)

OK = bytes((0xEE, 0x01))


def status(code: int) -> bytes:
    return bytes((0xEE, code))


def rd(port, register: int, n: int) -> bytes:
    r = fx.xfer(port, encode_read(register, n), 2 + n)
    assert r[:2] == bytes((0xBB, n)), r.hex()
    return r[2:]


def wr(port, register: int, data: bytes) -> bytes:
    return fx.xfer(port, encode_write(register, data), 2)


def to_mode(port, mode: int, emu=None) -> None:
    """Switch modes and let the switch time pass (on ``emu``'s clock when it has a StepClock)."""
    assert wr(port, reg.OPR_MODE, bytes([mode])) == OK
    if emu is None:
        time.sleep(0.03)
    else:
        fx.skip(emu, 0.03)


def test_identity_registers(chip_port):
    p = chip_port
    ids = rd(p, reg.CHIP_ID, 7)
    assert ids[:4] == bytes((0xA0, 0xFB, 0x32, 0x0F))
    assert int.from_bytes(ids[4:6], "little") == 0x0311
    assert rd(p, reg.OPR_MODE, 1) == bytes([reg.MODE_CONFIG])
    assert rd(p, reg.UNIT_SEL, 1) == bytes([0x80])
    assert rd(p, reg.AXIS_MAP_CONFIG, 2) == bytes((0x24, 0x00))
    assert rd(p, reg.ST_RESULT, 1) == bytes([0x0F])


def test_length_and_address_status_codes(chip_port):
    p = chip_port
    assert len(rd(p, 0x00, 128)) == 128                                     # 128 is allowed
    assert fx.xfer(p, bytes((0xAA, 0x01, 0x00, 129)), 2) == status(0x08)   # MAX_LENGTH_ERROR
    assert fx.xfer(p, bytes((0xAA, 0x01, 0x00, 0)), 2) == status(0x09)     # MIN_LENGTH_ERROR
    assert fx.xfer(p, bytes((0xAA, 0x01, 0x7F, 2)), 2) == status(0x04)     # past 0x7F
    assert fx.xfer(p, bytes((0xAA, 0x00, 0x7F, 2, 1, 2)), 2) == status(0x04)


def test_wrong_start_byte_and_character_timeout(chip_port):
    p = chip_port
    assert fx.xfer(p, b"\x55", 2) == status(0x06)                          # WRONG_START_BYTE
    p.reset_input_buffer()
    p.write(b"\xAA\x01")                  # half a frame, then silence > 30 ms
    time.sleep(0.06)
    assert p.read(2) == status(0x0A)                                      # RECEIVE_CHARACTER_TIMEOUT
    p.write(b"\x00\x01")                  # the rest, too late: the chip starts over
    assert p.read(4) == status(0x06) * 2
    assert rd(p, reg.CHIP_ID, 1) == b"\xA0"                               # and then works


def test_write_rules_config_only_and_read_only(chip_port):
    p = chip_port
    assert wr(p, reg.CHIP_ID, b"\x00") == status(0x03)                    # read-only: WRITE_FAIL
    offs = fx.profile(1)
    assert wr(p, reg.ACC_OFFSET_X_LSB, offs) == OK                        # CONFIG: allowed
    assert rd(p, reg.ACC_OFFSET_X_LSB, 22) == offs
    to_mode(p, reg.MODE_NDOF)
    assert wr(p, reg.ACC_OFFSET_X_LSB, bytes(22)) == status(0x05)         # REGMAP_WRITE_DISABLED
    assert wr(p, reg.UNIT_SEL, b"\x00") == status(0x05)
    assert wr(p, reg.AXIS_MAP_CONFIG, b"\x21") == status(0x05)
    assert rd(p, reg.ACC_OFFSET_X_LSB, 22) == offs                        # unchanged, readable
    to_mode(p, reg.MODE_CONFIG)                                           # OPR_MODE: any mode
    assert rd(p, reg.OPR_MODE, 1) == b"\x00"


def test_config_mode_zeroes_outputs_and_fusion_fills_them():
    truth = fx.rotating_motion()
    with fx.emulator(motion=truth) as emu, fx.raw_port(emu) as p:
        assert rd(p, reg.ACC_DATA_X_LSB, 44) == bytes(44)
        assert rd(p, reg.SYS_STATUS, 1) == bytes([reg.SYS_STATUS_IDLE])
        assert wr(p, reg.UNIT_SEL, bytes([reg.UNIT_SEL_SI])) == OK
        to_mode(p, reg.MODE_NDOF)
        assert rd(p, reg.SYS_STATUS, 1) == bytes([reg.SYS_STATUS_FUSION])
        raw = rd(p, reg.ACC_DATA_X_LSB, 46)
        q = np.array([fx.i16(raw, 12 + i) for i in range(4)]) / 2**14
        assert abs(np.linalg.norm(q) - 1.0) < 1e-3
        assert raw[44] == 21                                                  # temp, 1 LSB / deg C
        assert raw[45] == (3 << 6) | (2 << 4) | (1 << 2) | 0                  # CALIB_STAT layout
        to_mode(p, reg.MODE_CONFIG)
        assert rd(p, reg.ACC_DATA_X_LSB, 44) == bytes(44)


def test_outputs_are_quantised_to_the_datasheet_scales():
    truth = fx.rotating_motion(rate_rps=0.0)       # constant, so the epoch does not matter
    s = truth(0)
    with fx.emulator(motion=truth) as emu, fx.raw_port(emu) as p:
        assert wr(p, reg.UNIT_SEL, bytes([reg.UNIT_SEL_SI])) == OK
        to_mode(p, reg.MODE_NDOF)
        raw = rd(p, reg.ACC_DATA_X_LSB, 44)
        v = [fx.i16(raw, i) for i in range(22)]
        assert v[0:3] == [round(x * 100) for x in s.accel]                    # 100 LSB / (m/s^2)
        assert v[3:6] == [round(x * 16) for x in s.mag]                       # 16 LSB / uT
        assert v[6:9] == [round(np.degrees(x) * 16) for x in s.gyro]          # 16 LSB / (deg/s)
        assert v[12:16] == [round(x * 2**14) for x in s.quat_wxyz]            # 2^14 LSB
        assert v[16:19] == [round(x * 100) for x in s.lin_accel]
        assert v[19:22] == [round(x * 100) for x in s.gravity]
        # other units: mg and rad/s (UNIT_SEL bits 0 and 1)
        to_mode(p, reg.MODE_CONFIG)
        assert wr(p, reg.UNIT_SEL, bytes([reg.UNIT_ACC_MG | reg.UNIT_GYR_RPS])) == OK
        to_mode(p, reg.MODE_NDOF)
        raw = rd(p, reg.ACC_DATA_X_LSB, 18)
        assert fx.i16(raw, 2) == round(s.accel[2] / 9.80665 * 1000)
        assert fx.i16(raw, 8) == round(s.gyro[2] * 900)


def test_axis_remap_changes_the_output_frame():
    truth = fx.rotating_motion(rate_rps=0.0)
    s = truth(0)
    with fx.emulator(motion=truth) as emu, fx.raw_port(emu) as p:
        assert wr(p, reg.UNIT_SEL, bytes([reg.UNIT_SEL_SI])) == OK
        assert wr(p, reg.AXIS_MAP_CONFIG, bytes((0x21, 0x04))) == OK          # X<-Y, Y<-X, -X
        assert rd(p, reg.AXIS_MAP_CONFIG, 2) == bytes((0x21, 0x04))
        assert wr(p, reg.AXIS_MAP_CONFIG, b"\x00") == OK                      # invalid: ignored
        assert rd(p, reg.AXIS_MAP_CONFIG, 1) == b"\x21"
        to_mode(p, reg.MODE_NDOF)
        raw = rd(p, reg.ACC_DATA_X_LSB, 6)
        assert [fx.i16(raw, i) for i in range(3)] == [round(-s.accel[1] * 100), round(s.accel[0] * 100),
                                                     round(s.accel[2] * 100)]


def test_mode_switch_takes_effect_within_the_datasheet_time():
    with fx.emulator(clock=fx.StepClock()) as emu, fx.raw_port(emu) as p:
        assert wr(p, reg.OPR_MODE, bytes([reg.MODE_NDOF])) == OK
        assert rd(p, reg.SYS_STATUS, 1) == bytes([reg.SYS_STATUS_IDLE])       # still switching
        emu.clock.advance(reg.CONFIG_TO_ANY_S)
        assert rd(p, reg.SYS_STATUS, 1) == bytes([reg.SYS_STATUS_FUSION])
        assert wr(p, reg.OPR_MODE, bytes([reg.MODE_AMG])) == OK               # non-fusion mode
        emu.clock.advance(reg.ANY_TO_CONFIG_S)
        raw = rd(p, reg.ACC_DATA_X_LSB, 46)
        assert raw[24:32] == bytes(8)                                         # no quaternion
        assert rd(p, reg.SYS_STATUS, 1) == bytes([reg.SYS_STATUS_NO_FUSION])


def test_reset_sends_no_reply_and_stays_silent_while_booting():
    # the datasheet's 650 ms boot, passed on the chip's clock instead of slept
    with fx.emulator(boot_s=reg.POWER_ON_S, clock=fx.StepClock()) as emu, \
            fx.raw_port(emu, timeout=0.1) as p:
        assert wr(p, reg.ACC_OFFSET_X_LSB, b"\x07") == OK
        assert fx.xfer(p, encode_write(reg.SYS_TRIGGER, bytes([reg.TRIG_RST_SYS])), 2) == b""
        assert fx.xfer(p, encode_read(reg.CHIP_ID, 1), 3) == b""              # booting: silence
        emu.clock.advance(reg.POWER_ON_S - 0.01)
        assert fx.xfer(p, encode_read(reg.CHIP_ID, 1), 3) == b""              # 10 ms to go
        emu.clock.advance(0.02)
        assert rd(p, reg.CHIP_ID, 1) == b"\xA0"
        assert rd(p, reg.ACC_OFFSET_X_LSB, 1) == b"\x00"                       # reset values back


def test_self_test_reports_st_result():
    with fx.emulator(st_result=0x0D, clock=fx.StepClock()) as emu, fx.raw_port(emu) as p:  # gyro fails
        assert wr(p, reg.SYS_TRIGGER, bytes([reg.TRIG_SELF_TEST])) == OK
        assert rd(p, reg.SYS_STATUS, 1) == bytes([reg.SYS_STATUS_SELF_TEST])
        emu.clock.advance(emu.self_test_s - 0.01)
        assert rd(p, reg.SYS_STATUS, 1) == bytes([reg.SYS_STATUS_SELF_TEST])  # 10 ms to go
        emu.clock.advance(0.02)
        assert rd(p, reg.ST_RESULT, 1) == b"\x0D"
        assert rd(p, reg.SYS_ERR, 1) == b"\x03"                               # self test failed


def test_chip_calibration_overwrites_a_zero_profile_but_keeps_a_restored_one():
    # the default 2 s until the chip writes its learnt offsets, on the chip's clock
    with fx.emulator(clock=fx.StepClock()) as emu, fx.raw_port(emu) as p:
        to_mode(p, reg.MODE_NDOF, emu)
        emu.clock.advance(emu.autocal_s - 0.1)
        rd(p, reg.CALIB_STAT, 1)
        assert rd(p, reg.ACC_OFFSET_X_LSB, 22) == bytes(22)                   # not yet
        emu.clock.advance(0.2)
        rd(p, reg.CALIB_STAT, 1)
        assert rd(p, reg.ACC_OFFSET_X_LSB, 22) == emu.learned_offsets
        to_mode(p, reg.MODE_CONFIG, emu)
        mine = fx.profile(2)
        assert wr(p, reg.ACC_OFFSET_X_LSB, mine) == OK
        to_mode(p, reg.MODE_NDOF, emu)
        emu.clock.advance(emu.autocal_s + 0.1)
        rd(p, reg.CALIB_STAT, 1)
        assert rd(p, reg.ACC_OFFSET_X_LSB, 22) == mine


def test_offsets_written_while_the_clock_switches_are_lost():
    with fx.emulator(clk_switch_s=0.1, clock=fx.StepClock()) as emu, fx.raw_port(emu) as p:
        assert wr(p, reg.SYS_TRIGGER, bytes([reg.TRIG_CLK_SEL])) == OK
        assert rd(p, reg.SYS_CLK_STATUS, 1) == b"\x01"
        assert wr(p, reg.ACC_OFFSET_X_LSB, fx.profile(2)) == OK               # acknowledged ...
        assert rd(p, reg.ACC_OFFSET_X_LSB, 22) == bytes(22)                   # ... and lost
        emu.clock.advance(0.12)
        assert rd(p, reg.SYS_CLK_STATUS, 1) == b"\x00"
        assert wr(p, reg.ACC_OFFSET_X_LSB, fx.profile(2)) == OK
        assert rd(p, reg.ACC_OFFSET_X_LSB, 22) == fx.profile(2)


def test_reply_takes_its_wire_time():
    with fx.emulator(latency_s=0.0) as emu, fx.raw_port(emu) as p:
        rd(p, reg.CHIP_ID, 1)
        t = []
        for _ in range(5):
            t0 = time.perf_counter()
            rd(p, 0x00, 128)
            t.append(time.perf_counter() - t0)
        assert min(t) >= (4 + 130) * 10 / 115200 * 0.95                       # 11.6 ms on the wire


def test_fault_switches_on_raw_frames():
    with fx.emulator(clock=fx.StepClock()) as emu, fx.raw_port(emu) as p:
        emu.force_status(0x02, count=2)
        assert fx.xfer(p, encode_read(reg.CHIP_ID, 1), 3) == status(0x02)
        assert fx.xfer(p, encode_read(reg.CHIP_ID, 1), 3) == status(0x02)
        assert rd(p, reg.CHIP_ID, 1) == b"\xA0"
        emu.faults.overrun_rate = 1.0
        assert fx.xfer(p, encode_read(reg.CHIP_ID, 1), 3) == status(0x07)
        emu.faults.overrun_rate = 0.0
        emu.faults.drop_rate = 1.0
        assert len(fx.xfer(p, encode_read(reg.CHIP_ID, 4), 6)) == 5
        emu.faults.drop_rate = 0.0
        emu.faults.garbage_rate = 1.0
        assert len(fx.xfer(p, encode_read(reg.CHIP_ID, 1), 7, settle_s=0.02)) > 3
        emu.faults.garbage_rate = 0.0
        emu.stall(0.2)
        assert fx.xfer(p, encode_read(reg.CHIP_ID, 1), 3) == b""
        emu.clock.advance(0.2)
        assert rd(p, reg.CHIP_ID, 1) == b"\xA0"


def test_receiver_overruns_on_long_bursts_when_asked():
    with fx.emulator(rx_burst_limit=8) as emu, fx.raw_port(emu) as p:
        assert wr(p, reg.ACC_OFFSET_X_LSB, bytes(22)) == status(0x07)         # 26 bytes at once
        assert rd(p, reg.CHIP_ID, 1) == b"\xA0"                               # 4 bytes: fine


def test_calibration_values_out_of_range_are_not_stored(chip_port):
    # the Bosch forum case: MAG_OFFSET_Z 0x218C (8588 > 6400) does not stick, the rest does
    p = chip_port
    good = fx.profile(7)
    assert wr(p, reg.ACC_OFFSET_X_LSB, good) == OK
    bad = bytearray(good)
    bad[10:12] = (0x8C, 0x21)
    bad[0:2] = (0x10, 0x00)
    assert wr(p, reg.ACC_OFFSET_X_LSB, bytes(bad)) == OK
    back = rd(p, reg.ACC_OFFSET_X_LSB, 22)
    assert back[10:12] == good[10:12] and back[0:2] == b"\x10\x00"


def test_the_chip_model_alone_keeps_the_datasheet_times_on_its_clock():
    # no pty: one decoded frame at a time, every deadline on the injected clock
    clock = fx.StepClock()
    chip = Bno055Chip(clock=clock)
    assert chip.booting(clock())
    clock.advance(reg.POWER_ON_S)
    assert not chip.booting(clock())
    assert chip.transact(reg.CMD_WRITE, reg.OPR_MODE, 1, bytes([reg.MODE_NDOF]), False) == OK
    clock.advance(reg.CONFIG_TO_ANY_S * 0.5 - 0.001)
    def sys_status() -> int:
        reply = chip.transact(reg.CMD_READ, reg.SYS_STATUS, 1, b"", False)
        assert reply[:2] == bytes((0xBB, 1))
        return reply[2]

    assert sys_status() == reg.SYS_STATUS_IDLE                                # old mode, switching
    clock.advance(0.002)
    assert sys_status() == reg.SYS_STATUS_FUSION
    reset = bytes([reg.TRIG_RST_SYS])
    assert chip.transact(reg.CMD_WRITE, reg.SYS_TRIGGER, 1, reset, False) == status(0x05)  # CONFIG only
    assert chip.transact(reg.CMD_WRITE, reg.OPR_MODE, 1, bytes([reg.MODE_CONFIG]), False) == OK
    clock.advance(reg.ANY_TO_CONFIG_S)
    assert chip.transact(reg.CMD_WRITE, reg.SYS_TRIGGER, 1, reset, False) is None     # no reply
    assert chip.booting(clock()) and chip.mode == reg.MODE_CONFIG
    with pytest.raises(TypeError, match="clock"):
        Bno055Chip(clock=0.0)
