"""The live IMU source: a thread reads the BNO055 at the fusion rate and survives unplug/replug."""

from __future__ import annotations

import collections
import logging
import random
import threading
import time
from dataclasses import replace

import numpy as np

from core.samples import ImuSample
from drivers.bno055 import registers as reg
from drivers.bno055.chip_clock import ChipClock
from drivers.bno055.driver import BNO055, check_axis_remap
from drivers.bno055.errors import CalibrationRejected, ChipReset
from drivers.errors import DriverError, ReplyTimeout, TransportError
from drivers.sources import RateMeter

log = logging.getLogger(__name__)

STAMPING = ("chip", "arrival")

_MAX_CONSECUTIVE_FAILURES = 3     # failed sample reads (past the driver's retries) before reopening
# Reconnect back-off, first and longest: an open of a missing port costs nothing, and a chip
# that is there but silent already takes ``boot_timeout_s`` per attempt, so keep it short
# (recovery must come within 1 s of a replug, of which the chip's boot takes 650 ms).
_BACKOFF_S = (0.02, 0.05)


def _check_calibration(cal) -> None:
    """ValueError unless ``cal`` (ImuCalibration or None) can be written into the chip."""
    if cal is None:
        return
    offs = cal.bno055_offsets
    if offs is not None and len(bytes(offs)) != reg.N_OFFSETS:
        raise ValueError(f"imu.bno055_offsets must be {reg.N_OFFSETS} bytes, got {len(bytes(offs))}")
    check_axis_remap(int(cal.axis_config), int(cal.axis_sign))


