"""The live IMU source in a process of its own, so that the server's threads cannot starve it.

``LiveImuSource`` polls the chip about 200 times a second and stamps each sample from when
its reply arrived (``chip_clock``). In the server's interpreter its thread waits for the GIL
whenever the pipeline runs Python code, for up to the switch interval (5 ms) at every wake-up:
on a busy 2-core host it then polls at 40-60 Hz instead of 200 and misses samples. In a child
process it only competes for a CPU, where a thread that mostly sleeps is scheduled promptly.

``ImuReaderProcess`` has the ``LiveImuSource`` interface the rest of seapose uses (``read``,
``status``, ``latest``, ``get_offsets``, ``set_calibration``, ``close``). The child is
``python -m drivers.bno055.reader_process``: one JSON line of set-up on stdin, then requests
(``{"id", "method", "args"}``) one a line; on stdout it writes ``{"sample": record}`` for each
sample (the ``/imu`` record, stamped on the shared monotonic clock) and ``{"id", "ok"|"error"}``
for each answer.
"""

from __future__ import annotations

import collections
import contextlib
import itertools
import json
import logging
import os
import subprocess
import sys
import threading
import time

from core.samples import ImuSample
from drivers.bno055 import registers as reg
from drivers.bno055.live import LiveImuSource, _check_calibration
from drivers.errors import DriverError, TransportError

log = logging.getLogger(__name__)

_REQUEST_TIMEOUT_S = 5.0
# The reader asks for this niceness. A sample the reader does not fetch within 10 ms is lost (the
# chip overwrites its registers); at nice 0, beside busy processes of the same weight on a 2-core
# host, it went unscheduled for over a second. Lowering niceness needs CAP_SYS_NICE (the systemd
# unit grants it); without it the reader stays at the server's own and says so in its status.
READER_NICE = -10


def raise_priority(nice: int = READER_NICE) -> dict:
    """Set this process's niceness to ``nice`` if allowed; its effective niceness and why."""
    try:
        os.setpriority(os.PRIO_PROCESS, 0, nice)
        why = None
    except OSError as e:  # PermissionError without CAP_SYS_NICE
        why = f"could not raise the reader's priority to nice {nice}: {e.strerror or e}"
        log.warning("%s (the IMU may be starved on a busy host)", why)
    return {"nice": os.getpriority(os.PRIO_PROCESS, 0), "priority_error": why}


