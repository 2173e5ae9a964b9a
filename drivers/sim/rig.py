"""``SimRig``: the simulated sensor head (rendered camera + BNO055 model) behind ``drivers.sources.Rig``.

Timing, as on the Pi: IMU samples arrive when they are taken (every ``1/imu_hz``);
a frame exposed (midpoint) at true time ``t`` arrives at ``t + frame_latency_s``,
after the IMU samples up to then. All times are integer ns on one monotonic clock
starting at ``t0_ns`` (1 s). With a camera-IMU time offset (``Extrinsics.time_offset_s``,
``t_imu = t_cam + offset``, the convention of the calibration schema) a frame exposed at true
time ``t`` is stamped ``t - offset``: a positive offset means the camera's stamps run early,
a negative one that they lag the exposure by ``-offset``.

``realtime=True`` paces events on the wall clock (for ``serve``; late frames are dropped
like a real camera's, leaving gaps in ``seq``); otherwise events come as fast as they
can be made (tests, ``simulate``).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Iterator

import numpy as np

from calibration_store.schema import Calibration, TagMap
from core.geometry import Pose
from core.samples import Event, Frame
from drivers.sim.imu_model import ImuModel, ImuNoiseParams
from drivers.sim.render import render_planes
from drivers.sim.scenarios import Scenario, get_scenario
from drivers.sources import RateMeter

log = logging.getLogger(__name__)

T0_NS = 1_000_000_000
_DROP_AFTER_FRAMES = 2.0  # realtime: a frame later than this many periods is dropped


class SimRig:
    """A simulated rig.

    Parameters
    ----------
    scenario : str or Scenario
        A name for ``drivers.sim.scenarios.get_scenario`` or a ready scenario.
    seed : int
        Repeats noise, biases and the scenario's small variations.
    duration_s : float or None
        Length of the run, s. None: the scenario's default, or (``realtime``) until ``close()``.
    realtime : bool
        Pace events on the wall clock.
    fps : float
        Camera frame rate, Hz.
    imu_hz : float
        IMU output rate, Hz.
    frame_latency_s : float
        Delay from a frame's exposure to its arrival, s.
    water : bool or None
        Water effects on/off (None: the scenario's default).
    calibration : Calibration or None
        The rig's true calibration: frames are rendered with its camera, the IMU rides
        on its ``T_imu_cam``, its ``time_offset_s`` shifts frame stamps. None: the
        scenario's camera and the default extrinsics.
    imu_noise : ImuNoiseParams or None
        IMU noise (None: BNO055-like defaults).
    """

    def __init__(
        self,
        scenario: str | Scenario = "tank",
        *,
        seed: int = 0,
        duration_s: float | None = None,
        realtime: bool = False,
        fps: float = 30.0,
        imu_hz: float = 100.0,
        frame_latency_s: float = 0.035,
        water: bool | None = None,
        calibration: Calibration | None = None,
        imu_noise: ImuNoiseParams | None = None,
    ):
        for name, v in (("fps", fps), ("imu_hz", imu_hz)):
            if not (isinstance(v, int | float) and np.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be > 0, got {v!r}")
        if not (np.isfinite(frame_latency_s) and 0 <= frame_latency_s < 10):
            raise ValueError(f"frame_latency_s must be in [0, 10) s, got {frame_latency_s!r}")
        if duration_s is not None and not (np.isfinite(duration_s) and duration_s >= 0):
            raise ValueError(f"duration_s must be >= 0 or None, got {duration_s!r}")
        self.scenario = get_scenario(scenario, seed) if isinstance(scenario, str) else scenario
        self.seed = int(seed)
        self.calibration: Calibration = (calibration if calibration is not None
                                         else Calibration(camera=self.scenario.camera))
        # the map the rig reports: a scenario may hand out a hand-measured one while drawing the truth
        recorded = self.scenario.recorded_tagmap
        self.tagmap: TagMap = recorded if recorded is not None else self.scenario.tagmap
        self.realtime = bool(realtime)
        if duration_s is None and not realtime:
            duration_s = self.scenario.duration_s
        self.duration_s = duration_s
        self.fps = float(fps)
        self.imu_hz = float(imu_hz)
        self.frame_latency_s = float(frame_latency_s)
        water_on = self.scenario.water_on if water is None else bool(water)
        self.water = self.scenario.water if water_on else None
        self.t0_ns = T0_NS
        self.imu = ImuModel(self.scenario.trajectory, self.calibration.extrinsics, seed=self.seed,
                            rate_hz=self.imu_hz, t0_ns=self.t0_ns,
                            noise=imu_noise if imu_noise is not None else self.scenario.imu_noise)
        self._stop = threading.Event()
        self._state = "idle"
        self._frames = 0
        self._samples = 0
        self._dropped = 0
        self._render_ms = 0.0
        self._sim_t_ns = self.t0_ns
        self._frame_rate = RateMeter()
        self._imu_rate = RateMeter()
        self._lock = threading.Lock()
        log.info("sim rig: scenario %s seed %d, %s, %.0f fps, %.0f Hz IMU, water %s", self.scenario.name,
                 self.seed, "real time" if realtime else "as fast as possible", self.fps, self.imu_hz,
                 "on" if self.water else "off")

    @property
    def imu_model(self) -> ImuModel:
        """The IMU model (``sample(t_ns)``), e.g. for a BNO055 emulator fed from this rig."""
        return self.imu

    # -- truth ---------------------------------------------------------------------------------

    def ground_truth(self, t_ns: int) -> Pose:
        """True ``T_world_cam`` at monotonic time ``t_ns``."""
        return self.scenario.trajectory.state((int(t_ns) - self.t0_ns) * 1e-9).T_world_cam

    def render(self, T_world_cam: Pose, rng: np.random.Generator | None = None) -> np.ndarray:
        """The frame the rig's camera sees at ``T_world_cam``, (h, w) uint8."""
        return render_planes(self.calibration.camera, T_world_cam, self.scenario.planes(),
                             background=self.scenario.background, water=self.water, rng=rng)

    # -- the Rig protocol ------------------------------------------------------------------------

    def events(self) -> Iterator[Event]:
        """ImuSample and Frame events in arrival order, until the duration ends or ``close()``."""
        if self._stop.is_set():
            return
        with self._lock:
            self._state = "running"
        imu_period = self.imu.period_ns
        latency_ns = int(round(self.frame_latency_s * 1e9))
        offset_ns = int(round(self.calibration.extrinsics.time_offset_s * 1e9))
        end_ns = None if self.duration_s is None else self.t0_ns + int(round(self.duration_s * 1e9))
        frame_period_s = 1.0 / self.fps
        k = j = 0
        wall0 = time.monotonic()
        try:
            while not self._stop.is_set():
                t_imu = self.t0_ns + k * imu_period
                t_exp = self.t0_ns + int(round(j * 1e9 / self.fps))  # true exposure midpoint
                imu_live = end_ns is None or t_imu < end_ns
                frame_live = end_ns is None or t_exp < end_ns
                if not imu_live and not frame_live:
                    break
                take_imu = imu_live and (not frame_live or t_imu <= t_exp + latency_ns)
                arrival_ns = t_imu if take_imu else t_exp + latency_ns
                if self.realtime:
                    late_s = time.monotonic() - (wall0 + (arrival_ns - self.t0_ns) * 1e-9)
                    if late_s < 0:
                        if self._stop.wait(-late_s):
                            break
                    elif not take_imu and late_s > _DROP_AFTER_FRAMES * frame_period_s:
                        j += 1
                        with self._lock:
                            self._dropped += 1
                        continue
                if take_imu:
                    ev: Event = self.imu.sample(t_imu)
                    k += 1
                    with self._lock:
                        self._samples += 1
                        self._imu_rate.tick()
                        self._sim_t_ns = t_imu
                else:
                    ev = self._make_frame(j, t_exp, offset_ns)
                    j += 1
                yield ev
            with self._lock:
                if self._state == "running":
                    self._state = "closed" if self._stop.is_set() else "finished"
        except GeneratorExit:
            with self._lock:
                if self._state == "running":
                    self._state = "stopped"
            raise
        except Exception:
            log.exception("sim rig failed")
            with self._lock:
                self._state = "error"
            raise

    def _make_frame(self, seq: int, t_exp_ns: int, offset_ns: int) -> Frame:
        T_true = self.ground_truth(t_exp_ns)
        c = time.perf_counter()
        image = self.render(T_true, np.random.default_rng([self.seed, 0xF4A3E, seq]))
        ms = (time.perf_counter() - c) * 1e3
        with self._lock:
            self._frames += 1
            self._render_ms = ms if self._frames == 1 else 0.9 * self._render_ms + 0.1 * ms
            self._frame_rate.tick()
            self._sim_t_ns = t_exp_ns
        return Frame(t_ns=t_exp_ns - offset_ns, image=image, seq=seq, T_world_cam_true=T_true)

    def status(self) -> dict:
        """State and counters for ``/api/v1/status``."""
        with self._lock:
            return {
                "source": "sim",
                "state": self._state,
                "scenario": self.scenario.name,
                "seed": self.seed,
                "realtime": self.realtime,
                "water": self.water is not None,
                "fps": self._frame_rate.hz(),
                "imu_hz": self._imu_rate.hz(),
                "fps_nominal": self.fps,
                "imu_hz_nominal": self.imu_hz,
                "frames": self._frames,
                "samples": self._samples,
                "dropped_frames": self._dropped,
                "render_ms": round(self._render_ms, 2),
                "sim_time_s": round((self._sim_t_ns - self.t0_ns) * 1e-9, 3),
                "duration_s": self.duration_s,
            }

    def close(self) -> None:
        """Stop ``events()`` promptly (safe from any thread, idempotent)."""
        self._stop.set()
        with self._lock:
            if self._state in ("idle", "running"):
                self._state = "closed"

    def with_calibration(self, calibration: Calibration) -> SimRig:
        """A fresh rig like this one but with another true calibration."""
        return SimRig(self.scenario, seed=self.seed, duration_s=self.duration_s, realtime=self.realtime,
                      fps=self.fps, imu_hz=self.imu_hz, frame_latency_s=self.frame_latency_s,
                      water=self.water is not None, calibration=calibration, imu_noise=self.imu.noise)


__all__ = ["SimRig", "T0_NS"]
