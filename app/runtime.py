"""The server's live state: one thread runs a rig through the pipeline; readers get snapshots.

The runtime is the only writer. Web handlers read ``snapshot()`` / ``latest_frame()``
or subscribe to ``bus`` (each subscriber has its own bounded queue that drops the
oldest message, so a slow browser never slows the pipeline or other clients).
A failing rig never takes the server down: the error lands in ``status()``.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from calibration_store.schema import Calibration, TagMap
from drivers.sources import Frame, ImuSample, RateMeter, Rig
from fusion.detect import Detection
from fusion.geometry import rotation_angle, rotmat_to_rpy

from .pipeline import FrameResult, Pipeline, PipelineOptions

log = logging.getLogger(__name__)


class Subscription:
    """One subscriber's bounded queue of ``(event_name, payload)``; the oldest is dropped when full."""

    def __init__(self, bus: Broadcaster, maxlen: int):
        self._bus = bus
        self._q: deque[tuple[str, dict]] = deque(maxlen=maxlen)
        self._cv = threading.Condition()
        self.dropped = 0
        self.closed = False

    def put(self, item: tuple[str, dict]) -> None:
        with self._cv:
            if len(self._q) == self._q.maxlen:
                self.dropped += 1
            self._q.append(item)
            self._cv.notify()

    def get(self, timeout: float | None = None) -> tuple[str, dict] | None:
        """Next message, or None after ``timeout`` seconds (or when closed)."""
        with self._cv:
            if not self._q and not self.closed:
                self._cv.wait(timeout)
            return self._q.popleft() if self._q else None

    def close(self) -> None:
        self._bus.unsubscribe(self)
        with self._cv:
            self.closed = True
            self._cv.notify_all()

    def __enter__(self) -> Subscription:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class Broadcaster:
    """Fan-out of named events to any number of subscribers."""

    def __init__(self):
        self._subs: list[Subscription] = []
        self._lock = threading.Lock()

    def subscribe(self, maxlen: int = 256) -> Subscription:
        sub = Subscription(self, maxlen)
        with self._lock:
            self._subs.append(sub)
        return sub

    def unsubscribe(self, sub: Subscription) -> None:
        with self._lock:
            if sub in self._subs:
                self._subs.remove(sub)

    @property
    def n_subscribers(self) -> int:
        with self._lock:
            return len(self._subs)

    def publish(self, name: str, payload: dict) -> None:
        with self._lock:
            subs = list(self._subs)
        for s in subs:
            s.put((name, payload))


@dataclass(frozen=True)
class RuntimeOptions:
    pipeline: PipelineOptions = field(default_factory=PipelineOptions)
    imu_publish_hz: float = 20.0  # SSE "imu" events
    pose_publish_hz: float = 30.0  # SSE "pose" events (the fused pose is computed at the IMU rate)
    status_publish_hz: float = 1.0
    restart_delay_s: float = 2.0  # after a rig failure, try again this much later
    recording_min_free_bytes: int = 500 << 20  # the recorder stops cleanly below this free space


def _pose_dict(pose) -> dict:
    rpy = rotmat_to_rpy(pose.R)
    d = pose.to_dict()
    d["rpy_deg"] = [float(v) for v in np.degrees(rpy)]
    return d


def detections_to_list(dets: list[Detection]) -> list[dict]:
    return [d.to_dict() for d in dets]


