"""The simulated rig with its IMU read through the BNO055 emulator and the real driver over a pty.

Frames come from ``drivers.sim.rig.SimRig``; its IMU samples are dropped and replaced by what
``LiveImuSource`` reads, over a pseudo-terminal, from a ``Bno055Emulator`` whose motion is the
simulated rig's own IMU model. So ``seapose serve --source sim-uart`` runs the whole driver
path (framing, retries, reconnects, calibration restore) end to end, at real UART timing.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import replace

from core.samples import Event, Frame, ImuSample
from drivers.bno055 import registers as reg
from drivers.bno055.emulator import Bno055Emulator, EmulatorProcess, Faults
from drivers.bno055.live import LiveImuSource
from drivers.sim.gestures import GESTURES, Gesture, duration_s
from drivers.sources import ArrivalQueue

log = logging.getLogger(__name__)

_END = object()


def _imu_model_of(sim) -> Callable[[int], ImuSample]:
    """The simulated rig's IMU model as ``t_ns -> ImuSample`` (sim clock)."""
    for name in ("imu_model", "imu"):
        model = getattr(sim, name, None)
        if model is not None and hasattr(model, "sample"):
            return model.sample
    raise TypeError(f"{type(sim).__name__} exposes no IMU model (.imu_model.sample(t_ns))")


class _SimImuMotion:
    """``mono_ns -> ImuSample`` from a SimRig IMU model; ``offset_ns`` (sim - monotonic) is set
    once the simulated rig's clock is known. While a hand motion of the IMU wizard runs
    (``gesture = [name, t0_mono_ns]``, settable from another process as JSON), the chip
    senses that instead of the simulated dive; ``gesture = None`` goes back to the dive."""

    def __init__(self, model: Callable[[int], ImuSample]):
        self.model = model
        self.offset_ns = 0
        self._gesture: Gesture | None = None

    @property
    def gesture(self) -> list | None:
        g = self._gesture
        return None if g is None else [g.name, g.t0_ns]

    @gesture.setter
    def gesture(self, value: list | None) -> None:
        self._gesture = None if value is None else Gesture(str(value[0]), int(value[1]))

    def __call__(self, mono_ns: int) -> ImuSample:
        g = self._gesture
        if g is not None:
            return g.sample(int(mono_ns))
        return self.model(int(mono_ns) + int(self.offset_ns))


def sim_imu_motion(scenario: str, seed: int, calibration: dict | None) -> _SimImuMotion:
    """Motion for an ``EmulatorProcess``: the same SimRig IMU model, rebuilt in the child
    (it is deterministic for the seed)."""
    from calibration_store.schema import Calibration
    from drivers.sim.rig import SimRig

    kw = {"seed": seed, "realtime": True}
    if calibration is not None:
        kw["calibration"] = Calibration.from_dict(calibration)
    return _SimImuMotion(_imu_model_of(SimRig(scenario, **kw)))


