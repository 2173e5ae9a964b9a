"""A scripted BNO055 session for the wizard tests: still, figure-eight, six faces, then settled.

``ScriptedMotion(t_ns) -> ImuSample`` is what the emulated chip senses; its calibration
levels rise as a real chip's would once each movement is done.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from core.geometry import exp_so3, rotmat_to_quat
from core.samples import CalibLevels, ImuSample

G = 9.81
# R_E_imu with the named imu axis pointing up (E: z up)
FACE_R = {
    "+z": np.eye(3),
    "-z": exp_so3(np.array([np.pi, 0.0, 0.0])),
    "+x": exp_so3(np.array([0.0, -np.pi / 2, 0.0])),
    "-x": exp_so3(np.array([0.0, np.pi / 2, 0.0])),
    "+y": exp_so3(np.array([np.pi / 2, 0.0, 0.0])),
    "-y": exp_so3(np.array([-np.pi / 2, 0.0, 0.0])),
}
FACE_ORDER = ("+z", "-z", "+x", "-x", "+y", "-y")


class ScriptedMotion:
    """Phases (s): still [0, still_s), figure-eight [.., +eight_s), faces (face_s each), settled."""

    def __init__(self, still_s: float = 1.5, eight_s: float = 2.0, face_s: float = 1.6, seed: int = 0):
        self.still_s, self.eight_s, self.face_s = still_s, eight_s, face_s
        self.t0: int | None = None
        self.rng = np.random.default_rng(seed)

    def restart(self) -> None:
        """Begin the script again at the next sample (when the test presses Start, not at boot)."""
        self.t0 = None

    @property
    def total_s(self) -> float:
        return self.still_s + self.eight_s + 6 * self.face_s + 1.0

    def phase(self, t: float) -> tuple[str, float]:
        if t < self.still_s:
            return "still", t
        t -= self.still_s
        if t < self.eight_s:
            return "eight", t
        t -= self.eight_s
        if t < 6 * self.face_s:
            return FACE_ORDER[int(t // self.face_s)], t % self.face_s
        return "settled", t - 6 * self.face_s

    def __call__(self, t_ns: int) -> ImuSample:
        if self.t0 is None:
            self.t0 = t_ns
        t = (t_ns - self.t0) / 1e9
        name, tp = self.phase(t)
        gyro = self.rng.normal(0.0, 0.002, 3)
        if name == "eight":
            w = 2 * np.pi / self.eight_s
            rv = np.array([0.5 * np.sin(w * tp), 0.5 * np.sin(2 * w * tp), 0.3 * tp])
            R = exp_so3(rv)
            gyro = np.array([0.5 * w * np.cos(w * tp), 1.0 * w * np.cos(2 * w * tp), 0.3])
        elif name in FACE_R:
            R = FACE_R[name]
        elif name == "settled":
            R = FACE_R["-y"]
        else:
            R = np.eye(3)
        grav = R.T @ np.array([0.0, 0.0, G])
        accel = grav + self.rng.normal(0.0, 0.02, 3)
        gyro_lvl = 3 if t > 0.8 * self.still_s else 0
        mag_lvl = 3 if t > self.still_s + 0.8 * self.eight_s else (1 if t > self.still_s else 0)
        faces_done = 0 if name in ("still", "eight") else (6 if name == "settled" else FACE_ORDER.index(name))
        accel_lvl = 3 if name == "settled" else min(2, faces_done // 2)
        sys_lvl = 3 if name == "settled" and tp > 0.3 else min(gyro_lvl, mag_lvl, 2)
        return ImuSample(t_ns=t_ns, accel=accel, gyro=gyro, mag=R.T @ np.array([20.0, 0.0, -40.0]),
                         quat_wxyz=rotmat_to_quat(R), gravity=grav, lin_accel=accel - grav, temp_c=24.0,
                         calib=CalibLevels(sys_lvl, gyro_lvl, accel_lvl, mag_lvl))


@dataclass
class EmulatedServer:
    url: str
    runtime: object
    emulator: object
    motion: ScriptedMotion
    store: object
    server: object
    thread: threading.Thread

    def close(self) -> None:
        from tests.app.live_server import stop_wsgi_server

        stop_wsgi_server(self.server, self.thread)
        self.runtime.stop()
        self.emulator.stop()


def start_emulated_server(config_dir: Path, token: str, face_hold_s: float = 1.0,
                          motion: ScriptedMotion | None = None) -> EmulatedServer:
    """Emulated BNO055 on a pty (scripted motion) -> real driver -> live rig -> runtime -> waitress."""
    from app.compose import build_runtime
    from app.config import Config
    from app.server import create_app, create_wsgi_server
    from calibration_store.schema import Calibration, TagMap
    from calibration_store.store import CalibrationStore
    from drivers.bno055.emulator import Bno055Emulator
    from drivers.bno055.live import LiveImuSource
    from drivers.live_rig import LiveRig
    from tests.app.live_server import free_port

    motion = motion or ScriptedMotion()
    emu = Bno055Emulator(motion, autocal_s=None, boot_s=0.05).start()
    store = CalibrationStore(config_dir / "calibration.json")
    rig = LiveRig(LiveImuSource(emu.port, calibration=None), None, Calibration(), TagMap())
    rt = build_runtime(Config(), rig, store=store)
    rt.start()
    app = create_app(overrides={"AUTH": True, "API_TOKEN": token, "CONFIG_DIR": str(config_dir),
                      "IMU_WIZARD_FACE_HOLD_S": face_hold_s}, runtime=rt)
    port = free_port()
    server = create_wsgi_server(app, "127.0.0.1", port)
    th = threading.Thread(target=server.run, daemon=True)
    th.start()
    return EmulatedServer(f"http://127.0.0.1:{port}", rt, emu, motion, store, server, th)