class ImuReaderProcess:
    """``LiveImuSource`` run in a child process (see the module docstring).

    Parameters
    ----------
    port, baudrate, reset_pin, calibration, rate_hz, stamping, boot_timeout_s :
        As ``LiveImuSource``; ``calibration`` is an ``ImuCalibration`` (sent as its dict).
    queue_size : int
        Samples kept here for ``read``; the oldest are dropped (and counted) when nobody reads.
    """

    def __init__(self, port: str, *, baudrate: int = reg.UART_BAUD, reset_pin: int | None = None,
                 calibration=None, rate_hz: float = reg.FUSION_RATE_HZ, stamping: str = "chip",
                 boot_timeout_s: float = 2.0, queue_size: int = 1000):
        _check_calibration(calibration)
        self.port = port
        self._calibration = calibration
        self._queue: collections.deque[ImuSample] = collections.deque(maxlen=int(queue_size))
        self._cond = threading.Condition()
        self._replies: dict[int, dict] = {}
        self._waiting: set[int] = set()          # answers nobody waits for any more are dropped
        self._ids = itertools.count(1)
        self._write_lock = threading.Lock()
        self._last: ImuSample | None = None
        self._last_status: dict = {"state": "connecting", "port": port}
        self._closed = False
        self.dropped = 0
        root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
        env = dict(os.environ)
        env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        self._proc = subprocess.Popen([sys.executable, "-m", "drivers.bno055.reader_process"],
                                      stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, bufsize=1,
                                      env=env, cwd=root)
        setup = {"port": port, "baudrate": baudrate, "reset_pin": reset_pin, "rate_hz": rate_hz,
                 "stamping": stamping, "boot_timeout_s": boot_timeout_s,
                 "calibration": None if calibration is None else calibration.to_dict()}
        self._send(setup)
        self._reader = threading.Thread(target=self._pump, name="bno055-reader-pipe", daemon=True)
        self._reader.start()

    # ------------------------------------------------------------------ pipe
    def _send(self, msg: dict) -> None:
        with self._write_lock:
            self._proc.stdin.write(json.dumps(msg) + "\n")
            self._proc.stdin.flush()

    def _pump(self) -> None:
        for line in self._proc.stdout:
            try:
                msg = json.loads(line)
            except ValueError:
                log.warning("BNO055 reader process: unreadable line %r", line[:80])
                continue
            with self._cond:
                if "sample" in msg:
                    s = ImuSample.from_record(msg["sample"])
                    self._last = s
                    if len(self._queue) == self._queue.maxlen:
                        self.dropped += 1
                    self._queue.append(s)
                elif "id" in msg and int(msg["id"]) in self._waiting:
                    self._replies[int(msg["id"])] = msg
                self._cond.notify_all()
        with self._cond:
            self._closed = True
            self._cond.notify_all()

    def _request(self, method: str, *args, timeout: float = _REQUEST_TIMEOUT_S):
        if self._closed or self._proc.poll() is not None:
            raise TransportError(f"the BNO055 reader process for {self.port!r} has exited")
        rid = next(self._ids)
        with self._cond:
            self._waiting.add(rid)
        try:
            self._send({"id": rid, "method": method, "args": list(args)})
        except (OSError, ValueError) as e:
            with self._cond:
                self._waiting.discard(rid)
            raise TransportError(f"the BNO055 reader process for {self.port!r} is gone: {e}") from e
        deadline = time.monotonic() + timeout
        with self._cond:
            try:
                while rid not in self._replies:
                    remaining = deadline - time.monotonic()
                    if remaining <= 0 or self._closed:
                        raise TransportError(f"no answer from the BNO055 reader process to {method}")
                    self._cond.wait(remaining)
                reply = self._replies.pop(rid)
            finally:
                self._waiting.discard(rid)
        if "error" in reply:
            raise TransportError(f"BNO055 reader process: {reply['error']}")
        return reply["ok"]

    # ------------------------------------------------------------------ ImuSource
    def read(self, timeout: float | None = None) -> ImuSample | None:
        """Next sample, or None when none arrived within ``timeout`` s (None: until one does or
        the source is closed)."""
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._cond:
            while not self._queue:
                if self._closed:
                    return None
                remaining = None if deadline is None else deadline - time.monotonic()
                if remaining is not None and remaining <= 0:
                    return None
                self._cond.wait(0.1 if remaining is None else min(remaining, 0.1))
            return self._queue.popleft()

    def status(self) -> dict:
        """The child source's ``status()`` plus ``process`` (pid, alive) and ``pipe_dropped``; the
        last known one, marked ``stale``, when the child does not answer within 2 s."""
        try:
            st = dict(self._request("status", timeout=2.0))
            self._last_status = st
        except DriverError as e:
            alive = self._proc.poll() is None and not self._closed
            # a child that is only slow to answer (a busy host) keeps its last state, marked stale
            st = {**self._last_status, "stale": True, "last_error": str(e)}
            if not alive:
                st["state"] = "closed" if self._closed else "error"
        st["process"] = {"pid": self._proc.pid, "alive": self._proc.poll() is None}
        st["pipe_dropped"] = self.dropped
        return st

    def latest(self) -> ImuSample | None:
        """The most recent sample, without consuming the queue."""
        return self._last

    def get_offsets(self) -> bytes:
        """The chip's 22 calibration bytes now. Raises DriverError when offline."""
        return bytes.fromhex(self._request("get_offsets"))

    def set_calibration(self, calibration) -> None:
        """Use ``calibration`` (ImuCalibration) from now on; the child restores it at once.

        Raises
        ------
        ValueError
            The offsets are not 22 bytes or the axis map is not a valid placement.
        """
        _check_calibration(calibration)
        self._request("set_calibration", calibration.to_dict())
        self._calibration = calibration

    def snapshot_calibration(self):
        """The chip's calibration now as an ``ImuCalibration`` (as ``LiveImuSource``)."""
        from dataclasses import replace

        from calibration_store.schema import ImuCalibration

        offsets = self.get_offsets()
        base = self._calibration if self._calibration is not None else ImuCalibration()
        last = self._last
        levels = last.calib.to_dict() if last is not None else dict(base.levels)
        return replace(base, bno055_offsets=offsets, levels=levels)

    def close(self) -> None:
        """Stop the child (within a few seconds; killed if it hangs)."""
        with contextlib.suppress(DriverError):
            self._request("stop", timeout=5.0)
        with contextlib.suppress(OSError, ValueError):
            self._proc.stdin.close()
        try:
            self._proc.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            log.warning("BNO055 reader process did not stop in 5 s; killing it")
            self._proc.kill()
            self._proc.wait(timeout=2.0)
        self._reader.join(timeout=2.0)
        with contextlib.suppress(OSError, ValueError):
            self._proc.stdout.close()


def _child_main() -> int:
    """``python -m drivers.bno055.reader_process``: the child of ``ImuReaderProcess``."""
    from calibration_store.schema import ImuCalibration

    logging.basicConfig(level=logging.WARNING, format="bno055-reader %(levelname)s %(name)s: %(message)s")
    out_lock = threading.Lock()

    def emit(msg: dict) -> None:
        with out_lock:
            sys.stdout.write(json.dumps(msg) + "\n")
            sys.stdout.flush()

    priority = raise_priority()
    setup = json.loads(sys.stdin.readline())
    cal = setup.pop("calibration")
    src = LiveImuSource(setup.pop("port"), calibration=None if cal is None else ImuCalibration.from_dict(cal),
                        **setup)
    stop = threading.Event()

    def forward() -> None:
        while not stop.is_set():
            s = src.read(timeout=0.2)
            if s is not None:
                try:
                    emit({"sample": s.to_record()})
                except (OSError, ValueError):     # the parent is gone
                    stop.set()

    fwd = threading.Thread(target=forward, name="bno055-reader-forward", daemon=True)
    fwd.start()
    try:
        for line in sys.stdin:
            req = json.loads(line)
            rid, method, args = req.get("id"), req.get("method"), req.get("args", [])
            try:
                if method == "stop":
                    emit({"id": rid, "ok": None})
                    break
                if method == "status":
                    value = {**src.status(), "reader_priority": priority}
                elif method == "get_offsets":
                    value = src.get_offsets().hex()
                elif method == "set_calibration":
                    value = src.set_calibration(ImuCalibration.from_dict(args[0]))
                else:
                    raise ValueError(f"unknown reader call {method!r}")
                emit({"id": rid, "ok": value})
            except Exception as e:  # reported to the caller, which raises
                emit({"id": rid, "error": f"{type(e).__name__}: {e}"})
    finally:
        stop.set()
        src.close()
        fwd.join(timeout=1.0)
    return 0


if __name__ == "__main__":
    sys.exit(_child_main())
