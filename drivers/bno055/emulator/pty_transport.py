"""The emulated BNO055 on a pseudo-terminal: the UART side of the chip.

``Bno055Emulator`` is a ``Bno055Chip`` behind a pty; ``.port`` is a stable symlink to the
slave side that pyserial opens like a real serial device. A thread takes the host's bytes,
cuts them into frames (datasheet 4.7), hands each to the chip model and answers with the
reply paced at the baud rate (10 bits a byte).

Modelled from the datasheet: the 30 ms character timeout (0x0A) and wrong start bytes (0x06).
Modelled from reports: the receiver overrunning on long back-to-back bursts
(``rx_burst_limit``). On the wire, not on the chip: line noise, lost bytes and latency jitter
(``Faults``), a stall (a hung chip or a loose wire), unplugging and replugging.

Not checkable without a chip, so chosen here: the processing latency (``latency_s``).

Every deadline (boot, stall, character timeout, reply time) is on the chip's ``clock``; the
waits themselves are real sleeps, so with an injected clock the wire still takes its time
while the datasheet's waits pass when the test advances the clock.
"""

from __future__ import annotations

import contextlib
import errno
import logging
import os
import select
import shutil
import tempfile
import threading
import time
import tty

from drivers.bno055 import registers as reg
from drivers.bno055.emulator.chip import Bno055Chip
from drivers.bno055.emulator.outputs import Motion

log = logging.getLogger(__name__)


