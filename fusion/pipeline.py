"""The processing chain every front end shares: frame -> tags -> tag pose -> EKF, IMU -> EKF.

Without an IMU (a camera-only recording, a rig without a BNO055, an IMU that died) the chain
runs the camera-only estimator of ``fusion.vision_only`` instead of the EKF, and says so (log,
``status()``, the replay summary): the EKF is never fed frames without IMU samples to propagate
on. The estimator in charge is chosen at each frame: the EKF while IMU samples arrive (the last
one within ``imu_timeout_s`` of the frame), the camera-only one otherwise. While the EKF leads,
the camera-only one is not run: it keeps the last ``VISION_BACKLOG_FRAMES`` tag poses and is fed
them when it takes over (or when the EKF has no estimate yet), so it is ready when the IMU goes
(a longer lead than the backlog leaves its old state lost or loose, and it starts again from the
backlog's first good pose); with no IMU at all it sees every frame, as before.

One ``Pipeline`` is fed events (``ImuSample`` / ``Frame``) in arrival order by the
server's runtime thread, by ``seapose replay`` and by ``seapose record``; it has no
threads and no I/O of its own, so the same recording gives the same numbers
everywhere. ``run_headless`` drives it over a whole event source (any ``drivers`` rig:
fusion does not import drivers, so it names only the part of the ``Rig`` it needs) and
evaluates against ground truth when the source has it.
"""

from __future__ import annotations

import json
import logging
import time
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Protocol

import numpy as np

from calibration_store.schema import Calibration, TagMap
from core.geometry import Pose
from core.samples import Event, Frame, ImuSample
from core.tum import tum_line
from fusion.dead_reckoning import DeadReckoner
from fusion.detect import Detection, DetectorOptions
from fusion.map_misfit import MapMisfit
from fusion.tag_pose import TagPoseResult, estimate_camera_pose
from fusion.tag_residuals import TagResidualMonitor
from fusion.tag_tracking import TrackingDetector, TrackingOptions
from fusion.vision_only import VisionOnlyEstimator, VisionOnlyOptions

log = logging.getLogger(__name__)

# Tag poses kept for the camera-only estimator while the EKF leads (1 s at 30 fps): what it is
# fed when it takes over, to be on the motion again (its constant-velocity model forgets older ones).
VISION_BACKLOG_FRAMES = 32

# The moved-tag watch judges tags only on frames whose fused pose the others pin down.
_MIN_TAGS_TO_JUDGE = 3
_MAX_SIGMA_TO_JUDGE_M = 0.01


class Observer(Protocol):
    """What ``run_headless`` calls on each handled event (``app.outputs.base.Output`` is one)."""

    def on_imu(self, sample: ImuSample) -> None: ...

    def on_frame(self, frame: Frame, result: FrameResult) -> None: ...


class EventSource(Protocol):
    """What the headless run needs of a rig (``drivers.sources.Rig`` is one): the calibration and
    tag map in force, and its events in arrival order."""

    calibration: Calibration
    tagmap: TagMap

    def events(self) -> Iterator[Event]: ...


@dataclass(frozen=True)
class PipelineOptions:
    """What the chain runs: detector settings, filter options, and evaluation extras."""

    # Whole frames at decimate 2 with a 0.8 px blur, regions at full resolution (tracking): in
    # turbid water decimate 3 and a margin floor of 20 found a quarter of the tags the library
    # finds at full resolution (`seapose bench --only detect_water`); the blur halves the cost
    # of noisy frames. The defaults of ``[tags]`` (app.config) are the same.
    detector: DetectorOptions = field(
        default_factory=lambda: DetectorOptions(quad_decimate=2.0, quad_sigma=0.8))
    # Search around the tags the filter predicts (fusion/tag_tracking.py).
    tracking: TrackingOptions = field(default_factory=TrackingOptions)
    filter: object | None = None  # fusion.filter.FilterOptions; None = its defaults
    fuse: bool = True  # run the EKF (False: tags only)
    dead_reckoning: bool = False  # also dead-reckon on the IMU alone from the first fix (evaluation)
    sigma_px: float = 1.0
    # ``[tags] family``: the tag map must be of this family (None: any, the detector follows the map)
    family: str | None = None
    # An IMU silent this long at a frame's time is gone: the camera-only estimator takes over. 15
    # BNO055 periods: a live frame arrives after the samples up to its exposure plus its latency, so
    # only a real stall trips it; and past the filter's max_imu_gap_s the EKF only extrapolates (it
    # drifted 1 cm in 0.13 s and 10 cm in 0.5 s on the bench scenario, gating the tags meanwhile).
    imu_timeout_s: float = 0.15
    vision: VisionOnlyOptions | None = None  # None: defaults, with the filter's pixel sigma