class Runtime:
    """Runs ``rig`` through a ``Pipeline`` in a background thread.

    Parameters
    ----------
    rig : Rig
        The source: simulated, live or replayed.
    store : calibration_store.store.CalibrationStore or None
        Where calibration is saved; None keeps it in memory.
    options : RuntimeOptions
    on_frame : callable (FrameResult, Pipeline) -> None, or None
        Called on the pipeline thread after each frame (the stress benchmark scores the live
        path with it); it must be quick, and what it raises is logged, never propagated.
    """

    def __init__(self, rig: Rig, *, store=None, options: RuntimeOptions | None = None,
                 calibration_error: str | None = None,
                 on_frame: Callable[[FrameResult, Pipeline], None] | None = None):
        self.rig = rig
        self.store = store
        self.options = options or RuntimeOptions()
        self.calibration: Calibration = rig.calibration
        self.tagmap: TagMap = rig.tagmap
        self.calibration_error = calibration_error
        self._on_frame_hook = on_frame
        self.bus = Broadcaster()
        self.started_at = time.time()
        self._lock = threading.Lock()
        self._frame_cv = threading.Condition()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._pipeline = Pipeline(self.calibration, self.tagmap, self.options.pipeline)
        self._latest_frame: tuple[Frame, list[Detection]] | None = None
        self._frame_seq = 0
        self._snap: dict = {"pose": None, "fused": None, "imu": None, "detections": [], "truth": None}
        self._recorder = None
        self._errors: deque[str] = deque(maxlen=20)
        self._state = "starting"
        self._t_pub = {"imu": 0.0, "pose": 0.0, "status": 0.0}
        self._rate = {"imu": RateMeter(), "frames": RateMeter()}
        self._truth_err: dict | None = None
        self._last_tag_t = None

    # -- lifecycle ----------------------------------------------------------------------
    def start(self) -> None:
        if self._thread is not None:
            return
        self._thread = threading.Thread(target=self._run, name="seapose-pipeline", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 5.0) -> None:
        self._stop.set()
        try:
            self.rig.close()
        except Exception:  # noqa: BLE001 - closing must not raise during shutdown
            log.exception("closing the rig")
        if self._thread is not None:
            self._thread.join(timeout)
        self.stop_recording()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                self._state = "running"
                for event in self.rig.events():
                    if self._stop.is_set():
                        break
                    self._handle(event)
                if not self._stop.is_set():
                    self._state = "ended"
                    log.info("source ended")
                    self._publish_status(force=True)
                return
            except Exception as exc:  # noqa: BLE001 - a failing source must not kill the server
                self._state = "error"
                msg = f"{type(exc).__name__}: {exc}"
                self._errors.append(msg)
                log.exception("pipeline failed; retrying in %.1f s", self.options.restart_delay_s)
                self._publish_status(force=True)
                self._stop.wait(self.options.restart_delay_s)

    # -- event handling -----------------------------------------------------------------
    def _handle(self, event) -> None:
        rec = self._recorder
        if isinstance(event, Frame):
            result = self._pipeline.process_frame(event)
            self._rate["frames"].tick()
            self._on_frame(event, result)
            if self._on_frame_hook is not None:
                try:
                    self._on_frame_hook(result, self._pipeline)
                except Exception:  # noqa: BLE001 - an observer must not stop the pipeline
                    log.exception("on_frame hook failed")
            if rec is not None:
                rec.write_frame(event)
                if event.T_world_cam_true is not None:
                    rec.write_ground_truth(event.t_ns, event.T_world_cam_true)
        elif isinstance(event, ImuSample):
            self._pipeline.process_imu(event)
            self._rate["imu"].tick()
            self._on_imu(event, recording=rec is not None)
            if rec is not None:
                rec.write_imu(event)
        self._publish_status()

    def _on_imu(self, sample: ImuSample, *, recording: bool) -> None:
        imu = sample.to_record()
        with self._lock:
            self._snap["imu"] = imu
        now = time.monotonic()
        if now - self._t_pub["imu"] >= 1.0 / self.options.imu_publish_hz:
            self._t_pub["imu"] = now
            self.bus.publish("imu", imu)
        # The fused estimate is built at the publish rate (or every sample while recording it),
        # not at the IMU rate for nobody.
        publish = now - self._t_pub["pose"] >= 1.0 / self.options.pose_publish_hz
        if not (publish or recording):
            return
        est = self._pipeline.estimate()
        if est is None:
            return
        if recording and self._recorder is not None:
            self._recorder.write_estimate(sample.t_ns, est.T_world_cam)
        if publish:
            self._t_pub["pose"] = now
            with self._lock:
                self._snap["fused"] = _fused_dict(est)
            self.bus.publish("pose", self._pose_payload())

    def _on_frame(self, frame: Frame, r: FrameResult) -> None:
        tag = None
        if r.tag_pose is not None:
            tag = _pose_dict(r.tag_pose.T_world_cam)
            tag.update({
                "t_ns": r.t_ns,
                "tag_ids": list(r.tag_pose.tag_ids),
                "n_tags": r.tag_pose.n_tags,
                "reproj_rms_px": r.tag_pose.reproj_rms_px,
                "sigma_position_m": [float(v) for v in r.tag_pose.position_sigma_m],
            })
            self._last_tag_t = time.monotonic()
        truth = None
        if frame.T_world_cam_true is not None:
            truth = _pose_dict(frame.T_world_cam_true)
            truth["t_ns"] = frame.t_ns
            # a new dict each time: the one handed out (status, /pose, SSE) is never changed later
            err = dict(self._truth_err or {})
            if r.tag_pose is not None:
                err.update({
                    "t_ns": r.t_ns,
                    "tag_position_error_m": float(np.linalg.norm(
                        r.tag_pose.T_world_cam.t - frame.T_world_cam_true.t)),
                    "tag_orientation_error_deg": float(np.degrees(rotation_angle(
                        r.tag_pose.T_world_cam.R.T @ frame.T_world_cam_true.R))),
                })
            if r.fused_T_world_cam is not None:
                err.setdefault("t_ns", r.t_ns)
                err["fused_position_error_m"] = float(np.linalg.norm(
                    r.fused_T_world_cam.t - frame.T_world_cam_true.t))
            self._truth_err = err or None
        dets = detections_to_list(r.detections)
        with self._lock:
            self._snap["pose"] = tag
            self._snap["detections"] = dets
            self._snap["truth"] = truth
            self._snap["frame"] = {"t_ns": frame.t_ns, "seq": frame.seq,
                                   "detect_ms": r.detect_ms, "pose_ms": r.pose_ms}
            self._snap["update"] = None if r.update is None else r.update.to_dict()
        with self._frame_cv:
            self._frame_seq += 1
            self._latest_frame = (frame, r.detections)
            self._frame_cv.notify_all()
        self.bus.publish("detections", {"t_ns": frame.t_ns, "seq": self._frame_seq, "detections": dets,
                                        "tag_pose": tag, "truth": truth})

    @property
    def truth_error(self) -> dict | None:
        """Latest tag-only and fused position errors against the simulator's truth (None on hardware)."""
        return self._truth_err

    def _pose_payload(self) -> dict:
        with self._lock:
            return {"fused": self._snap.get("fused"), "tag": self._snap.get("pose"),
                    "truth": self._snap.get("truth")}

    def _publish_status(self, force: bool = False) -> None:
        now = time.monotonic()
        if force or now - self._t_pub["status"] >= 1.0 / self.options.status_publish_hz:
            self._t_pub["status"] = now
            self.bus.publish("status", self.status())

    # -- readers ------------------------------------------------------------------------
    def snapshot(self) -> dict:
        """Latest values, JSON-ready: fused, pose (tag-only), imu, detections, truth, frame, update."""
        with self._lock:
            return dict(self._snap)

    def latest_frame(self) -> tuple[Frame, list[Detection]] | None:
        with self._frame_cv:
            return self._latest_frame

    def wait_frame(self, after_seq: int, timeout: float = 1.0) -> tuple[int, Frame, list[Detection]] | None:
        """Block until a frame newer than ``after_seq`` exists; returns (seq, frame, detections)."""
        with self._frame_cv:
            if self._frame_seq <= after_seq:
                self._frame_cv.wait(timeout)
            if self._frame_seq <= after_seq or self._latest_frame is None:
                return None
            frame, dets = self._latest_frame
            return self._frame_seq, frame, dets

    def status(self) -> dict:
        rig_status = {}
        try:
            rig_status = self.rig.status()
        except Exception as exc:  # noqa: BLE001
            rig_status = {"state": "error", "error": str(exc)}
        flt = self._pipeline.filter
        no_tag_s = None if self._last_tag_t is None else round(time.monotonic() - self._last_tag_t, 2)
        warnings = []
        if self.calibration_error:
            warnings.append(f"calibration file refused, running on defaults: {self.calibration_error}")
        imu = self._snap.get("imu")
        if imu and min(imu["calib"].values()) < 2:
            warnings.append("IMU not fully calibrated (levels below 2)")
        if no_tag_s is not None and no_tag_s > 5:
            warnings.append(f"no tags seen for {no_tag_s:.0f} s")
        return {
            "state": self._state,
            "uptime_s": round(time.time() - self.started_at, 1),
            "source": rig_status,
            "rates": {"imu_hz": self._rate["imu"].hz(), "frames_hz": self._rate["frames"].hz()},
            "filter": None if flt is None else _safe(flt.status),
            "detection": self._pipeline.detector.stats.to_dict(),
            "calibration": {"ok": self.calibration_error is None, "error": self.calibration_error,
                            "saved_at": self.calibration.saved_at},
            "recording": self.recording_status(),
            "errors": list(self._errors),
            "last_tag_s_ago": no_tag_s,
            "truth_error": self._truth_err,
            "subscribers": self.bus.n_subscribers,
            "warnings": warnings,
        }

    # -- control ------------------------------------------------------------------------
    def imu_device(self):
        """The BNO055 as the IMU wizard needs it (``calibration_levels()``, ``get_offsets()``,
        ``set_offsets(b)``), or None (pure simulation, replay).

        A rig may offer such a device itself (``rig.imu_device()``); otherwise its IMU source,
        when it reads a chip (live or emulated), is adapted.
        """
        own = getattr(self.rig, "imu_device", None)
        if callable(own):
            return own()
        src = getattr(self.rig, "imu", None)
        if hasattr(src, "get_offsets") and hasattr(src, "set_calibration"):
            from .wizards.imu import SourceDevice

            return SourceDevice(src, self)
        return None

    def apply_calibration(self, calibration: Calibration, *, save: bool = True) -> Path | None:
        """Put ``calibration`` in force (and save it through the store, atomically, with history)."""
        path = None
        if save and self.store is not None:
            path = self.store.save(calibration)
        optics_changed = (calibration.camera.to_dict() != self.calibration.camera.to_dict()
                          or calibration.extrinsics.to_dict() != self.calibration.extrinsics.to_dict())
        self.calibration = calibration
        self.calibration_error = None
        if optics_changed:
            # the filter's measurement model changed: start it again on the new camera
            self._pipeline = Pipeline(calibration, self.tagmap, self.options.pipeline)
        return path

    def apply_tagmap(self, tagmap: TagMap) -> None:
        self.tagmap = tagmap
        self._pipeline = Pipeline(self.calibration, tagmap, self.options.pipeline)

    def start_recording(self, path: str | Path) -> dict:
        from .recorder import Recorder

        if self._recorder is not None and not self._recorder.active:
            self.stop_recording()  # it stopped on its own (disk low, write error): clear it
        if self._recorder is not None:
            raise RuntimeError("a recording is already running")
        self._recorder = Recorder(Path(path), self.calibration, self.tagmap,
                                  min_free_bytes=self.options.recording_min_free_bytes)
        return self.recording_status()

    def stop_recording(self) -> dict | None:
        rec, self._recorder = self._recorder, None
        if rec is None:
            return None
        rec.close()
        return rec.status()

    def recording_status(self) -> dict | None:
        rec = self._recorder
        return None if rec is None else _safe(rec.status)


def _fused_dict(est) -> dict:
    d = est.to_dict()
    d.setdefault("rpy_deg", [float(v) for v in np.degrees(rotmat_to_rpy(est.T_world_cam.R))])
    return d


def _safe(fn):
    try:
        return fn()
    except Exception as exc:  # noqa: BLE001
        return {"state": "error", "error": str(exc)}