class Bno055Emulator(Bno055Chip):
    """An emulated BNO055 on a pty.

    Parameters
    ----------
    motion : callable (t_ns) -> ImuSample, or None
        What the chip senses (``Bno055Chip``).
    baudrate : int
        Wire speed used for byte timing (115200 on the chip).
    latency_s : float
        Processing time before each reply (not in the datasheet; an assumption).
    rx_burst_limit : int or None
        Bytes the receiver takes back to back before it overruns (0x07); None: unlimited.
    **chip_kw
        ``Bno055Chip``'s keyword arguments: ``faults``, ``seed``, ``boot_s``, ``mount_axis``,
        ``autocal_s``, ``clk_switch_s``, ``self_test_s``, ``st_result``, ``self_calibrate``,
        ``clock_error``, ``clock``.

    Attributes
    ----------
    port : str
        The pty link the host opens (set by ``start``).
    """

    def __init__(self, motion: Motion | None = None, *, baudrate: int = reg.UART_BAUD,
                 latency_s: float = 0.0003, rx_burst_limit: int | None = None, **chip_kw):
        super().__init__(motion, **chip_kw)
        self.baudrate = int(baudrate)
        self.latency_s = float(latency_s)
        self.rx_burst_limit = rx_burst_limit
        self._byte_s = reg.byte_time_s(self.baudrate)
        self._dir: str | None = None
        self.port: str = ""
        self._master: int | None = None
        self._slave: int | None = None
        self._thread: threading.Thread | None = None
        self._running = False
        self._connected = False
        self._stall_until = 0.0
        self._reply_extra_s = 0.0

    # ------------------------------------------------------------------ life cycle
    def start(self) -> Bno055Emulator:
        """Create the pty and start answering. Returns self."""
        with self._lock:
            if self._running:
                return self
            self._dir = tempfile.mkdtemp(prefix="bno055-emu-")
            self.port = os.path.join(self._dir, "ttyBNO055")
            self._open_pty()
            self._running = True
            self._boot_until = self.clock() + self.boot_s
        self._thread = threading.Thread(target=self._serve, name="bno055-emulator", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop the thread, close the pty and remove the port link."""
        with self._lock:
            self._running = False
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        with self._lock:
            self._close_pty()
            if self._dir is not None:
                shutil.rmtree(self._dir, ignore_errors=True)
                self._dir = None

    def __enter__(self) -> Bno055Emulator:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    # ------------------------------------------------------------------ wire faults
    def stall(self, seconds: float) -> None:
        """Answer nothing and drop what arrives for ``seconds`` (a hung chip or a loose wire)."""
        with self._lock:
            self._stall_until = self.clock() + seconds

    def disconnect(self) -> None:
        """Unplug: the pty goes away, so the host's port fails (EIO) until ``reconnect``."""
        with self._lock:
            self._close_pty()
            self._connected = False
        log.info("emulator: disconnected")

    def reconnect(self, *, power_cycled: bool = True) -> None:
        """Plug back in: a new pty behind the same ``.port`` link; the chip reboots if powered off."""
        with self._lock:
            if power_cycled:
                self._power_on()
            self._open_pty()
        log.info("emulator: reconnected (power cycled: %s)", power_cycled)

    # ------------------------------------------------------------------ the pty
    def _open_pty(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        link = self.port + ".new"
        with contextlib.suppress(FileNotFoundError):
            os.unlink(link)
        os.symlink(os.ttyname(slave), link)
        os.replace(link, self.port)
        self._connected = True

    def _close_pty(self) -> None:
        for fd in (self._master, self._slave):
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._master = self._slave = None
        self._connected = False

    # ------------------------------------------------------------------ serving loop
    def _serve(self) -> None:
        rx: list[tuple[int, float, bool]] = []     # (byte, arrival time, overrun-burst)
        while True:
            with self._lock:
                if not self._running:
                    return
                master = self._master if self._connected else None
            if master is None:
                time.sleep(0.005)
                rx.clear()
                continue
            try:
                ready, _, _ = select.select([master], [], [], 0.005)
            except (OSError, ValueError):
                time.sleep(0.005)
                continue
            now = self.clock()
            if ready:
                try:
                    chunk = os.read(master, 4096)
                except OSError as e:
                    if e.errno not in (errno.EAGAIN, errno.EIO):
                        log.debug("emulator read failed", exc_info=True)
                    chunk = b""
                    if e.errno == errno.EIO:     # nobody has the slave open
                        time.sleep(0.005)
                with self._lock:
                    silent = self.booting(now) or now < self._stall_until
                if silent:
                    rx.clear()
                    continue
                burst = self.rx_burst_limit is not None and len(chunk) > self.rx_burst_limit
                rx.extend((b, now, burst) for b in chunk)
            # character timeout: a frame left half-received for more than 30 ms fails
            if rx and now - rx[-1][1] > reg.CHAR_TIMEOUT_S:
                rx.clear()
                self._reply(bytes((reg.RESP_STATUS, reg.STATUS_RECEIVE_CHARACTER_TIMEOUT)), now, 0)
                continue
            self._consume(rx)

    def _consume(self, rx: list[tuple[int, float, bool]]) -> None:
        """Execute every complete frame at the head of ``rx`` (removing it)."""
        while rx:
            if rx[0][0] != reg.START_BYTE:
                b, t, _ = rx.pop(0)
                self._reply(bytes((reg.RESP_STATUS, reg.STATUS_WRONG_START_BYTE)), t, 1)
                continue
            if len(rx) < 4:
                return
            cmd, register, length = rx[1][0], rx[2][0], rx[3][0]
            n = 4 + length if (cmd == reg.CMD_WRITE and reg.MIN_LEN <= length <= reg.MAX_LEN) else 4
            if len(rx) < n:
                return
            gap = next((i for i in range(1, n) if rx[i][1] - rx[i - 1][1] > reg.CHAR_TIMEOUT_S), None)
            if gap is not None:          # the chip gave up on this frame at byte ``gap``
                t = rx[gap - 1][1] + reg.CHAR_TIMEOUT_S
                del rx[:gap]
                self._reply(bytes((reg.RESP_STATUS, reg.STATUS_RECEIVE_CHARACTER_TIMEOUT)), t, 0)
                continue
            frame = rx[:n]
            del rx[:n]
            overrun = any(o for _, _, o in frame)
            data = bytes(b for b, _, _ in frame[4:])
            self._execute(cmd, register, length, data, frame[0][1], n, overrun)

    def _execute(self, cmd: int, register: int, length: int, data: bytes, t_first: float,
                 n_bytes: int, overrun: bool) -> None:
        """One frame: the jitter before the chip latches, the chip's transaction, the reply."""
        self.stats["frames"] += 1
        with self._lock:
            jitter = self.faults.jitter_s
        after_s = 0.0
        if jitter > 0:
            d = min(self._rng.expovariate(1.0 / jitter), 10.0 * jitter)
            before_s = d * self._rng.random()
            after_s = d - before_s
            time.sleep(before_s)
        payload = self.transact(cmd, register, length, data, overrun)
        self._reply_extra_s = after_s      # the reply leaves that much later
        if payload is None:      # the frame reset the chip: no reply
            return
        self._reply(payload, t_first, n_bytes)

    def _reply(self, payload: bytes, t_first: float, n_in: int) -> None:
        """Send ``payload`` as the chip would: after the command's own wire time and the
        processing latency, at 10 bits a byte, with the line faults applied."""
        if payload[0] == reg.RESP_STATUS and payload[1] != reg.STATUS_WRITE_SUCCESS:
            self.stats["errors_sent"] += 1
        out = bytearray(payload)
        if self._rng.random() < self.faults.drop_rate and len(out) > 1:
            del out[self._rng.randrange(len(out))]
            self.stats["bytes_dropped"] += 1
        if self._rng.random() < self.faults.garbage_rate:
            g = bytes(self._rng.randrange(256) for _ in range(self._rng.randint(1, 3)))
            out[:0] = g
            self.stats["garbage_sent"] += 1
        # the reply is complete when its last byte would have left the chip's UART; it goes out
        # in one piece then (one wake-up per reply keeps the timing tight on a busy host)
        t = max(self.clock(), t_first + n_in * self._byte_s) + self.latency_s + self._reply_extra_s
        self._reply_extra_s = 0.0
        t += len(out) * self._byte_s
        delay = t - self.clock()
        if delay > 0:
            time.sleep(delay)
        with self._lock:
            master = self._master if self._connected else None
        if master is None:
            return
        try:
            os.write(master, bytes(out))
        except OSError:          # nobody reading, or the buffer is full: the bytes are lost
            return