class LiveImuSource:
    """``drivers.sources.ImuSource`` over a real (or emulated) BNO055.

    A background thread owns the driver: it opens the chip (reset, then offsets and axis map
    restored in the order ``BNO055.open`` documents), reads one burst about every
    ``1/poll_hz`` s (twice per chip sample, at a dithered phase), keeps the bursts whose outputs
    changed, and queues them stamped with the time the chip produced them (``ChipClock``: the
    chip's 100 Hz grid, tracked from the arrival times; samples missed in a stall leave a gap
    of the right length). On a chip reset, a lost
    port or repeated failures it closes, backs off (20 ms, then 50 ms), reopens and
    restores the calibration again. ``read`` never waits on the UART, and no exception
    leaves the thread: failures become counters, ``state`` and ``last_error`` in ``status()``.

    Parameters
    ----------
    port : str
        Serial port (``/dev/serial0``), a pty, or any ``serial_for_url`` URL.
    baudrate, reset_pin : see ``BNO055``.
    calibration : ImuCalibration or None
        Offsets (``bno055_offsets``, may be None) and axis map to restore on every (re)connect.
    rate_hz : float
        Samples delivered per second: with ``"chip"`` stamping the chip's own 100 Hz grid
        thinned to at most this rate (every sample at 100 or more), with ``"arrival"`` the
        poll rate.
    stamping : {"chip", "arrival"}
        ``"chip"``: new samples only, stamped on the chip's grid. ``"arrival"``: one sample per
        poll at ``rate_hz``, stamped when its bytes arrived (repeats and misses included; the
        behaviour before the chip clock, kept to measure it against).
    poll_hz : float or None
        Reads per second with ``"chip"`` stamping (None: twice the chip's 100 Hz; the UART
        allows about 190 bursts/s at 115200 baud).
    queue_size : int
        Samples kept for ``read``; the oldest are dropped (and counted) when nobody reads.
    driver : BNO055 or None
        A prepared driver (tests); by default one is built from the arguments above.
    """

    def __init__(self, port: str, *, baudrate: int = reg.UART_BAUD, reset_pin: int | None = None,
                 calibration=None, rate_hz: float = reg.FUSION_RATE_HZ, queue_size: int = 1000,
                 driver: BNO055 | None = None, timeout: float = 0.1, boot_timeout_s: float = 2.0,
                 stamping: str = "chip", poll_hz: float | None = None):
        if not rate_hz > 0:
            raise ValueError(f"rate_hz must be > 0, got {rate_hz!r}")
        if stamping not in STAMPING:
            raise ValueError(f"stamping must be one of {STAMPING}, got {stamping!r}")
        poll_hz = 2.0 * reg.FUSION_RATE_HZ if poll_hz is None else float(poll_hz)
        if stamping == "chip" and not poll_hz > reg.FUSION_RATE_HZ:
            raise ValueError(f"poll_hz must exceed the chip's {reg.FUSION_RATE_HZ:g} Hz to see every sample, "
                             f"got {poll_hz!r}")
        _check_calibration(calibration)
        self.port = port
        self.rate_hz = float(rate_hz)
        self.stamping = stamping
        self.poll_hz = poll_hz if stamping == "chip" else self.rate_hz
        byte_s = reg.byte_time_s(baudrate)
        self.clock = ChipClock(reg.FUSION_RATE_HZ, request_s=4 * byte_s, reply_s=(2 + reg.BURST_LEN) * byte_s)
        self._next_delivery_ns: int | None = None     # thinning the grid to rate_hz
        self._prev_outputs: bytes | None = None
        self._dither = random.Random(0x5EA)
        self._driver = driver if driver is not None else BNO055(
            port, baudrate, reset_pin, timeout=timeout, boot_timeout_s=boot_timeout_s)
        self._calibration = calibration
        self._queue: collections.deque[ImuSample] = collections.deque(maxlen=int(queue_size))
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._state = "connecting"
        self._last_error: str | None = None
        self._last_error_t = 0.0
        self._rate = RateMeter()
        self._last_sample: ImuSample | None = None
        self._reapply = False
        self.counters = {"samples": 0, "dropped": 0, "read_failures": 0, "chip_resets": 0,
                         "transport_errors": 0, "reconnects": 0, "open_failures": 0,
                         "repeats": 0, "missed_samples": 0, "gaps": 0, "thinned": 0}
        self.longest_gap_s = 0.0
        self._thread = threading.Thread(target=self._run, name="bno055-live", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ ImuSource
    def read(self, timeout: float | None = None) -> ImuSample | None:
        """Next sample, or None when none arrived within ``timeout`` s (None: wait until one does
        or the source is closed)."""
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._cond:
            while not self._queue:
                if self._stop.is_set():
                    return None
                remaining = None if deadline is None else deadline - time.monotonic()
                if remaining is not None and remaining <= 0:
                    return None
                self._cond.wait(0.1 if remaining is None else min(remaining, 0.1))
            return self._queue.popleft()

    def status(self) -> dict:
        """State (connecting/running/reconnecting/error/closed), rate, counters, last error."""
        last = self._last_sample
        d = dict(self._driver.stats)
        return {
            "state": self._state,
            "port": self.port,
            "rate_hz": self._rate.hz(),
            "target_rate_hz": self.rate_hz,
            "stamping": self.stamping,
            "poll_hz": self.poll_hz,
            "chip_clock": self.clock.status() if self.stamping == "chip" else None,
            "longest_gap_s": round(self.longest_gap_s, 4),
            "queued": len(self._queue),
            **self.counters,
            "uart": d,
            "last_error": self._last_error,
            "last_error_age_s": (round(time.monotonic() - self._last_error_t, 3)
                                 if self._last_error is not None else None),
            "calib": last.calib.to_dict() if last is not None else None,
            "calibration_error": self._driver.calibration_error,
        }

    def close(self) -> None:
        """Stop the thread and close the port (within about a second)."""
        self._stop.set()
        self._driver.cancel()
        with self._cond:
            self._cond.notify_all()
        self._thread.join(timeout=3.0)
        if self._thread.is_alive():
            log.warning("BNO055 reader thread did not stop in 3 s")
        self._driver.close()
        self._state = "closed"

    # ------------------------------------------------------------------ calibration
    def set_calibration(self, calibration) -> None:
        """Use ``calibration`` (ImuCalibration) from now on; the thread restores it at once.

        Raises
        ------
        ValueError
            The offsets are not 22 bytes or the axis map is not a valid placement.
        """
        _check_calibration(calibration)
        self._calibration = calibration
        self._reapply = True

    def get_offsets(self) -> bytes:
        """The chip's 22 calibration bytes now (for saving). Raises DriverError when offline."""
        if self._state != "running":
            raise TransportError(f"BNO055 on {self.port!r} is {self._state}")
        return self._driver.get_offsets()

    def snapshot_calibration(self):
        """The chip's calibration now as an ``ImuCalibration`` (offsets, axis map in force, levels
        of the latest sample), ready for ``calibration_store``. Raises DriverError when offline."""
        from dataclasses import replace

        from calibration_store.schema import ImuCalibration

        offsets = self.get_offsets()
        base = self._calibration if self._calibration is not None else ImuCalibration()
        last = self._last_sample
        levels = last.calib.to_dict() if last is not None else dict(base.levels)
        return replace(base, bno055_offsets=offsets, levels=levels)

    def latest(self) -> ImuSample | None:
        """The most recent sample, without consuming the queue."""
        return self._last_sample

    # ------------------------------------------------------------------ thread
    def _calib_args(self) -> tuple[bytes | None, tuple[int, int] | None]:
        cal = self._calibration
        if cal is None:
            return None, None
        offs = cal.bno055_offsets
        return (bytes(offs) if offs is not None else None), (int(cal.axis_config), int(cal.axis_sign))

    def _error(self, e: BaseException) -> None:
        self._last_error = f"{type(e).__name__}: {e}"
        self._last_error_t = time.monotonic()

    def _run(self) -> None:
        first = True
        backoff = _BACKOFF_S[0]
        failures = 0
        period = 1.0 / self.poll_hz
        while not self._stop.is_set():
            if not self._driver.is_open:
                offsets, axis = self._calib_args()
                try:
                    configured = self._driver.open(reset=first, offsets=offsets, axis_remap=axis,
                                                   strict=False)
                except (DriverError, ValueError) as e:
                    self.counters["open_failures"] += 1
                    self._error(e)
                    self._state = "error"
                    if self.counters["open_failures"] == 1 or backoff < _BACKOFF_S[1]:
                        log.warning("BNO055 open on %s failed: %s (retrying)", self.port, e)
                    else:
                        log.debug("BNO055 open on %s failed again: %s", self.port, e)
                    self._driver.close()
                    self._stop.wait(backoff)
                    backoff = min(backoff * 2, _BACKOFF_S[1])
                    continue
                except Exception as e:  # never let the thread die on something unforeseen
                    log.exception("BNO055 open on %s failed unexpectedly", self.port)
                    self._error(e)
                    self._state = "error"
                    self._driver.close()
                    self._stop.wait(_BACKOFF_S[1])
                    continue
                if not first:
                    self.counters["reconnects"] += 1
                    log.info("BNO055 on %s back after %s", self.port, self._last_error)
                first = False
                if configured:
                    self._reapply = False
                backoff = _BACKOFF_S[0]
                failures = 0
                # a reopened chip may have rebooted: its grid has a new phase
                self.clock.reset()
                self._prev_outputs = None
                self._state = "running"
                next_t = time.monotonic()
            if self._reapply:
                self._apply_calibration()
            try:
                sample = self._driver.read_sample()
            except ChipReset as e:
                self.counters["chip_resets"] += 1
                self._lost(e, "chip reset")
                continue
            except ReplyTimeout as e:
                # silent through all the retries: reset, unpowered or unplugged. Reopening probes
                # CHIP_ID every few ms, so the chip is seen the moment it answers again.
                self.counters["transport_errors"] += 1
                self._lost(e, "no reply")
                continue
            except TransportError as e:
                self.counters["transport_errors"] += 1
                failures += 1
                self._error(e)
                if self._driver.link_failed or failures >= _MAX_CONSECUTIVE_FAILURES:
                    self._lost(e, "link lost")
                    continue
            except Exception as e:  # a DriverError, or something unforeseen: never let the thread die
                if not isinstance(e, DriverError):
                    log.exception("BNO055 read failed unexpectedly")
                self.counters["read_failures"] += 1
                failures += 1
                self._error(e)
                if failures >= _MAX_CONSECUTIVE_FAILURES:
                    self._lost(e, "repeated failures")
                    continue
            else:
                failures = 0
                if self.stamping == "arrival":
                    self._push(sample)
                else:
                    self._stamp_and_push(sample)
            # dithered, so that the reads sweep every phase of the chip's grid (chip_clock's
            # envelope needs some that land just after a new sample)
            next_t += period * (self._dither.uniform(0.7, 1.3) if self.stamping == "chip" else 1.0)
            delay = next_t - time.monotonic()
            if delay > 0:
                self._stop.wait(delay)
            elif delay < -period:
                next_t = time.monotonic()     # fell behind: do not burst to catch up
        self._state = "closed"

    def _apply_calibration(self) -> None:
        """Write the calibration in force into the running chip (CONFIG, write, check, NDOF)."""
        offsets, axis = self._calib_args()
        try:
            if axis is not None:
                self._driver.set_axis_remap(*axis)
            if offsets is not None:
                self._driver.set_offsets(offsets)
        except CalibrationRejected as e:      # the chip will not take it: do not try forever
            self._error(e)
            self._driver.calibration_error = str(e)
            self._reapply = False
            log.warning("BNO055 on %s: the chip refused the calibration: %s", self.port, e)
            return
        except DriverError as e:
            self._error(e)
            log.warning("BNO055 on %s: restoring the calibration failed: %s", self.port, e)
            if self._driver.link_failed:
                self._lost(e, "link lost")
            return
        self._reapply = False
        self._driver.calibration_error = None
        log.info("BNO055 on %s: calibration restored", self.port)

    def _lost(self, e: BaseException, why: str) -> None:
        log.warning("BNO055 on %s: %s (%s); reconnecting", self.port, why, e)
        self._error(e)
        self._state = "reconnecting"
        self._driver.close()

    def _stamp_and_push(self, sample: ImuSample) -> None:
        """Queue ``sample`` if its outputs are new, at the chip's time for it."""
        outputs = np.concatenate([sample.accel, sample.gyro, sample.mag, sample.quat_wxyz,
                                  sample.lin_accel, sample.gravity]).tobytes()
        new = outputs != self._prev_outputs
        self._prev_outputs = outputs
        t_sent = getattr(self._driver, "last_request_ns", None)
        st = self.clock.poll(t_sent if t_sent is not None else sample.t_ns, sample.t_ns, new)
        if st is None:
            self.counters["repeats"] += 1      # the same fusion step read again
            return
        if st.missed:
            self.counters["missed_samples"] += st.missed
            gap_s = (st.missed + 1) / self.clock.rate_hz
            if st.missed >= 2:
                self.counters["gaps"] += 1
                log.debug("BNO055 on %s: %d samples missed (%.0f ms gap)", self.port, st.missed, gap_s * 1e3)
            self.longest_gap_s = max(self.longest_gap_s, gap_s)
        if self.rate_hz < reg.FUSION_RATE_HZ:
            # fewer samples asked than the chip makes: every n-th slot (half a slot of slack)
            if self._next_delivery_ns is not None and st.t_ns < self._next_delivery_ns:
                self.counters["thinned"] += 1
                return
            self._next_delivery_ns = st.t_ns + int(1e9 / self.rate_hz - 0.5e9 / reg.FUSION_RATE_HZ)
        self._push(replace(sample, t_ns=st.t_ns))

    def _push(self, sample: ImuSample) -> None:
        self._last_sample = sample
        self._rate.tick(sample.t_ns * 1e-9)  # monotonic, when its bytes arrived
        self.counters["samples"] += 1
        with self._cond:
            if len(self._queue) == self._queue.maxlen:
                self.counters["dropped"] += 1
            self._queue.append(sample)
            self._cond.notify()