class FamilyMismatch(ValueError):
    """The tag map is not of the family the configuration asks for."""


@dataclass
class FrameResult:
    """What one frame produced."""

    t_ns: int
    seq: int
    detections: list[Detection]
    tag_pose: TagPoseResult | None
    update: object | None  # fusion.filter.FrameUpdate
    fused_T_world_cam: Pose | None  # causal fused estimate at the frame's exposure time
    imu_only_T_world_cam: Pose | None
    truth: Pose | None
    detect_ms: float
    pose_ms: float
    update_ms: float
    fused_state: str | None = None  # fusion.filter.STATES, or fusion.vision_only's
    fused_cov_position: np.ndarray | None = None  # (3, 3), m^2
    mode: str = "ekf"  # the estimator in charge: "ekf" or "vision_only"


MODE_EKF, MODE_VISION = "ekf", "vision_only"


def _make_filter(calibration: Calibration, tagmap: TagMap, options):
    from fusion.filter import FilterOptions, PoseFilter

    return PoseFilter(calibration.camera, tagmap, calibration.extrinsics, options or FilterOptions())


class Pipeline:
    """Tag detection, tag-only pose and the EKF over one stream of events.

    Parameters
    ----------
    calibration : Calibration
        Camera intrinsics (of the frames as delivered) and ``T_imu_cam``.
    tagmap : TagMap
    options : PipelineOptions
    """

    def __init__(self, calibration: Calibration, tagmap: TagMap, options: PipelineOptions | None = None):
        self.calibration = calibration
        self.tagmap = tagmap
        self.tag_residuals_ids = frozenset(t.id for t in tagmap.tags)
        self.options = options or PipelineOptions()
        if self.options.family is not None and self.options.family != tagmap.family:
            raise FamilyMismatch(f"the tag map is {tagmap.family} but [tags] family is {self.options.family}")
        # The tag map names the family its ids belong to: the detector looks for that one.
        detector_options = replace(self.options.detector, family=tagmap.family)
        self.detector = TrackingDetector(detector_options, tagmap, calibration.camera,
                                         self.options.tracking)
        self.filter = _make_filter(calibration, tagmap, self.options.filter) if self.options.fuse else None
        self.vision = self._make_vision() if self.options.fuse else None
        # (t_ns, tag pose) of the frames the camera-only estimator has not seen (the EKF led)
        self._vision_backlog: deque[tuple[int, TagPoseResult | None]] = deque(maxlen=VISION_BACKLOG_FRAMES)
        self.dead_reckoner: DeadReckoner | None = None  # IMU only from the first fix (evaluation)
        self.tag_residuals = TagResidualMonitor(tagmap, calibration.camera)  # the moved-tag watch
        self.n_imu = 0
        self.n_frames = 0
        self.n_detections = 0
        self.n_vision_frames = 0
        self.mode: str | None = None  # set at the first frame
        self.mode_changes: list[dict] = []  # {"t_ns", "mode", "why"}, in order
        self._last_imu_t: int | None = None  # IMU clock
        self._offset_ns = int(round(calibration.extrinsics.time_offset_s * 1e9))

    def _make_vision(self) -> VisionOnlyEstimator:
        vo = self.options.vision
        if vo is None:
            fo = getattr(self.filter, "options", None)
            vo = VisionOnlyOptions(pixel_sigma_px=fo.pixel_sigma_px if fo is not None else 0.5,
                                   tag_pose_sigma_px=self.options.sigma_px)
        fo = getattr(self.filter, "options", None)
        misfit = MapMisfit(self.tagmap, self.calibration.camera, fo.map_misfit if fo is not None else None,
                           vo.pixel_sigma_px)
        return VisionOnlyEstimator(self.calibration.extrinsics.T_imu_cam, vo, misfit)

    # -- events -------------------------------------------------------------------------
    def process_imu(self, sample: ImuSample) -> None:
        """Propagate the filter(s)."""
        self.n_imu += 1
        t = int(sample.t_ns)
        self._last_imu_t = t if self._last_imu_t is None else max(self._last_imu_t, t)
        if self.filter is not None:
            self.filter.add_imu(sample)
        if self.dead_reckoner is not None:
            self.dead_reckoner.add_imu(sample)

    def estimate(self):
        """The fused estimate at the latest IMU time (None before the first fix or without a filter).

        Built on demand: callers that publish at a lower rate than the IMU's need not pay for
        it at every sample.
        """
        if self.filter is None:
            return None
        if self.mode == MODE_VISION:
            return self.vision.estimate()
        est = self.filter.estimate()
        return est if est is not None else self.vision.estimate()

    @property
    def imu(self) -> str:
        """"none" (no IMU sample yet), "lost" (the IMU went silent) or "bno055"."""
        if self.n_imu == 0:
            return "none"
        return "lost" if self.mode == MODE_VISION else "bno055"

    def status(self) -> dict | None:
        """The estimator in charge: its ``status()`` plus ``mode``, ``imu`` and the mode changes."""
        if self.filter is None:
            return None
        vision = self.mode == MODE_VISION or (self.mode is None and self.n_imu == 0)
        st = dict(self.vision.status() if vision else self.filter.status())
        st["mode"] = MODE_VISION if vision else MODE_EKF
        st["imu"] = self.imu
        st["mode_changes"] = self.mode_changes[-10:]
        return st

    def _choose_mode(self, frame: Frame) -> str:
        """EKF while IMU samples arrive, the camera-only estimator otherwise; logs every change."""
        t_imu = frame.t_ns + self._offset_ns
        live = (self._last_imu_t is not None
                and t_imu - self._last_imu_t <= self.options.imu_timeout_s * 1e9)
        mode = MODE_EKF if live else MODE_VISION
        if mode == self.mode:
            return mode
        if mode == MODE_VISION and self._last_imu_t is None:
            why = "no IMU samples"
            log.warning("no IMU: running vision-only (tag poses with a constant-velocity model, no EKF)")
        elif mode == MODE_VISION:
            why = f"IMU silent for {(t_imu - self._last_imu_t) * 1e-9:.2f} s"
            log.warning("%s: switching to vision-only (tag poses with a constant-velocity model)", why)
        else:
            why = "IMU samples arrive"
            if self.mode is not None:
                log.warning("%s: switching from vision-only to the EKF (IMU + tags)", why)
        if self.mode is not None or mode == MODE_VISION:
            self.mode_changes.append({"t_ns": int(frame.t_ns), "mode": mode, "why": why})
        self.mode = mode
        return mode

    def detect(self, frame: Frame) -> list[Detection]:
        """Tags in ``frame``, searched around the estimator's prediction at its exposure when tracking."""
        pred = None
        if self.filter is not None and self.options.tracking.enabled:
            if self.mode == MODE_VISION:
                pred = self.vision.predict_camera(frame.t_ns)
            else:
                pred = self.filter.predict_camera(frame.t_ns)
        if pred is None:
            return self.detector.detect(frame.gray)
        return self.detector.detect(frame.gray, *pred)

    def process_frame(self, frame: Frame) -> FrameResult:
        """Detect, locate, fuse."""
        self.n_frames += 1
        mode = self._choose_mode(frame) if self.filter is not None else MODE_EKF
        if mode == MODE_VISION:
            self._vision_catch_up()  # before its prediction places the search regions
        t0 = time.perf_counter()
        detections = self.detect(frame)
        t1 = time.perf_counter()
        self.n_detections += len(detections)
        tag_pose = estimate_camera_pose(detections, self.tagmap, self.calibration.camera,
                                        sigma_px=self.options.sigma_px)
        t2 = time.perf_counter()
        update = fused = None
        if self.filter is not None:
            if mode == MODE_VISION:
                self.n_vision_frames += 1
                update = self.vision.add_frame(frame.t_ns, tag_pose)
                fused = update.estimate
            else:
                update = self.filter.add_frame(frame.t_ns, detections, tag_pose)
                if self.options.dead_reckoning and self.dead_reckoner is None:
                    self._start_dead_reckoning()
                # The state at the exposure time once this frame is in: causal, available with the
                # frame's latency (from the history when the frame itself was refused).
                fused = getattr(update, "estimate", None)
                if fused is None:
                    fused = self.filter.estimate_at(frame.t_ns)
                if self.filter.latest_state() is None:
                    # the EKF has not started yet: the camera-only pose, which must be current
                    self._vision_catch_up()
                    vision_update = self.vision.add_frame(frame.t_ns, tag_pose)
                    if fused is None:
                        fused = vision_update.estimate
                else:
                    self._vision_backlog.append((frame.t_ns, tag_pose))
        t3 = time.perf_counter()
        if (fused is not None and fused.state == "tracking"
                and sum(1 for d in detections if d.id in self.tag_residuals_ids) >= _MIN_TAGS_TO_JUDGE
                and float(np.max(fused.sigma_position_m)) < _MAX_SIGMA_TO_JUDGE_M):
            self.tag_residuals.add_frame(fused.T_world_cam, detections)
        imu_only = None
        if self.dead_reckoner is not None:
            imu_only = self.dead_reckoner.camera_pose_at(frame.t_ns)
        result = FrameResult(
            t_ns=frame.t_ns,
            seq=frame.seq,
            detections=detections,
            tag_pose=tag_pose,
            update=update,
            fused_T_world_cam=None if fused is None else fused.T_world_cam,
            imu_only_T_world_cam=imu_only,
            truth=frame.T_world_cam_true,
            detect_ms=(t1 - t0) * 1e3,
            pose_ms=(t2 - t1) * 1e3,
            update_ms=(t3 - t2) * 1e3,
            fused_state=None if fused is None else fused.state,
            fused_cov_position=None if fused is None else fused.P[:3, :3],
            mode=mode,
        )
        return result

    # -- helpers ------------------------------------------------------------------------
    def _vision_catch_up(self) -> None:
        """Feed the camera-only estimator the tag poses it missed while the EKF led (in the
        pipeline's thread only: ``estimate`` and ``status`` are read from others)."""
        while self._vision_backlog:
            self.vision.add_frame(*self._vision_backlog.popleft())

    def _start_dead_reckoning(self) -> None:
        """Once the filter has its first fix, integrate the IMU alone from that state."""
        start = self.filter.latest_state()
        if start is None:
            return
        ext = self.calibration.extrinsics
        self.dead_reckoner = DeadReckoner(*start, gravity=self.filter.options.noise.gravity,
                                          T_imu_cam=ext.T_imu_cam,
                                          time_offset_ns=int(round(ext.time_offset_s * 1e9)))


