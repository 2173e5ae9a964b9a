"""A runtime-like object over the simulated board camera for the camera wizard tests."""

from __future__ import annotations

import threading

import numpy as np

from calibration_store.schema import Calibration, CameraCalibration
from drivers.sim_board import SimBoardCamera

# The simulated camera's truth: the thesis's K (eq. 4.1) with a wide-angle distortion.
TRUE_CAMERA = CameraCalibration()
# What calibration.json holds before the wizard runs: deliberately wrong intrinsics.
START_CAMERA = CameraCalibration(K=np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]]),
                                 dist=np.zeros(5), flip="both")


class BoardRuntime:
    """The parts of ``app.runtime.Runtime`` the wizard uses, fed by a ``SimBoardCamera``.

    ``lockstep=True`` renders the next frame only once the previous one was taken, so a
    session sees every frame of the script in order (deterministic); otherwise frames
    run at the camera's pace and slow readers skip some, as on the real server.
    """

    def __init__(self, camera: SimBoardCamera, store=None, *, lockstep: bool = True):
        self.camera = camera
        self.store = store
        self.calibration = Calibration(camera=START_CAMERA)
        self.applied: list[Calibration] = []
        self.lockstep = lockstep
        self._cv = threading.Condition()
        self._seq = 0
        self._taken = 0
        self._latest = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True, name="board-runtime")
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            if self.lockstep:
                with self._cv:
                    while self._taken < self._seq and not self._stop.is_set():
                        self._cv.wait(0.2)
            frame = self.camera.read(timeout=0.5)
            if frame is None:
                if self.camera.status()["state"] != "running":
                    return
                continue
            with self._cv:
                self._seq += 1
                self._latest = (frame, [])
                self._cv.notify_all()

    @property
    def finished(self) -> bool:
        return not self._thread.is_alive()

    def latest_frame(self):
        with self._cv:
            return self._latest

    def wait_frame(self, after_seq: int, timeout: float = 1.0):
        with self._cv:
            if self._seq <= after_seq:
                self._cv.wait(timeout)
            if self._seq <= after_seq or self._latest is None:
                return None
            self._taken = max(self._taken, self._seq)
            self._cv.notify_all()
            return self._seq, self._latest[0], self._latest[1]

    def apply_calibration(self, calibration: Calibration, *, save: bool = True):
        path = None
        if save and self.store is not None:
            path = self.store.save(calibration)
        self.calibration = calibration
        self.applied.append(calibration)
        return path

    def stop(self) -> None:
        self._stop.set()
        self.camera.close()
        with self._cv:
            self._cv.notify_all()
        self._thread.join(timeout=3)


def quick_camera(board=None, *, seed: int = 1, hold: int = 4, move: int = 4, **kw) -> SimBoardCamera:
    """The simulated camera over the operator script with short holds (a still board gives one
    sample on its second frame; the rest are 'too similar' rejections), not paced in real time."""
    from core.board import BoardSpec
    from drivers.sim_board import operator_script

    board = board or BoardSpec()
    script = operator_script(board, TRUE_CAMERA, seed=seed, hold=hold, move=move)
    kw.setdefault("realtime", False)
    return SimBoardCamera(board, TRUE_CAMERA, script=script, seed=seed, **kw)