class SimUartRig:
    """``drivers.sources.Rig``: SimRig frames + BNO055-over-pty IMU samples, in arrival order.

    Parameters
    ----------
    scenario, seed, duration_s, calibration :
        Passed to ``SimRig``.
    realtime : bool
        The UART runs at its real timing whatever is asked; ``False`` is accepted (for
        ``--source`` tables that pass it) and logged, and the rig still runs in real time.
    boot_s : float
        The emulated chip's boot time (650 ms).
    faults : Faults or None
        Fault switches for the emulator (``.emulator.faults`` afterwards).
    sim_rig : Rig or None
        A prepared simulated rig (tests); it must expose ``imu_model.sample(t_ns)``.
    self_calibrate : bool
        The emulated chip calibrates itself from the motions it senses (levels 0 at power-on;
        ``Bno055Emulator(self_calibrate=True)``); False: it reports the simulated IMU's levels.
    frames : Rig or None
        Where the frames come from instead of the simulated rig's renderer: a recording of the
        same scenario and seed replayed in real time (``ReplayRig(path, speed=1.0)``), so that
        rendering does not load the CPU under test (``app.stress``); its IMU samples are
        dropped like the simulated rig's. Closed with this rig.
    clock_error : float
        The emulated chip's oscillator error (``Bno055Emulator``; 0.01: 1 % fast).
    stamping : {"chip", "arrival"}
        How the live source stamps its samples (``LiveImuSource``).
    reader_process : bool or None
        Run the live source in a process of its own (``ImuReaderProcess``), so that the
        server's threads cannot starve its polling of the GIL. None: when ``isolated``.
    isolated : bool or None
        Run the emulator in its own process (``EmulatorProcess``), as the chip is its own
        hardware and the server's threads would otherwise starve it. None: isolated unless a
        ``sim_rig`` is given (its IMU model cannot be rebuilt in another process).

    Attributes
    ----------
    emulator : Bno055Emulator
    imu : LiveImuSource or ImuReaderProcess
    """

    def __init__(self, scenario: str = "tank", seed: int = 0, realtime: bool = True,
                 duration_s: float | None = None, *, calibration=None,
                 boot_s: float = reg.POWER_ON_S, faults: Faults | None = None, sim_rig=None,
                 isolated: bool | None = None, imu_hz: float = reg.FUSION_RATE_HZ,
                 self_calibrate: bool = True, frames=None, clock_error: float = 0.0,
                 stamping: str = "chip", reader_process: bool | None = None):
        if not realtime:
            log.warning("sim-uart: the UART path runs in real time; ignoring realtime=False")
        if isolated is None:
            isolated = sim_rig is None
        if isolated and sim_rig is not None:
            raise ValueError("isolated=True needs the rig built here (no sim_rig)")
        if sim_rig is None:
            from drivers.sim.rig import SimRig

            kw = {"seed": seed, "duration_s": duration_s, "realtime": True}
            if calibration is not None:
                kw["calibration"] = calibration
            sim_rig = SimRig(scenario, **kw)
        if getattr(sim_rig, "board_scene", False) is None:  # the camera wizard's board, for serving
            from drivers.sim_board import BoardScene

            sim_rig.board_scene = BoardScene(sim_rig.calibration.camera, seed=seed)
        self._sim = sim_rig
        self._frames = frames
        self.calibration = sim_rig.calibration
        self.tagmap = sim_rig.tagmap
        self._model = _imu_model_of(sim_rig)
        # a lagging pipeline loses the oldest waiting frames, never the IMU samples
        self._q = ArrivalQueue(max_frames=4)
        self._stop = threading.Event()
        self._offset_ns: int | None = None      # sim t_ns - monotonic ns
        self._offset_ready = threading.Event()
        imu_cal = self.calibration.imu
        emu_kw = {"boot_s": boot_s, "faults": faults, "seed": seed, "clock_error": clock_error,
                  "mount_axis": (imu_cal.axis_config, imu_cal.axis_sign), "self_calibrate": self_calibrate}
        self._isolated = isolated
        self._gesture: tuple[str, int] | None = None
        self._local_motion = _SimImuMotion(lambda mono_ns: self._model(self._sim_ns(mono_ns)))
        # the emulator first (its process takes a while to start), then the simulation, whose
        # first event fixes the clock offset; the chip samples no motion before the host opens it
        try:
            if isolated:
                cal = calibration.to_dict() if calibration is not None else None
                self.emulator = EmulatorProcess("drivers.sim_uart:sim_imu_motion", [scenario, seed, cal],
                                                **emu_kw)
            else:
                self.emulator = Bno055Emulator(self._local_motion, **emu_kw).start()
        except BaseException:
            self._sim.close()
            raise
        self._sim_thread = threading.Thread(target=self._pump_sim, name="sim-uart-frames", daemon=True)
        self._sim_thread.start()
        if not self._offset_ready.wait(2.0):
            log.warning("sim-uart: no event from the simulated rig in 2 s; using the monotonic clock")
        if isolated:
            self.emulator.set_motion_attr("offset_ns", int(self._offset_ns or 0))
        if reader_process if reader_process is not None else isolated:
            from drivers.bno055.reader_process import ImuReaderProcess

            self.imu = ImuReaderProcess(self.emulator.port, calibration=imu_cal, stamping=stamping,
                                        rate_hz=imu_hz)
        else:
            self.imu = LiveImuSource(self.emulator.port, calibration=imu_cal, stamping=stamping,
                                     rate_hz=imu_hz)
        self._imu_thread = threading.Thread(target=self._pump_imu, name="sim-uart-imu", daemon=True)
        self._imu_thread.start()

    # ------------------------------------------------------------------ clocks
    @property
    def clock_offset_ns(self) -> int:
        """Simulation time minus monotonic time, ns: IMU samples are read on the monotonic
        clock and handed out on the simulation's (add it to the emulator's chip times)."""
        return int(self._offset_ns or 0)

    def _sim_ns(self, mono_ns: int) -> int:
        return mono_ns + (self._offset_ns or 0)

    # ------------------------------------------------------------------ pumps
    def _put(self, ev) -> None:
        """Queue ``ev`` (never blocks: see ``ArrivalQueue``)."""
        self._q.put(ev)

    @property
    def dropped(self) -> int:
        """Events dropped because the consumer lagged (frames, or anything past 20000 waiting)."""
        return self._q.dropped_frames + self._q.dropped_events

    def _pump_sim(self) -> None:
        try:
            for ev in (self._frames if self._frames is not None else self._sim).events():
                if self._offset_ns is None:
                    self._offset_ns = int(ev.t_ns) - time.monotonic_ns()
                    self._offset_ready.set()
                if self._stop.is_set():
                    break
                if isinstance(ev, Frame):
                    self._put(ev)
        except Exception:
            log.exception("sim-uart: the simulated rig failed")
        finally:
            self._offset_ready.set()
            self._put(_END)

    def _pump_imu(self) -> None:
        while not self._stop.is_set():
            try:
                s = self.imu.read(timeout=0.2)
            except Exception:  # the source reports its own errors in status(); keep pumping
                log.exception("sim-uart: reading the IMU source")
                self._stop.wait(0.2)
                continue
            if s is not None:
                self._put(replace(s, t_ns=self._sim_ns(s.t_ns)))

    # ------------------------------------------------------------------ the IMU wizard's motions
    def set_gesture(self, name: str | None) -> dict:
        """Make the emulated chip sense a hand motion (``drivers.sim.gestures.GESTURES``) from now,
        or the simulated dive again (None). Raises ValueError on an unknown name."""
        if name is not None and name not in GESTURES:
            raise ValueError(f"motion must be one of {', '.join(GESTURES)} or none (the dive), got {name!r}")
        value = None if name is None else [name, time.monotonic_ns()]
        if self._isolated:
            self.emulator.set_motion_attr("gesture", value)
        else:
            self._local_motion.gesture = value
        self._gesture = None if value is None else (value[0], value[1])
        log.info("sim-uart: the IMU now senses %s", name or "the simulated dive")
        return self.gesture_status()

    def gesture_status(self) -> dict:
        """The hand motion the chip senses (None: the dive), seconds into it, and its length."""
        g = self._gesture
        if g is None:
            return {"gesture": None, "t_s": None, "duration_s": None, "gestures": list(GESTURES)}
        d = duration_s(g[0])
        return {"gesture": g[0], "t_s": round((time.monotonic_ns() - g[1]) * 1e-9, 1),
                "duration_s": None if d == float("inf") else d, "gestures": list(GESTURES)}

    @property
    def board_scene(self):
        """The simulated rig's checkerboard scene (for the camera wizard), or None."""
        return getattr(self._sim, "board_scene", None)

    # ------------------------------------------------------------------ Rig
    def events(self) -> Iterator[Event]:
        """Frames and UART-read IMU samples in arrival order; ends when the simulation ends."""
        while True:
            ev = self._q.get(timeout=0.2)
            if ev is None:
                if self._stop.is_set():
                    return
                continue
            if ev is _END:
                return
            yield ev

    def status(self) -> dict:
        """``state`` (the simulation's), ``camera`` (the simulated rig's status: its frames),
        ``imu`` (the live source's: rate, errors), ``emulator`` (its counters)."""
        sim = self._sim.status() if hasattr(self._sim, "status") else {}
        return {"source": "sim-uart", "state": sim.get("state", "running"), "camera": sim, "sim": sim,
                "imu": self.imu.status(),
                "emulator": self._emulator_stats(), "port": self.emulator.port,
                "dropped": self.dropped, "dropped_frames": self._q.dropped_frames}

    def _emulator_stats(self) -> dict | None:
        try:
            return dict(self.emulator.stats)
        except (RuntimeError, OSError, EOFError) as e:   # the child process is gone
            log.warning("sim-uart: emulator stats unavailable: %s", e)
            return None

    def close(self) -> None:
        self._stop.set()
        try:
            self.imu.close()
        finally:
            self.emulator.stop()
            try:
                self._sim.close()
                if self._frames is not None:
                    self._frames.close()
            finally:
                self._sim_thread.join(timeout=2.0)
                self._imu_thread.join(timeout=2.0)