@dataclass
class HeadlessResult:
    summary: dict
    frames: list[FrameResult]


def run_headless(
    rig: EventSource,
    *,
    options: PipelineOptions | None = None,
    out_tum: str | Path | None = None,
    out_tum_tags: str | Path | None = None,
    report_dir: str | Path | None = None,
    on_frame: Callable[[FrameResult], None] | None = None,
    observers: Sequence[Observer] = (),
    pipeline: Pipeline | None = None,
    tagmap: TagMap | None = None,
) -> HeadlessResult:
    """Run the pipeline over every event of ``rig`` as fast as possible.

    Returns the JSON-ready summary (counts, wall time, speed-up, timing and, when
    frames carry ground truth, the accuracy figures of ``fusion.evaluation``) and
    the per-frame results. One thread: detection follows the filter's prediction
    (tracking mode), so a frame cannot be searched before the filter has seen the ones
    before it (a replay may decode images ahead on a thread of its own).

    ``observers`` (``app.outputs`` objects) get ``on_imu(sample)`` and ``on_frame(frame, result)``
    after the pipeline handled each event; ``pipeline`` is the one to run (default: a new one
    from ``options``), so a caller can hand its ``estimate`` to them. ``tagmap`` replaces the rig's
    own map in that new one (e.g. a surveyed map).
    """
    options = options or PipelineOptions(dead_reckoning=True)
    pipe = pipeline or Pipeline(rig.calibration, rig.tagmap if tagmap is None else tagmap, options)
    frames: list[FrameResult] = []
    t_first = t_last = None
    wall0 = time.perf_counter()
    for event in rig.events():
        t_first = event.t_ns if t_first is None else min(t_first, event.t_ns)
        t_last = event.t_ns if t_last is None else max(t_last, event.t_ns)
        if isinstance(event, Frame):
            r = pipe.process_frame(event)
            frames.append(r)
            if on_frame is not None:
                on_frame(r)
            for obs in observers:
                obs.on_frame(event, r)
        else:
            pipe.process_imu(event)
            for obs in observers:
                obs.on_imu(event)
    wall = time.perf_counter() - wall0
    span = 0.0 if t_first is None else (t_last - t_first) / 1e9
    summary: dict = {
        "frames": pipe.n_frames,
        "imu_samples": pipe.n_imu,
        "detections": pipe.n_detections,
        "frames_with_pose": sum(1 for f in frames if f.tag_pose is not None),
        "duration_s": round(span, 3),
        "wall_s": round(wall, 3),
        "speedup": round(span / wall, 2) if wall > 0 else None,
        "detect_ms_mean": _mean([f.detect_ms for f in frames]),
        "pose_ms_mean": _mean([f.pose_ms for f in frames]),
        "update_ms_mean": _mean([f.update_ms for f in frames]),
        "tracking": pipe.detector.stats.to_dict(),
    }
    if pipe.filter is not None:
        summary["imu"] = "none" if pipe.n_imu == 0 else ("partial" if pipe.n_vision_frames else "bno055")
        summary["estimator"] = MODE_VISION if pipe.n_imu == 0 else MODE_EKF
        summary["vision_only_frames"] = pipe.n_vision_frames
        summary["mode_changes"] = _jsonable(pipe.mode_changes[:50])
        summary["frames_with_estimate"] = sum(1 for f in frames if f.fused_T_world_cam is not None)
        if pipe.n_imu:
            summary["filter"] = _jsonable(pipe.filter.status())
        if pipe.n_vision_frames:
            summary["vision_only"] = _jsonable(pipe.vision.status())
    summary["tags"] = pipe.tag_residuals.status()
    if out_tum is not None:
        with open(out_tum, "w", encoding="ascii") as fh:
            for f in frames:
                if f.fused_T_world_cam is not None:
                    fh.write(tum_line(f.t_ns, f.fused_T_world_cam) + "\n")
    if out_tum_tags is not None:
        with open(out_tum_tags, "w", encoding="ascii") as fh:
            for f in frames:
                if f.tag_pose is not None:
                    fh.write(tum_line(f.t_ns, f.tag_pose.T_world_cam) + "\n")
    if frames and all(f.truth is not None for f in frames):
        summary["accuracy"] = _evaluate(frames, report_dir)
    return HeadlessResult(summary=summary, frames=frames)


