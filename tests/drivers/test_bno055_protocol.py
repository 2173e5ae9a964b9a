"""BNO055 UART framing (datasheet 4.7) on scripted ports and pyserial's loop://."""

from __future__ import annotations

import pytest

from drivers.bno055 import protocol
from drivers.bno055 import registers as reg
from drivers.bno055.errors import Bno055Error
from drivers.errors import BusOverRun, FramingError, ReplyTimeout, TransportError


class ScriptedPort:
    """Replays a fixed reply; records what was written."""

    def __init__(self, reply: bytes):
        self.reply = bytearray(reply)
        self.written = bytearray()

    def write(self, data: bytes) -> int:
        self.written += data
        return len(data)

    def read(self, size: int = 1) -> bytes:
        out = bytes(self.reply[:size])
        del self.reply[:size]
        return out

    def flush(self) -> None:
        pass


def test_encode_read_and_write():
    assert protocol.encode_read(0x08, 51) == bytes((0xAA, 0x01, 0x08, 51))
    assert protocol.encode_write(0x3D, b"\x0c") == bytes((0xAA, 0x00, 0x3D, 0x01, 0x0C))
    assert protocol.encode_write(0x55, bytes(22))[:4] == bytes((0xAA, 0x00, 0x55, 22))


@pytest.mark.parametrize("register,length", [(0x00, 0), (0x00, 129), (0x80, 1), (-1, 1)])
def test_encode_refuses_what_the_chip_would(register, length):
    with pytest.raises(ValueError):
        protocol.encode_read(register, length)


def test_receive_read_ok_and_status():
    assert protocol.receive_read(ScriptedPort(b"\xBB\x02\x12\x34"), 2) == b"\x12\x34"
    assert protocol.receive_read(ScriptedPort(b"\xEE\x07"), 2) == 0x07
    assert protocol.receive_status(ScriptedPort(b"\xEE\x01")) == 0x01


@pytest.mark.parametrize("reply,exc", [
    (b"", ReplyTimeout),
    (b"\xBB", FramingError),                  # cut after the first byte
    (b"\x42\x02\x00\x00", FramingError),      # wrong start byte
    (b"\xBB\x03\x00\x00\x00", FramingError),  # length other than asked
    (b"\xBB\x02\x00", FramingError),          # data cut short
])
def test_receive_read_rejects_bad_replies(reply, exc):
    with pytest.raises(exc):
        protocol.receive_read(ScriptedPort(reply), 2)


def test_receive_status_rejects_a_read_reply():
    with pytest.raises(FramingError):
        protocol.receive_status(ScriptedPort(b"\xBB\x01\x00"))


def test_chunked_send_writes_the_same_bytes():
    p = ScriptedPort(b"")
    frame = protocol.encode_write(0x55, bytes(range(22)))
    protocol.send(p, frame, chunk=4, gap_s=0.0)
    assert bytes(p.written) == frame


def test_loop_url_carries_the_exact_frame(fake_serial):
    port = fake_serial
    frame = protocol.encode_read(reg.BURST_START, reg.BURST_LEN)
    protocol.send(port, frame)
    assert port.read(4) == frame
    # on loop:// the "reply" to a read is the command itself: not a valid reply
    protocol.send(port, frame)
    with pytest.raises(FramingError):
        protocol.receive_read(port, reg.BURST_LEN)


def test_error_types_name_register_and_status():
    e = Bno055Error(0x3D, 0x05, "request refused")
    assert "0x3D" in str(e) and "REGMAP_WRITE_DISABLED" in str(e) and e.status == 5
    b = BusOverRun(0x08, 6)
    assert isinstance(b, TransportError) and b.register == 0x08 and "BUS_OVER_RUN_ERROR" in str(b)
    assert reg.status_name(0x0A) == "RECEIVE_CHARACTER_TIMEOUT"
    assert reg.BURST_LEN == 51 and reg.N_OFFSETS == 22
    assert reg.CALIB_STAT - reg.ACC_DATA_X_LSB + 1 == 46
