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
    once the simulated rig's clock is known."""

    def __init__(self, model: Callable[[int], ImuSample]):
        self.model = model
        self.offset_ns = 0

    def __call__(self, mono_ns: int) -> ImuSample:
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
                 isolated: bool | None = None, imu_hz: float = reg.FUSION_RATE_HZ, frames=None,
                 clock_error: float = 0.0, stamping: str = "chip", reader_process: bool | None = None):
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
                  "mount_axis": (imu_cal.axis_config, imu_cal.axis_sign)}
        # the emulator first (its process takes a while to start), then the simulation, whose
        # first event fixes the clock offset; the chip samples no motion before the host opens it
        try:
            if isolated:
                cal = calibration.to_dict() if calibration is not None else None
                self.emulator = EmulatorProcess("drivers.sim_uart:sim_imu_motion", [scenario, seed, cal],
                                                **emu_kw)
            else:
                self.emulator = Bno055Emulator(self._motion, **emu_kw).start()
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

    def _motion(self, mono_ns: int) -> ImuSample:
        """What the emulated chip senses at monotonic ``mono_ns``: the sim's IMU model then."""
        return self._model(self._sim_ns(mono_ns))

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