def _evaluate(frames: list[FrameResult], report_dir) -> dict:
    from fusion import evaluation

    t_ns = [f.t_ns for f in frames]
    truth = [f.truth for f in frames]
    fused = [f.fused_T_world_cam for f in frames]
    sigma = [f.fused_cov_position for f in frames]
    held: list[Pose | None] = []
    last = None
    for f in frames:
        if f.tag_pose is not None:
            last = f.tag_pose.T_world_cam
        held.append(last)
    imu_only = [f.imu_only_T_world_cam for f in frames]
    in_view = np.array([f.tag_pose is not None for f in frames])
    metrics = evaluation.evaluate(
        t_ns=t_ns, fused=fused, fused_sigma=sigma, tag_only=held, imu_only=imu_only,
        truth=truth, tags_in_view=in_view,
        states=[f.fused_state if f.fused_T_world_cam is not None else "initializing" for f in frames],
    )
    if report_dir is not None:
        from fusion import report

        innovations = [f.update.to_dict() if f.update is not None else None for f in frames]
        report.write_report(report_dir, t_ns=t_ns, fused=fused, fused_sigma=sigma, tag_only=held,
                            imu_only=imu_only, truth=truth, tags_in_view=in_view,
                            innovations=innovations)
    return _jsonable(metrics)


def _mean(xs: list[float]) -> float | None:
    return round(float(np.mean(xs)), 3) if xs else None


def _jsonable(obj):
    """Numpy-free copy of ``obj`` for json.dumps."""
    return json.loads(json.dumps(obj, default=_default))


def _default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, Pose):
        return o.to_dict()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")
