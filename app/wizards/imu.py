"""The BNO055 calibration wizard: guided steps gyro -> mag -> accel (six faces) -> system, Save/Load.

The chip calibrates itself while it moves (datasheet 3.10); the wizard tells the
operator what to do next and what it is waiting for, from the levels in each
``/imu`` sample and the measured specific force (which face of the cube is up).
Offsets are read (Save) or written (Load) through the device the runtime exposes
(``runtime.imu_device()``: ``calibration_levels()``, ``get_offsets()``, ``set_offsets(b)``).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from dataclasses import replace

import numpy as np

from app.wizards import save_calibration_parts
from core.geometry import quat_conj, quat_mul, quat_normalize
from core.units import GRAVITY_M_S2

log = logging.getLogger(__name__)

G = GRAVITY_M_S2
FACES = ("+x", "-x", "+y", "-y", "+z", "-z")  # the imu axis that points up
_FACE_AXES = {"+x": (0, 1.0), "-x": (0, -1.0), "+y": (1, 1.0), "-y": (1, -1.0),
              "+z": (2, 1.0), "-z": (2, -1.0)}

STEPS = (
    {"id": "gyro", "title": "Gyroscope", "level": "gyro",
     "do": "Lay the rig down and keep it perfectly still for a few seconds.",
     "wait": "gyro level 3"},
    {"id": "mag", "title": "Magnetometer", "level": "mag",
     "do": "Move the rig in slow figure-eights in the air, away from metal, magnets and motors.",
     "wait": "mag level 3"},
    {"id": "accel", "title": "Accelerometer", "level": "accel",
     "do": "Rest the rig on each of the six faces of a cube, a few seconds still on each, "
           "turning slowly between them.",
     "wait": "accel level 3 (and each face held still)"},
    {"id": "system", "title": "System", "level": "sys",
     "do": "Keep moving gently; the fusion reaches level 3 once the sensors above are calibrated.",
     "wait": "sys level 3"},
)

POWER_WARNING = ("The BNO055 forgets its calibration at power-off, and its magnetometer calibration "
                 "does not survive the move into water: Load the saved offsets after each power-up, "
                 "and redo the magnetometer step underwater, as the thesis found.")


class WizardError(Exception):
    """A wizard action cannot be done now (no device, nothing saved, ...); the message says why."""


class ImuWizard:
    """State machine of the BNO055 calibration wizard.

    Parameters
    ----------
    runtime : app.runtime.Runtime
        Source of ``/imu`` samples (``snapshot()["imu"]``), of the calibration in
        force (``calibration``, ``apply_calibration``) and of the device
        (``imu_device()``).
    face_hold_s : float
        Seconds a face must stay up, still, to count.
    face_tolerance_deg : float
        Largest angle between the measured specific force and the face's axis.
    still_gyro_rad_s : float
        Angular rate below which the rig counts as still.
    """

    def __init__(self, runtime, *, face_hold_s: float = 2.0, face_tolerance_deg: float = 20.0,
                 still_gyro_rad_s: float = 0.05, history_s: float = 600.0, clock=time.monotonic):
        self.runtime = runtime
        self.face_hold_s = face_hold_s
        self.face_cos = math.cos(math.radians(face_tolerance_deg))
        self.still_gyro = still_gyro_rad_s
        self.clock = clock
        self._lock = threading.Lock()
        self._history: deque[tuple[float, dict]] = deque(maxlen=int(history_s * 2))
        self._t_hist = -math.inf
        self.reset()

    # -- state -----------------------------------------------------------------------------
    def reset(self) -> None:
        with getattr(self, "_lock", threading.Lock()):
            self.started_at = self.clock()
            self.faces_done: dict[str, bool] = {f: False for f in FACES}
            self._face_since: tuple[str, float] | None = None
            self._still_since: float | None = None
            self._levels = {"sys": 0, "gyro": 0, "accel": 0, "mag": 0}
            self._reached: dict[str, bool] = {s["id"]: False for s in STEPS}
            self._q_ref: np.ndarray | None = None
            self._last: dict | None = None
            self._t_last_ns: int | None = None
            self._t_sample = 0.0
            self.last_saved: dict | None = None
            self.last_loaded: dict | None = None
            self._history.clear()

    def feed(self, rec: dict) -> None:
        """Take one ``/imu`` record (DESIGN.md fields); repeated records (same ``t_ns``) are ignored."""
        with self._lock:
            if rec is None or rec.get("t_ns") == self._t_last_ns:
                return
            self._t_last_ns = rec.get("t_ns")
            now = self.clock()
            # holds are timed on the sensor's clock: a starved feeder thread sees samples late and
            # bunched, and wall-clock gaps between them would shorten or lengthen a face's hold
            t_s = rec["t_ns"] / 1e9 if isinstance(rec.get("t_ns"), int) else now
            self._t_sample = t_s
            levels = {k: int(rec.get("calib", {}).get(k, 0)) for k in ("sys", "gyro", "accel", "mag")}
            self._levels = levels
            self._last = rec
            for s in STEPS:
                if levels[s["level"]] >= 3:
                    self._reached[s["id"]] = True
            if now - self._t_hist >= 0.5:
                self._t_hist = now
                self._history.append((now, levels))
            gyro = np.asarray(rec.get("gyro", [0, 0, 0]), float)
            still = bool(np.linalg.norm(gyro) < self.still_gyro)
            if still:
                self._still_since = self._still_since if self._still_since is not None else t_s
            else:
                self._still_since = None
            face = self.face_of(rec.get("accel", [0, 0, 0]))
            if face is None or not still:
                self._face_since = None
            elif self._face_since is None or self._face_since[0] != face:
                self._face_since = (face, t_s)
            elif t_s - self._face_since[1] >= self.face_hold_s:
                self.faces_done[face] = True

    def face_of(self, accel) -> str | None:
        """Which imu axis points up, from the specific force (m/s^2); None between faces."""
        a = np.asarray(accel, float)
        n = float(np.linalg.norm(a))
        if not 0.7 * G < n < 1.3 * G:
            return None
        u = a / n
        for face, (i, sign) in _FACE_AXES.items():
            if sign * u[i] >= self.face_cos:
                return face
        return None

    def poll(self) -> None:
        """Feed the runtime's latest sample (called by the API on every request and by a thread)."""
        self.feed(self.runtime.imu_record())

    def current_step(self) -> str:
        for s in STEPS:
            if not self._reached[s["id"]] or self._levels[s["level"]] < 3:
                return s["id"]
        return "done"

    def state(self) -> dict:
        """Everything the wizard page shows: steps, levels, history, faces, attitude, warnings."""
        self.poll()
        with self._lock:
            cur = self.current_step()
            steps = []
            for s in STEPS:
                lvl = self._levels[s["level"]]
                done = lvl >= 3
                steps.append({"id": s["id"], "title": s["title"], "do": s["do"], "waiting_for": s["wait"],
                              "level": lvl, "done": done, "reached": self._reached[s["id"]],
                              "current": s["id"] == cur})
            rec = self._last or {}
            q = rec.get("quat_wxyz")
            display = None
            if q is not None:
                qn = quat_normalize(np.asarray(q, float))
                display = qn if self._q_ref is None else quat_mul(quat_conj(self._q_ref), qn)
                display = [float(v) for v in display]
            still_s = 0.0 if self._still_since is None else self._t_sample - self._still_since
            face = self.face_of(rec.get("accel", [0, 0, 0])) if rec else None
            hold = 0.0
            if self._face_since is not None:
                hold = self._t_sample - self._face_since[1]
            return {
                "current_step": cur,
                "complete": cur == "done",
                "steps": steps,
                "levels": dict(self._levels),
                "history": {"t_s": [round(t - self.started_at, 2) for t, _ in self._history],
                            **{k: [lv[k] for _, lv in self._history]
                               for k in ("sys", "gyro", "accel", "mag")}},
                "faces": dict(self.faces_done),
                "face_up": face,
                "face_hold_s": round(hold, 2),
                "face_hold_needed_s": self.face_hold_s,
                "still_s": round(still_s, 2),
                "quat_wxyz": None if q is None else [float(v) for v in q],
                "display_quat_wxyz": display,
                "straightened": self._q_ref is not None,
                "device": self._device() is not None,
                "saved_offsets": self.runtime.calibration.imu.bno055_offsets is not None,
                "last_saved": self.last_saved,
                "last_loaded": self.last_loaded,
                "warning": POWER_WARNING,
                "simulated_motion": self._gesture_status(),
            }

    # -- the simulated hand motions (simulated rigs with an emulated chip only) ---------------
    def _rig(self):
        return getattr(self.runtime, "rig", None)

    def _gesture_status(self) -> dict | None:
        fn = getattr(self._rig(), "gesture_status", None)
        return fn() if callable(fn) else None

    def move(self, motion: str) -> dict:
        """Simulation: the emulated chip senses a hand motion (``still``, ``figure8``, ``faces``)
        from now on, or the simulated dive again (``dive``)."""
        fn = getattr(self._rig(), "set_gesture", None)
        if not callable(fn):
            raise WizardError("this source is not simulated: move the real rig by hand")
        try:
            return fn(None if motion == "dive" else motion)
        except ValueError as exc:
            raise WizardError(str(exc)) from None

    # -- actions ---------------------------------------------------------------------------
    def straighten(self) -> list[float]:
        """Zero the displayed attitude at the current orientation; returns the reference quaternion."""
        self.poll()
        with self._lock:
            q = (self._last or {}).get("quat_wxyz")
            if q is None:
                raise WizardError("no IMU sample yet: nothing to straighten to")
            self._q_ref = quat_normalize(np.asarray(q, float))
            return [float(v) for v in self._q_ref]

    def _device(self):
        try:
            return self.runtime.imu_device()
        except Exception:  # noqa: BLE001 - a missing or failing device only disables Save/Load
            log.exception("imu_device() failed")
            return None

    def save(self) -> dict:
        """Read the 22 offsets from the chip and save them with the levels into calibration.json."""
        dev = self._device()
        if dev is None:
            raise WizardError("this source has no BNO055 to read offsets from (use a live or emulated IMU)")
        offsets = bytes(dev.get_offsets())
        if len(offsets) != 22:
            raise WizardError(f"the BNO055 returned {len(offsets)} offset bytes, expected 22")
        levels = self._device_levels(dev)
        imu = replace(self.runtime.calibration.imu, bno055_offsets=offsets, levels=levels)
        path, cal = save_calibration_parts(self.runtime, imu=imu)
        self.last_saved = {"offsets": list(offsets), "levels": levels, "saved_at": cal.saved_at,
                           "path": None if path is None else str(path)}
        log.info("IMU wizard saved BNO055 offsets (levels %s) to %s", levels, path)
        return self.last_saved

    def _device_levels(self, dev) -> dict:
        try:
            lv = dev.calibration_levels()
            d = lv.to_dict() if hasattr(lv, "to_dict") else dict(lv)
            return {k: int(d.get(k, 0)) for k in ("sys", "gyro", "accel", "mag")}
        except Exception:  # noqa: BLE001 - fall back to the levels of the last sample
            log.warning("calibration_levels() failed; using the last sample's levels", exc_info=True)
            with self._lock:
                return dict(self._levels)

    def load(self) -> dict:
        """Write the offsets of the calibration in force back into the chip."""
        dev = self._device()
        if dev is None:
            raise WizardError("this source has no BNO055 to write offsets to (use a live or emulated IMU)")
        offsets = self.runtime.calibration.imu.bno055_offsets
        if offsets is None:
            raise WizardError("the calibration in force has no BNO055 offsets: Save them first")
        dev.set_offsets(bytes(offsets))
        self.last_loaded = {"offsets": list(offsets), "saved_at": self.runtime.calibration.saved_at}
        log.info("IMU wizard loaded BNO055 offsets saved at %s", self.runtime.calibration.saved_at)
        return self.last_loaded


