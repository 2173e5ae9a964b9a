"""The camera-calibration wizard session: collect good board views from live frames, calibrate, accept.

States::

    idle --start--> collecting --calibrate--> result --accept--> accepted
                        ^  |                    |  \\--drop--> result (recalibrated)
                        |  +------cancel--------+--cancel--> cancelled
                        +--------start / resume (from result: collect more)

A worker thread takes the newest frame from the runtime (``wait_frame``), finds the
board, rejects it when it is blurred, moving or too like a kept sample (ROS's L1 > 0.2
rule over X, Y, size, skew), keeps it otherwise, and updates progress, the coverage
map and the guidance. ``Accept`` puts the new intrinsics into calibration.json through
the runtime (atomic, with history); ``Cancel`` leaves the calibration as it was.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass, field

import cv2
import numpy as np

from app.overlay import draw_text
from app.wizards import save_calibration_parts
from app.wizards.camera_guidance import CoverageGoal, assess, draw_view
from calibration_store.schema import Calibration, CameraCalibration
from core.board import BoardSpec
from core.samples import Frame
from fusion.camera_board import BoardView, detect_board
from fusion.camera_solve import CalibrationError, CalibrationResult, calibrate
from fusion.view_quality import (
    NOVELTY_L1,
    CoverageMap,
    corner_motion,
    edge_width_px,
    is_novel,
    lean_directions,
    progress,
    sample_params,
    sharpness,
    tilt_direction,
)

log = logging.getLogger(__name__)

STATES = ("idle", "collecting", "calibrating", "result", "accepted", "cancelled")


class WizardError(Exception):
    """A request that the wizard's current state does not allow; ``status`` is the HTTP code."""

    def __init__(self, message: str, status: int = 409):
        super().__init__(message)
        self.status = status


@dataclass(frozen=True)
class WizardOptions:
    """Quality gates of a sample.

    Attributes
    ----------
    max_edge_width_px : float
        Blur gate: ``edge_width_px`` over the board (about 0.9 sharp; 1.8 is a ~1.2 px blur).
    max_motion_px : float
        Mean corner displacement from the previous frame, px (the board must be held still).
    novelty_l1 : float
        ROS rule: L1 distance in (X, Y, size, skew) to every kept sample must exceed this.
    max_samples : int
        Stop keeping samples beyond this many.
    min_charuco_corners : int
        ChArUco partial views need at least this many corners.
    goal : CoverageGoal
        What "good enough" means.
    """

    max_edge_width_px: float = 1.8
    max_motion_px: float = 1.0
    novelty_l1: float = NOVELTY_L1
    max_samples: int = 50
    min_charuco_corners: int = 12
    goal: CoverageGoal = field(default_factory=CoverageGoal)


@dataclass
class Sample:
    """One kept view."""

    id: int
    view: BoardView
    params: np.ndarray
    t_ns: int
    sharpness: float
    edge_width_px: float
    thumbnail_jpeg: bytes
    tilt: np.ndarray | None = None

    def to_dict(self) -> dict:
        return {"id": self.id, "params": dict(zip(("X", "Y", "size", "skew"), map(float, self.params),
                                                  strict=True)),
                "tilt": None if self.tilt is None else [round(float(v), 3) for v in self.tilt],
                "n_corners": len(self.view), "t_ns": self.t_ns, "sharpness": round(self.sharpness, 1),
                "edge_width_px": round(self.edge_width_px, 3)}


def _jpeg(image: np.ndarray, quality: int = 80) -> bytes:
    ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    return buf.tobytes()


