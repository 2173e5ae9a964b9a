"""The server's live state: one thread runs a rig through the pipeline, feeds the outputs, and
keeps the snapshot readers get.

The runtime is the only writer. Web handlers read ``snapshot()`` / ``latest_frame()``
or subscribe to ``bus`` (each subscriber has its own bounded queue that drops the
oldest message, so a slow browser never slows the pipeline or other clients); the
SSE output (``app.outputs.sse``) is what publishes there. Every output
(``app.outputs.base.Output``: recorder, 3D view, SSE, ...) is fed on the pipeline thread
and reports one health line in ``status()``. A failing rig or output never takes the
server down: the error lands in ``status()``.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from app.outputs.base import Output, OutputContext
from app.outputs.recorder import RecorderOutput
from calibration_store.schema import Calibration, TagMap
from core.geometry import rotation_angle, rotmat_to_rpy
from core.samples import Frame, ImuSample
from drivers.sources import RateMeter, Rig
from fusion.detect import Detection
from fusion.map_misfit import map_misfit_warning
from fusion.pipeline import FrameResult, Pipeline, PipelineOptions
from fusion.tag_residuals import moved_tag_warning

log = logging.getLogger(__name__)


FUSED_DEMAND_S = 1.0  # a reader's wish for a fresh fused estimate holds this long
FUSED_WAIT_S = 0.2  # a reader waits at most this for the pipeline thread to take one
FUSED_SLACK_S = 0.02  # the estimate is taken at an IMU sample: this much later than wished


class Subscription:
    """One subscriber's bounded queue of ``(event_name, payload)``; the oldest is dropped when full.

    ``names``: the event names it takes (None: every name); any other is neither queued nor wakes
    it, and the publisher need not build it for this subscriber (``Broadcaster.wants``).
    """

    def __init__(self, bus: Broadcaster, maxlen: int, names: frozenset[str] | None = None):
        self._bus = bus
        self.names = names
        self._q: deque[tuple[str, dict]] = deque(maxlen=maxlen)
        self._cv = threading.Condition()
        self.dropped = 0
        self.closed = False
        # A consumer that sends each name no sooner than some time (``app.streams.sse_events``)
        # says when: name -> monotonic s. A message it could not send yet is queued without
        # waking it (a thread's wake-up costs both sides tens of microseconds; an SSE stream got
        # twice the messages it sent): it goes out with the next message that wakes it, or when
        # the consumer's wait ends. Names missing from the dict never wake it. None: every
        # message wakes the consumer.
        self.hold_until: dict[str, float] | None = None

    def put_many(self, items) -> None:
        """Queue ``items`` (those of the names it takes) with at most one wake-up of the consumer:
        messages published together are read together."""
        names = self.names
        wake = False
        with self._cv:
            hold = self.hold_until
            now = time.monotonic() if hold is not None else 0.0
            for item in items:
                if names is not None and item[0] not in names:
                    continue
                if len(self._q) == self._q.maxlen:
                    self.dropped += 1
                self._q.append(item)
                if hold is None or hold.get(item[0], math.inf) <= now:
                    wake = True
            if wake:
                self._cv.notify()

    def get(self, timeout: float | None = None) -> tuple[str, dict] | None:
        """Next message, or None after ``timeout`` seconds (or when closed)."""
        with self._cv:
            if not self._q and not self.closed:
                self._cv.wait(timeout)
            return self._q.popleft() if self._q else None

    def get_all(self, timeout: float | None = None) -> list[tuple[str, dict]]:
        """Every queued message, oldest first; waits up to ``timeout`` s for one that may go out
        now (``hold_until``) if none is queued."""
        with self._cv:
            if not self._q and not self.closed:
                self._cv.wait(timeout)
            items = list(self._q)
            self._q.clear()
            return items

    def close(self) -> None:
        self._bus.unsubscribe(self)
        with self._cv:
            self.closed = True
            self._cv.notify_all()

    def __enter__(self) -> Subscription:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class Message(dict):
    """A published payload: one dict shared by every subscriber, whose SSE encoding
    (``app.streams.sse_message``) is kept on it, so it is encoded once, not once per client."""

    sse_body: str | None = None


class Broadcaster:
    """Fan-out of named events to any number of subscribers."""

    def __init__(self):
        self._subs: list[Subscription] = []
        self._lock = threading.Lock()
        # the names some subscriber takes (None: one takes every name), replaced whole on each
        # (un)subscribe so that ``wants`` reads it without the lock
        self._wanted: frozenset[str] | None = frozenset()

    def subscribe(self, maxlen: int = 256, names=None) -> Subscription:
        """A new subscription taking the event ``names`` (None: every name)."""
        sub = Subscription(self, maxlen, None if names is None else frozenset(names))
        with self._lock:
            self._subs.append(sub)
            self._update_wanted()
        return sub

    def unsubscribe(self, sub: Subscription) -> None:
        with self._lock:
            if sub in self._subs:
                self._subs.remove(sub)
                self._update_wanted()

    def _update_wanted(self) -> None:
        wanted: set[str] = set()
        for s in self._subs:
            if s.names is None:
                self._wanted = None
                return
            wanted |= s.names
        self._wanted = frozenset(wanted)

    def wants(self, name: str) -> bool:
        """True if some subscriber takes ``name``: a payload nobody takes need not be built."""
        wanted = self._wanted
        return wanted is None or name in wanted

    @property
    def n_subscribers(self) -> int:
        with self._lock:
            return len(self._subs)

    def publish(self, name: str, payload: dict) -> None:
        self.publish_many(((name, payload),))

    def publish_many(self, items: Sequence[tuple[str, dict]]) -> None:
        """Publish ``(name, payload)`` pairs together: each subscriber is woken once for all."""
        if not items:
            return
        with self._lock:
            subs = list(self._subs)
        if not subs:
            return
        batch = [(name, p if p is None or isinstance(p, Message) else Message(p)) for name, p in items]
        for s in subs:
            s.put_many(batch)


@dataclass(frozen=True)
class RuntimeOptions:
    pipeline: PipelineOptions = field(default_factory=PipelineOptions)
    # the snapshot's fused pose (REST /pose) is at most 1 / fused_hz old while someone reads it, and
    # not taken at all while nobody does (``Runtime.snapshot``)
    fused_hz: float = 30.0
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
    """

    def __init__(self, rig: Rig, *, store=None, options: RuntimeOptions | None = None,
                 calibration_error: str | None = None, outputs: Sequence[Output] = ()):
        self.rig = rig
        self.store = store
        self.options = options or RuntimeOptions()
        self.calibration: Calibration = rig.calibration
        self.tagmap: TagMap = rig.tagmap
        self.calibration_error = calibration_error
        self.bus = Broadcaster()
        self.started_at = time.time()
        self._lock = threading.Lock()
        self._frame_cv = threading.Condition()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._pipeline = Pipeline(self.calibration, self.tagmap, self.options.pipeline)
        self._latest_frame: tuple[Frame, list[Detection]] | None = None
        self._frame_seq = 0
        # The latest frame's JSON views (tag pose, detections, truth, ...) are built when someone
        # reads them, once per frame (``_frame_view``), not at 30 fps for nobody.
        self._frame_raw: tuple[int, Frame, FrameResult] | None = None
        self._frame_view: dict | None = None
        # (t_ns, estimated T_world_cam, true T_world_cam) of the latest frame with each estimate
        self._truth_tag: tuple | None = None
        self._truth_fused: tuple | None = None
        self._truth_err_cache: tuple[tuple, dict | None] | None = None
        # The fused estimate of the snapshot (REST /pose, the SSE "pose"), taken on the pipeline thread
        # as often as its readers want it (``_want_fused``, ``recent_estimate``), never for nobody; its
        # JSON is built on the first read after it changed (``_fused_view``).
        self._fused_est = None
        self._t_fused_est = -math.inf  # monotonic time the snapshot's fused estimate was taken
        self._fused_demand: dict[float, float] = {}  # max age s a reader wants -> when it last asked
        self._fused_cv = threading.Condition()  # notified when a fused estimate is taken
        self._pipeline_ident: int | None = None  # threading.get_ident() of the thread stepping it
        self._recorder: RecorderOutput | None = None
        self._recording_lock = threading.Lock()  # start / stop of the one recording
        # called (path, final status) after a recording is finished: e.g. the listing's index
        self.recording_stopped_hooks: list = []
        # replaced whole (never changed in place), so the pipeline thread iterates a stable tuple
        self._outputs: tuple[Output, ...] = tuple(outputs)
        self._output_errors: dict[str, int] = {}
        self._estimate_cache: tuple[int, object] | None = None
        self._fused_cache: tuple[object, dict] | None = None  # (estimate, its JSON), built by a reader
        self._errors: deque[str] = deque(maxlen=20)
        self._state = "starting"
        self._t_pub = {"status": 0.0}
        self._rate = {"imu": RateMeter(), "frames": RateMeter()}
        self._last_tag_t = None
        self._imu_latest: ImuSample | None = None
        self._imu_record: tuple[ImuSample, dict] | None = None

    # -- lifecycle ----------------------------------------------------------------------
    def start(self) -> None:
        if self._thread is not None:
            return
        context = self.output_context()
        for out in self._outputs:
            self._call(out, "start", context)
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
        for out in self._outputs:
            self._call(out, "close")

    # -- outputs ------------------------------------------------------------------------
    @property
    def outputs(self) -> tuple[Output, ...]:
        return self._outputs

    def output_context(self) -> OutputContext:
        return OutputContext(self.calibration, self.tagmap, self.estimate, self.recent_estimate)

    def add_output(self, out: Output) -> None:
        """Feed ``out`` from the next event on (started now if the runtime runs, else by ``start``)."""
        if self._thread is not None:
            self._call(out, "start", self.output_context())
        self._outputs = (*self._outputs, out)

    def remove_output(self, out: Output) -> None:
        """Stop feeding ``out`` (the caller closes it)."""
        self._outputs = tuple(o for o in self._outputs if o is not out)

    def estimate(self):
        """The fused estimate at the latest IMU sample (or frame, vision-only), built once per event
        however many ask."""
        n = (self._pipeline.n_imu, self._pipeline.n_frames)
        cached = self._estimate_cache
        if cached is None or cached[0] != n:
            cached = self._estimate_cache = (n, self._pipeline.estimate())
        return cached[1]

    def _call(self, out: Output, method: str, *args) -> None:
        """One output call; an output that raises is logged once and counted, never fatal."""
        try:
            getattr(out, method)(*args)
        except Exception:  # noqa: BLE001 - an output must never take the pipeline down
            name = getattr(out, "name", type(out).__name__)
            n = self._output_errors.get(name, 0)
            if n == 0:
                log.exception("output %s failed in %s", name, method)
            self._output_errors[name] = n + 1

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                self._state = "running"
                for event in self.rig.events():
                    if self._stop.is_set():
                        break
                    self._handle(event)
                if not self._stop.is_set():
                    self.refresh_fused()  # the final estimate, for whoever reads it later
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
        self._pipeline_ident = threading.get_ident()  # the thread that steps the pipeline (a test's too)
        if isinstance(event, Frame):
            result = self._pipeline.process_frame(event)
            self._rate["frames"].tick()
            self._on_frame(event, result)
            if result.mode == "vision_only":
                self._refresh_fused_if_wanted()  # without an IMU the estimate moves at frames
            for out in self._outputs:
                self._call(out, "on_frame", event, result)
        elif isinstance(event, ImuSample):
            self._pipeline.process_imu(event)
            self._rate["imu"].tick()
            self._on_imu(event)
            for out in self._outputs:
                self._call(out, "on_imu", event)
        self._publish_status()

    def _on_imu(self, sample: ImuSample) -> None:
        # kept as it came: converted to its JSON record only when someone reads it
        self._imu_latest = sample
        self._refresh_fused_if_wanted()

    def _refresh_fused_if_wanted(self) -> None:
        """Take the snapshot's fused estimate if a reader of the last ``FUSED_DEMAND_S`` wants one
        younger than it is (``_want_fused``): at the rate someone reads it, never for nobody (an
        estimate resolves the covariance since the last frame, 0.7 ms here)."""
        demand = self._fused_demand
        if not demand:
            return
        now = time.monotonic()
        age = now - self._t_fused_est
        for max_age, t_asked in list(demand.items()):
            if now - t_asked > FUSED_DEMAND_S:
                demand.pop(max_age, None)
            elif age >= max_age:
                self.refresh_fused()
                return

    def _want_fused(self, max_age_s: float) -> None:
        """A reader off the pipeline thread wants the snapshot's fused estimate at most ``max_age_s``
        old: kept so for ``FUSED_DEMAND_S``; if it has lapsed (nobody read it for a while), the
        reader waits for the pipeline thread to take one (at its next event), at most
        ``FUSED_WAIT_S``. Without a running pipeline thread (stepped by hand, or the source ended)
        the reader takes it itself: nothing else touches the filter then."""
        self._fused_demand[max_age_s] = time.monotonic()
        if time.monotonic() - self._t_fused_est < 2.0 * max_age_s + FUSED_SLACK_S:
            return  # kept up to date (one IMU sample late at most)
        th = self._thread
        if th is None or not th.is_alive():
            self.refresh_fused()
            return
        with self._fused_cv:
            self._fused_cv.wait_for(lambda: time.monotonic() - self._t_fused_est < max_age_s + FUSED_SLACK_S,
                                    FUSED_WAIT_S)

    def refresh_fused(self) -> bool:
        """Put the fused estimate at the latest event in the snapshot (pipeline thread only, or
        none running); False before the first fix. Its JSON is built when someone reads it, once
        per estimate."""
        est = self.estimate()
        self._t_fused_est = time.monotonic()
        if est is not None and est is not self._fused_est:
            with self._lock:
                self._fused_est = est  # a FusedEstimate owns copies of its arrays: safe to read anywhere
        with self._fused_cv:
            self._fused_cv.notify_all()
        return est is not None

    def recent_estimate(self, max_age_s: float):
        """The snapshot's fused estimate if it was taken less than ``max_age_s`` ago, else one taken
        now (pipeline thread only; None before the first fix).

        An estimate resolves the covariance of the IMU steps since the last frame (0.7 ms here):
        outputs that show the pose at a display rate (the SSE "pose", the 3D view) share the
        snapshot's instead of each taking one at another IMU sample.
        """
        if time.monotonic() - self._t_fused_est >= max_age_s:
            self.refresh_fused()
        return self._fused_est

    def _fused_view(self) -> dict | None:
        """The snapshot's fused pose as JSON (caller holds ``_lock``); the dict is never changed later."""
        est = self._fused_est
        if est is None:
            return None
        cached = self._fused_cache
        if cached is None or cached[0] is not est:
            cached = self._fused_cache = (est, _fused_dict(est))
        return cached[1]

    def _on_frame(self, frame: Frame, r: FrameResult) -> None:
        if r.tag_pose is not None:
            self._last_tag_t = time.monotonic()
        with self._frame_cv:
            self._frame_seq += 1
            self._latest_frame = (frame, r.detections)
            seq = self._frame_seq
            self._frame_cv.notify_all()
        truth = frame.T_world_cam_true
        with self._lock:
            self._frame_raw = (seq, frame, r)
            self._frame_view = None
            if truth is not None:
                if r.tag_pose is not None:
                    self._truth_tag = (r.t_ns, r.tag_pose.T_world_cam, truth)
                if r.fused_T_world_cam is not None:
                    self._truth_fused = (r.t_ns, r.fused_T_world_cam, truth)

    def _view(self) -> dict:
        """The latest frame's JSON views, built on the first read after the frame (caller holds
        ``_lock``); the dicts handed out are never changed later."""
        view = self._frame_view
        if view is not None or self._frame_raw is None:
            return view or {"pose": None, "detections": [], "truth": None, "event": None}
        seq, frame, r = self._frame_raw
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
        truth = None
        if frame.T_world_cam_true is not None:
            truth = _pose_dict(frame.T_world_cam_true)
            truth["t_ns"] = frame.t_ns
        dets = detections_to_list(r.detections)
        view = self._frame_view = {
            "pose": tag, "detections": dets, "truth": truth,
            "frame": {"t_ns": frame.t_ns, "seq": frame.seq, "detect_ms": r.detect_ms, "pose_ms": r.pose_ms},
            "update": None if r.update is None else r.update.to_dict(),
            "event": {"t_ns": frame.t_ns, "seq": seq, "detections": dets, "tag_pose": tag, "truth": truth},
        }
        return view

    @property
    def truth_error(self) -> dict | None:
        """Latest tag-only and fused position errors against the simulator's truth (None on hardware);
        ``t_ns`` is the latest frame they describe."""
        with self._lock:
            key = (self._truth_tag, self._truth_fused)
            cached = self._truth_err_cache
            if cached is not None and cached[0][0] is key[0] and cached[0][1] is key[1]:
                return cached[1]
            err: dict = {}
            if self._truth_tag is not None:
                t_ns, est, true = self._truth_tag
                err.update({
                    "t_ns": t_ns,
                    "tag_position_error_m": float(np.linalg.norm(est.t - true.t)),
                    "tag_orientation_error_deg": float(np.degrees(rotation_angle(est.R.T @ true.R))),
                })
            if self._truth_fused is not None:
                t_ns, est, true = self._truth_fused
                err["t_ns"] = max(t_ns, err.get("t_ns", t_ns))
                err["fused_position_error_m"] = float(np.linalg.norm(est.t - true.t))
            out = err or None
            self._truth_err_cache = (key, out)
            return out

    def detections_event(self) -> dict | None:
        """The SSE "detections" event of the latest frame."""
        with self._lock:
            return self._view()["event"]

    def pose_payload(self, max_age_s: float | None = None) -> dict:
        """The SSE "pose" event: fused, tag-only and true poses as last seen, the fused one at most
        ``max_age_s`` old (default ``1 / fused_hz``; on the pipeline thread: as it is)."""
        if threading.get_ident() != self._pipeline_ident:
            self._want_fused(1.0 / self.options.fused_hz if max_age_s is None else max_age_s)
        return self._pose_payload()

    def _pose_payload(self) -> dict:
        with self._lock:
            view = self._view()
            return {"fused": self._fused_view(), "tag": view["pose"], "truth": view["truth"]}

    def _publish_status(self, force: bool = False) -> None:
        now = time.monotonic()
        if force or now - self._t_pub["status"] >= 1.0 / self.options.status_publish_hz:
            self._t_pub["status"] = now
            if self.bus.wants("status"):  # status() costs milliseconds: built only for a listener
                self.bus.publish("status", self.status())

    # -- readers ------------------------------------------------------------------------
    def snapshot(self) -> dict:
        """Latest values, JSON-ready: fused (at most ``1 / fused_hz`` old), pose (tag-only), imu,
        detections, truth, frame, update."""
        if threading.get_ident() != self._pipeline_ident:
            self._want_fused(1.0 / self.options.fused_hz)
        elif time.monotonic() - self._t_fused_est >= 1.0 / self.options.fused_hz:
            self.refresh_fused()  # read where the pipeline is stepped: taken now if it is old
        with self._lock:
            snap = {"fused": self._fused_view()}
            view = self._view()
        snap.update({k: v for k, v in view.items() if k != "event"})
        snap["imu"] = self.imu_record()
        return snap

    def imu_record(self) -> dict | None:
        """The latest IMU sample as its JSON record (converted once per sample, on demand)."""
        sample, cached = self._imu_latest, self._imu_record
        if sample is None:
            return None
        if cached is None or cached[0] is not sample:
            cached = self._imu_record = (sample, sample.to_record())
        return cached[1]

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
        estimator = None if flt is None else _safe(self._pipeline.status)
        no_tag_s = None if self._last_tag_t is None else round(time.monotonic() - self._last_tag_t, 2)
        warnings = []
        if self.calibration_error:
            warnings.append(f"calibration file refused, running on defaults: {self.calibration_error}")
        imu = self.imu_record()
        if imu and min(imu["calib"].values()) < 2:
            warnings.append("IMU not fully calibrated (levels below 2)")
        if estimator is not None and estimator.get("mode") == "vision_only":
            warnings.append("no IMU: vision-only (tag poses with a motion model)" if
                            estimator.get("imu") == "none" else
                            "IMU silent: vision-only (tag poses with a motion model)")
        if no_tag_s is not None and no_tag_s > 5:
            warnings.append(f"no tags seen for {no_tag_s:.0f} s")
        tags = _safe(self._pipeline.tag_residuals.status)
        for suspect in (tags or {}).get("suspect_moved", []):
            warnings.append(moved_tag_warning(suspect))
        misfit = (estimator or {}).get("map_misfit") or {}
        if misfit.get("map_sigma_m"):
            warnings.append(map_misfit_warning(misfit))
        return {
            "state": self._state,
            "uptime_s": round(time.time() - self.started_at, 1),
            "source": rig_status,
            "rates": {"imu_hz": self._rate["imu"].hz(), "frames_hz": self._rate["frames"].hz()},
            "filter": estimator,
            "detection": self._pipeline.detector.stats.to_dict(),
            "calibration": {"ok": self.calibration_error is None, "error": self.calibration_error,
                            "saved_at": self.calibration.saved_at},
            "recording": self.recording_status(),
            "errors": list(self._errors),
            "last_tag_s_ago": no_tag_s,
            "truth_error": self.truth_error,
            "tags": tags,
            "subscribers": self.bus.n_subscribers,
            "outputs": self.outputs_health(),
            "warnings": warnings,
        }

    def outputs_health(self) -> dict:
        """One health line per output (``Output.health``), keyed by its name."""
        out = {}
        for o in self._outputs:
            name = getattr(o, "name", type(o).__name__)
            h = _safe(o.health)
            failures = self._output_errors.get(name, 0)
            if failures:
                h = {**h, "call_failures": failures}
            out[name] = h
        return out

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
            # in force as written: with its saved_at stamp (status shows it)
            calibration = self.store.save_value(calibration)
            path = self.store.path
        optics_changed = (calibration.camera.to_dict() != self.calibration.camera.to_dict()
                          or calibration.extrinsics.to_dict() != self.calibration.extrinsics.to_dict())
        self.calibration = calibration
        self.calibration_error = None
        if optics_changed:
            # the filter's measurement model changed: start it again on the new camera
            self._pipeline = Pipeline(calibration, self.tagmap, self.options.pipeline)
        self._restart_outputs()
        return path

    def apply_tagmap(self, tagmap: TagMap) -> None:
        """Use ``tagmap`` from the next event on (``FamilyMismatch`` if ``[tags] family`` refuses it)."""
        pipeline = Pipeline(self.calibration, tagmap, self.options.pipeline)
        self.tagmap = tagmap
        self._pipeline = pipeline
        self._restart_outputs()

    def _restart_outputs(self) -> None:
        self._estimate_cache = None  # it was the old pipeline's
        with self._lock:
            self._fused_est = self._fused_cache = None
        self._t_fused_est = -math.inf
        context = self.output_context()
        for out in self._outputs:
            self._call(out, "start", context)

    def start_recording(self, path: str | Path) -> dict:
        """Start the recorder output on ``path`` (``RuntimeError`` if one runs; ``RecorderError`` if it
        cannot start).

        Check and start are one step under a lock: of parallel starts exactly one records and
        the others create nothing.
        """
        from drivers.recording.writer import Recorder

        with self._recording_lock:
            if self._recorder is not None and not self._recorder.active:
                self._stop_recording_locked()  # it stopped on its own (disk low, write error): clear it
            if self._recorder is not None:
                raise RuntimeError("a recording is already running")
            rec = RecorderOutput(Recorder(Path(path), self.calibration, self.tagmap,
                                          min_free_bytes=self.options.recording_min_free_bytes))
            self._recorder = rec
            self.add_output(rec)
            return self.recording_status()

    def stop_recording(self) -> dict | None:
        with self._recording_lock:
            return self._stop_recording_locked()

    def _stop_recording_locked(self) -> dict | None:
        rec, self._recorder = self._recorder, None
        if rec is None:
            return None
        self.remove_output(rec)
        status = rec.close()
        for hook in list(self.recording_stopped_hooks):
            try:
                hook(rec.recorder.path, status)
            except Exception:  # noqa: BLE001 - a listing cache must not break a stop
                log.exception("recording-stopped hook")
        return status

    def recording_status(self) -> dict | None:
        rec = self._recorder
        return None if rec is None else _safe(rec.recorder.status)


def _fused_dict(est) -> dict:
    d = est.to_dict()
    d.setdefault("rpy_deg", [float(v) for v in np.degrees(rotmat_to_rpy(est.T_world_cam.R))])
    return d


def _safe(fn):
    try:
        return fn()
    except Exception as exc:  # noqa: BLE001
        return {"state": "error", "error": str(exc)}