class SourceDevice:
    """The wizard's device view of a ``LiveImuSource`` (which owns the driver in its own thread):
    levels from its latest sample, offsets read through it, and written by handing it an
    ``ImuCalibration`` to restore (its thread writes them in CONFIG mode)."""

    def __init__(self, source, runtime):
        self.source = source
        self.runtime = runtime

    def calibration_levels(self):
        s = self.source.latest()
        if s is None:
            raise WizardError("the BNO055 has sent no sample yet")
        return s.calib

    def get_offsets(self) -> bytes:
        return self.source.get_offsets()

    def set_offsets(self, b: bytes) -> None:
        self.source.set_calibration(replace(self.runtime.calibration.imu, bno055_offsets=bytes(b)))


class WizardPoller:
    """Feeds the wizard from the runtime's bus while someone is using it (stops when idle)."""

    def __init__(self, wizard: ImuWizard, idle_stop_s: float = 300.0):
        self.wizard = wizard
        self.idle_stop_s = idle_stop_s
        self._thread: threading.Thread | None = None
        self._touched = time.monotonic()
        self._lock = threading.Lock()

    def touch(self) -> None:
        """Mark the wizard in use and make sure the feeding thread runs."""
        with self._lock:
            self._touched = time.monotonic()
            if self._thread is None or not self._thread.is_alive():
                self._thread = threading.Thread(target=self._run, name="imu-wizard", daemon=True)
                self._thread.start()

    def _run(self) -> None:
        bus = self.wizard.runtime.bus
        sub = bus.subscribe(256, names={"imu"})  # woken by IMU records only; nothing else built for it
        try:
            while time.monotonic() - self._touched < self.idle_stop_s:
                item = sub.get(0.5)
                if item is not None and item[0] == "imu":
                    self.wizard.feed(item[1])
        except Exception:  # noqa: BLE001 - the wizard thread must not take anything down
            log.exception("IMU wizard feeder stopped")
        finally:
            sub.close()