class CameraWizard:
    """One calibration session over a runtime's live frames.

    Parameters
    ----------
    runtime : app.runtime.Runtime (or alike)
        Uses ``wait_frame(after_seq, timeout) -> (seq, Frame, detections) | None``,
        ``latest_frame()``, ``calibration`` and ``apply_calibration(cal)``.
    options : WizardOptions
    """

    def __init__(self, runtime, options: WizardOptions | None = None):
        self.runtime = runtime
        self.options = options or WizardOptions()
        self._lock = threading.RLock()
        self._state = "idle"
        self._board = BoardSpec()
        self._samples: list[Sample] = []
        self._next_id = 0
        self._coverage: CoverageMap | None = None
        self._image_size: tuple[int, int] | None = None
        self._prev_view: BoardView | None = None
        self._last: dict | None = None
        self._last_frame: Frame | None = None
        self._last_view: BoardView | None = None
        self._frames_seen = 0
        self._rejects: dict[str, int] = {}
        self._result: CalibrationResult | None = None
        self._result_ids: list[int] = []
        self._error: str | None = None
        self._saved: dict | None = None
        self._worker: threading.Thread | None = None
        self._stop = threading.Event()
        self._frame_seq = 0
        self._undistort_maps = None

    # -- lifecycle ------------------------------------------------------------------------
    @property
    def state(self) -> str:
        return self._state

    def start(self, board: BoardSpec | None = None, *, worker: bool = True) -> dict:
        """Begin a new session (discarding any unsaved one) and start ingesting live frames."""
        with self._lock:
            if self._state == "calibrating":
                raise WizardError("a calibration is running; wait for its result")
            self._state = "idle"  # the worker (if any) stops taking frames
        self._stop_worker()  # joined outside the lock: the worker may be waiting for it
        with self._lock:
            self._board = board or BoardSpec()
            self._samples, self._next_id = [], 0
            self._coverage, self._image_size = None, None
            self._prev_view = self._last_view = None
            self._last, self._frames_seen, self._rejects = None, 0, {}
            self._result, self._result_ids, self._error, self._saved = None, [], None, None
            self._undistort_maps = None
            self._state = "collecting"
            scene = self._scene()
            if scene is not None:  # a simulated rig: show it the board the session asks for
                scene.enter(self._board)
            log.info("camera wizard started: %s", self._board.to_dict())
            if worker:
                self._start_worker()
            return self.status()

    def resume(self) -> dict:
        """From a result: go back to collecting more views (the samples are kept)."""
        with self._lock:
            if self._state != "result":
                raise WizardError(f"can only resume collecting from a result, state is {self._state!r}")
            self._state = "collecting"
            self._prev_view = None
            self._start_worker()
            return self.status()

    def cancel(self) -> dict:
        """Abandon the session; calibration.json is left as it was."""
        with self._lock:
            if self._state in ("idle", "accepted", "cancelled"):
                return self.status()
            if self._state == "calibrating":
                raise WizardError("a calibration is running; cancel once its result is in")
            self._state = "cancelled"
            self._result = None
            log.info("camera wizard cancelled (calibration unchanged)")
        self._stop_worker()
        self._leave_scene()
        return self.status()

    def close(self) -> None:
        self._stop_worker()
        self._leave_scene()

    # -- the simulated board (simulated rigs only) -------------------------------------------
    def _scene(self):
        """The rig's simulated checkerboard (``drivers.sim_board.BoardScene``), or None on hardware."""
        return getattr(getattr(self.runtime, "rig", None), "board_scene", None)

    def _leave_scene(self) -> None:
        scene = self._scene()
        if scene is not None:
            scene.leave()

    def move_board(self, place: str, tilt: str, distance: str) -> dict:
        """Simulation: hold the simulated board at ``place``, tilted ``tilt``, at ``distance``."""
        scene = self._scene()
        if scene is None:
            raise WizardError("this source has no simulated board: show a real one to the camera", 404)
        with self._lock:
            if self._state != "collecting":
                raise WizardError(f"the board is shown only while collecting views, state is {self._state!r}")
        try:
            scene.move(place, tilt, distance)
        except ValueError as exc:
            raise WizardError(str(exc), 400) from None
        return self.status()

    def _start_worker(self) -> None:
        if self._worker is not None and self._worker.is_alive():
            return
        self._stop.clear()
        self._worker = threading.Thread(target=self._run, name="seapose-camera-wizard", daemon=True)
        self._worker.start()

    def _stop_worker(self) -> None:
        self._stop.set()
        w = self._worker
        if w is not None and w is not threading.current_thread():
            w.join(timeout=3.0)
        self._worker = None

    def _run(self) -> None:
        while not self._stop.is_set() and self._state == "collecting":
            try:
                got = self.runtime.wait_frame(self._frame_seq, timeout=0.5)
            except Exception:  # noqa: BLE001 - the session survives a failing source
                log.exception("camera wizard: reading frames")
                self._stop.wait(0.5)
                continue
            if got is None:
                continue
            seq, frame = got[0], got[1]
            self._frame_seq = seq
            try:
                self.ingest(frame)
            except Exception as exc:  # noqa: BLE001
                log.exception("camera wizard: processing a frame")
                with self._lock:
                    self._error = f"{type(exc).__name__}: {exc}"

    # -- frames ---------------------------------------------------------------------------
    def _reject(self, reason: str, code: str, **extra) -> dict:
        self._rejects[code] = self._rejects.get(code, 0) + 1
        verdict = {"accepted": False, "code": code, "reason": reason}
        verdict.update(extra)
        return verdict

    def ingest(self, frame: Frame) -> dict:
        """Judge one frame; keep it as a sample if it passes. Returns the verdict shown to the operator."""
        gray = frame.gray
        size = (int(gray.shape[1]), int(gray.shape[0]))
        view = detect_board(gray, self._board, fast=True)
        with self._lock:
            if self._state != "collecting":
                return {"accepted": False, "code": "not_collecting", "reason": f"wizard is {self._state}"}
            self._frames_seen += 1
            self._last_frame, self._last_view = frame, view
            if self._image_size is None:
                self._image_size = size
                self._coverage = CoverageMap(size)
            verdict = self._judge(gray, size, view, frame.t_ns)
            self._prev_view = view
            self._last = verdict
            return verdict

    def _judge(self, gray: np.ndarray, size: tuple[int, int], view: BoardView | None, t_ns: int) -> dict:
        o = self.options
        b = self._board
        if size != self._image_size:
            return self._reject(f"image size changed to {size[0]}x{size[1]} (session started at "
                                f"{self._image_size[0]}x{self._image_size[1]}): start again", "size")
        if view is None:
            what = (f"{b.cols}x{b.rows} checkerboard" if b.kind == "checkerboard" else "ChArUco board")
            return self._reject(f"no {what} found: show all of it, flat and well lit", "no_board")
        if b.kind == "charuco" and len(view) < o.min_charuco_corners:
            return self._reject(f"only {len(view)} ChArUco corners seen (need {o.min_charuco_corners})",
                                "few_corners")
        motion = corner_motion(view, self._prev_view)
        ew = edge_width_px(gray, view.corners)
        sharp = sharpness(gray, view.corners)
        params = sample_params(view, b, size)
        common = {"motion_px": None if motion is None else round(motion, 2), "edge_width_px": round(ew, 2),
                  "sharpness": round(sharp, 1),
                  "params": None if params is None else [round(float(p), 3) for p in params]}
        if motion is None or motion > o.max_motion_px:
            m = "moving" if motion is not None else "just appeared"
            return self._reject(f"board {m}: hold it still" + (f" ({motion:.1f} px/frame)" if motion else ""),
                                "moving", **common)
        if ew > o.max_edge_width_px:
            return self._reject(f"image blurred (edge width {ew:.2f} px > {o.max_edge_width_px}): "
                                "hold still, check focus and light", "blurred", **common)
        if params is None:
            return self._reject("board seen too partially to judge its position", "few_corners", **common)
        if len(self._samples) >= o.max_samples:
            return self._reject(f"{o.max_samples} samples kept already: press Calibrate", "full", **common)
        kept = [s.params for s in self._samples]
        tilt = tilt_direction(view, b)
        seen_leans = set().union(*[lean_directions(s.tilt, o.goal.tilt_lean) for s in self._samples]) \
            if self._samples else set()
        new_lean = bool(lean_directions(tilt, o.goal.tilt_lean) - seen_leans)
        # ROS's rule, plus: a view leaning a way no kept view leans is new even when its
        # (X, Y, size, skew) match one (skew cannot tell top-away from bottom-away).
        if not is_novel(params, kept, o.novelty_l1) and not new_lean:
            d = [float(np.abs(params - k).sum()) for k in kept]
            j = int(np.argmin(d))
            return self._reject(f"too like sample {self._samples[j].id} (L1 {d[j]:.2f} <= {o.novelty_l1}): "
                                "move or tilt the board", "similar", **common)
        thumb = cv2.resize(draw_view(gray, view, b), (160, int(round(160 * size[1] / size[0]))),
                           interpolation=cv2.INTER_AREA)
        sample = Sample(self._next_id, view, params, int(t_ns), sharp, ew, _jpeg(thumb, 70), tilt)
        self._next_id += 1
        self._samples.append(sample)
        self._coverage.add(view.corners)
        log.info("camera wizard: sample %d kept %s", sample.id, np.round(params, 2))
        why = " (a new tilt direction)" if new_lean and not is_novel(params, kept, o.novelty_l1) else ""
        return {"accepted": True, "code": "kept", "reason": f"kept as sample {sample.id}{why}",
                "sample_id": sample.id, **common}

    # -- reading ---------------------------------------------------------------------------
    def status(self) -> dict:
        """Everything the page shows: state, progress bars, coverage, guidance, last verdict, result."""
        with self._lock:
            kept = [s.params for s in self._samples]
            cov = self._coverage
            tilts = [s.tilt for s in self._samples]
            good, tips = (False, []) if cov is None else assess(kept, cov, self.options.goal, tilts)
            if cov is None and self._state == "collecting":
                tips = ["Waiting for camera frames..."]
            return {
                "state": self._state,
                "board": self._board.to_dict(),
                "image_size": None if self._image_size is None else list(self._image_size),
                "frames_seen": self._frames_seen,
                "n_samples": len(self._samples),
                "samples": [s.to_dict() for s in self._samples],
                "progress": progress(kept),
                "coverage": None if cov is None else cov.to_dict(),
                "good_enough": good,
                "guidance": tips,
                "last": self._last,
                "rejected": dict(self._rejects),
                "result": None if self._result is None else self._result_dict(),
                "saved": self._saved,
                "error": self._error,
                "simulated_board": None if self._scene() is None else self._scene().status(),
                "options": {"max_edge_width_px": self.options.max_edge_width_px,
                            "max_motion_px": self.options.max_motion_px,
                            "novelty_l1": self.options.novelty_l1},
            }

    def _result_dict(self) -> dict:
        r = self._result
        d = r.to_dict()
        for v, sid in zip(d["views"], self._result_ids, strict=True):
            v["sample_id"] = sid
        d["outlier_sample_ids"] = [self._result_ids[i] for i in r.outliers()]
        cur = self.runtime.calibration.camera
        d["current"] = {"K": cur.K.tolist(), "dist": [float(v) for v in cur.dist], "rms_px": cur.rms_px}
        return d

    def sample_thumbnail(self, sample_id: int) -> bytes | None:
        with self._lock:
            for s in self._samples:
                if s.id == sample_id:
                    return s.thumbnail_jpeg
        return None

    def annotated_jpeg(self) -> bytes | None:
        """The newest frame the wizard judged, corners drawn (green: kept/acceptable, orange: rejected)."""
        with self._lock:
            frame, view, last = self._last_frame, self._last_view, self._last
        if frame is None:
            got = self.runtime.latest_frame()
            if got is None:
                return None
            frame, view, last = got[0], None, None
        ok = bool(last and (last.get("accepted") or last.get("code") == "similar"))
        img = draw_view(frame.image, view, self._board, ok_colour=ok)
        if last:
            colour = (0, 200, 0) if last.get("accepted") else (0, 140, 255)
            draw_text(img, last["reason"][:70], (8, 20), 0.5, colour)
        return _jpeg(img)

    def undistorted_jpeg(self) -> bytes | None:
        """The newest live frame undistorted with the result's intrinsics (None before a result)."""
        with self._lock:
            r = self._result
            maps = self._undistort_maps
        if r is None:
            return None
        got = self.runtime.latest_frame()
        if got is None:
            return None
        image = got[0].image
        size = (image.shape[1], image.shape[0])
        if maps is None or maps[0] != size:
            newK, _ = cv2.getOptimalNewCameraMatrix(r.K, r.dist, size, 0.0, size)
            m1, m2 = cv2.initUndistortRectifyMap(r.K, r.dist, None, newK, size, cv2.CV_16SC2)
            maps = (size, m1, m2)
            with self._lock:
                self._undistort_maps = maps
        return _jpeg(cv2.remap(image, maps[1], maps[2], cv2.INTER_LINEAR))

    # -- calibrate / drop / accept ---------------------------------------------------------
    def calibrate(self, *, force: bool = False) -> dict:
        """Solve from the kept samples. Refused (409) unless coverage is good enough or ``force``."""
        with self._lock:
            if self._state not in ("collecting", "result"):
                raise WizardError(f"nothing to calibrate in state {self._state!r}: start first")
            kept = [s.params for s in self._samples]
            tilts = [s.tilt for s in self._samples]
            good, tips = (assess(kept, self._coverage, self.options.goal, tilts) if self._coverage
                          else (False, []))
            if len(self._samples) < 4:
                raise WizardError(f"need at least 4 samples, have {len(self._samples)}")
            if not good and not force:
                raise WizardError("coverage is not good enough yet: " + " ".join(tips[:2]) +
                                  " (send force=true to calibrate anyway)")
            self._state = "calibrating"  # the worker stops taking frames
            samples = list(self._samples)
            board, size = self._board, self._image_size
        self._stop_worker()
        t0 = time.monotonic()
        try:
            names = [f"sample {s.id}" for s in samples]
            result = calibrate([s.view for s in samples], board, size, names=names)
        except CalibrationError as e:
            with self._lock:
                self._state = "collecting"
                self._error = str(e)
                self._start_worker()
            raise WizardError(f"calibration failed: {e}", 422) from None
        with self._lock:
            self._result = result
            self._result_ids = [s.id for s in samples]
            self._undistort_maps = None
            self._error = None
            self._state = "result"
            log.info("camera wizard: calibrated %d samples in %.2f s, rms %.3f px", len(samples),
                     time.monotonic() - t0, result.rms_px)
            return self.status()

    def drop(self, sample_ids: list[int]) -> dict:
        """Remove samples (e.g. the outliers of a result); a result is recomputed without them."""
        with self._lock:
            if self._state not in ("collecting", "result"):
                raise WizardError(f"no samples to drop in state {self._state!r}")
            ids = set(int(i) for i in sample_ids)
            known = {s.id for s in self._samples}
            unknown = ids - known
            if unknown:
                raise WizardError(f"no such sample(s): {sorted(unknown)}", 404)
            for s in self._samples:
                if s.id in ids:
                    self._coverage.remove(s.view.corners)
            self._samples = [s for s in self._samples if s.id not in ids]
            recalc = self._state == "result"
        if recalc:
            return self.calibrate(force=True)
        return self.status()

    def accept(self) -> dict:
        """Put the result in force and save it into calibration.json (atomic, with history)."""
        with self._lock:
            if self._state != "result" or self._result is None:
                raise WizardError(f"nothing to accept in state {self._state!r}: calibrate first")
            r = self._result
            current: Calibration = self.runtime.calibration
            camera = CameraCalibration(image_size=r.image_size, K=r.K.copy(), dist=r.dist.copy(),
                                       model="plumb_bob", rms_px=r.rms_px, flip=current.camera.flip,
                                       extra=dict(current.camera.extra))
            path, new = save_calibration_parts(self.runtime, camera=camera)
            self._saved = {"path": None if path is None else str(path), "saved_at": new.saved_at,
                           "persisted": path is not None}
            self._state = "accepted"
            self._leave_scene()
            log.info("camera wizard: accepted (rms %.3f px) -> %s", r.rms_px, path or "memory only")
            return self.status()
