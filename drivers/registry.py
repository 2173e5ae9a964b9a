"""`--source` names -> rigs: the one table that picks simulated, emulated, live or replayed sensors.

    sim[:SCENARIO]        simulated rig (default scenario "tank"), paced in real time
    sim-uart[:SCENARIO]   simulated rig whose IMU is read through the BNO055 emulator + real driver
    live                  the BNO055 on the UART and the camera
    replay:FILE.mcap      a recording, at real time
"""

from __future__ import annotations

import logging

from calibration_store.schema import Calibration, TagMap
from core.errors import SourceError
from drivers.sources import Rig

log = logging.getLogger(__name__)


def parse_source(spec: str) -> tuple[str, str | None]:
    kind, _, arg = spec.partition(":")
    if kind not in ("sim", "sim-uart", "live", "replay"):
        raise SourceError(f"unknown source {spec!r}: use sim[:SCENARIO], sim-uart[:SCENARIO], live "
                          "or replay:FILE.mcap")
    if kind == "replay" and not arg:
        raise SourceError("replay needs a file: --source replay:FILE.mcap")
    return kind, arg or None


def open_rig(
    spec: str,
    *,
    calibration: Calibration | None = None,
    tagmap: TagMap | None = None,
    seed: int = 0,
    realtime: bool = True,
    duration_s: float | None = None,
    imu_port: str = "/dev/serial0",
    imu_baudrate: int = 115200,
    reset_pin: int | None = 18,
    camera_device: str = "auto",
    width: int = 640,
    height: int = 480,
    fps: float = 30.0,
    flip: str = "none",
    exposure_s: float | None = None,
    imu_hz: float = 100.0,
) -> Rig:
    """Build the rig named by ``spec`` (see module docstring).

    ``imu_hz`` is the IMU sample rate of the simulated rig, and the read rate of the driver on a
    BNO055 (live, sim-uart); ``exposure_s`` a fixed camera exposure time in seconds (None:
    automatic), for the live camera. A replay keeps the rates it was recorded at.
    """
    kind, arg = parse_source(spec)
    if kind == "sim":
        from drivers.sim.rig import SimRig
        from drivers.sim_board import BoardScene

        rig = SimRig(arg or "tank", seed=seed, realtime=realtime, duration_s=duration_s,
                     calibration=calibration, imu_hz=imu_hz)
        rig.board_scene = BoardScene(rig.calibration.camera, seed=seed)  # the camera wizard's board
        return rig
    if kind == "sim-uart":
        from drivers.sim_uart import SimUartRig

        return SimUartRig(arg or "tank", seed=seed, realtime=realtime, duration_s=duration_s,
                          calibration=calibration, imu_hz=imu_hz)
    if kind == "replay":
        from drivers.recording.replay import ReplayRig

        return ReplayRig(arg, speed=1.0 if realtime else None)
    # live
    from drivers.bno055.live import LiveImuSource
    from drivers.camera import open_camera
    from drivers.live_rig import LiveRig

    cal = calibration or Calibration()
    if tagmap is None:
        raise SourceError("live source needs a tag map (tags.map path in the configuration)")
    camera = open_camera(camera_device, width=width, height=height, fps=fps, flip=flip, exposure=exposure_s)
    imu = LiveImuSource(imu_port, baudrate=imu_baudrate, reset_pin=reset_pin, calibration=cal.imu,
                        rate_hz=imu_hz)
    return LiveRig(imu, camera, cal, tagmap)
