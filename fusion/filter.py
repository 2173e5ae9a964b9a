"""The public pose filter: an error-state EKF of the IMU pose, fed by BNO055 samples and tag frames.

``PoseFilter`` keeps a short history of (IMU sample, state, covariance) so that a camera
frame, which reaches it up to ~35 ms after the IMU samples of its exposure, is applied at its
own time and the later samples are re-propagated. It initialises from the first good tag
pose (multi-tag, or one unambiguous tag) plus gravity alignment, propagates through outages,
gates every frame (chi-square) and reinitialises when innovations keep failing the gate.
"""

from __future__ import annotations

import bisect
import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from calibration_store.schema import CameraCalibration, Extrinsics, TagMap
from core.geometry import Pose, skew
from fusion.consistency import ConsistencyMonitor, ConsistencyOptions
from fusion.ekf import chi2_gate, ekf_update
from fusion.noise import ImuNoise
from fusion.propagate import propagate, propagate_nominal, readings_at
from fusion.state import (
    BA_SL,
    BG_SL,
    DIM,
    KA_SL,
    P_SL,
    TH_SL,
    V_SL,
    NominalState,
    estimate_document,
    inject,
    reset_covariance,
)
from fusion.update_attitude import YawOffsetEstimator, attitude_update
from fusion.update_tags import CornerNoise, TagUpdate, corner_observations, tag_corner_update, tag_pose_update

log = logging.getLogger(__name__)

ATTITUDE_SOURCES = ("off", "roll_pitch", "full")
TAG_MEASUREMENTS = ("corners", "pose")
# What the estimate can be trusted for (DESIGN.md "Filter states"); "vision_only" is the
# camera-only estimator's.
STATES = ("initializing", "tracking", "coasting", "lost", "vision_only")


# An IMU silence this many times max_imu_gap_s is not integrated across: reinitialise at the next fix.
LONG_GAP_FACTOR = 10.0


@dataclass(frozen=True)
class FilterOptions:
    """Filter settings; every field has a default.

    Attributes
    ----------
    noise : ImuNoise
        IMU noise densities and bias random walks.
    pixel_sigma_px : float
        Corner noise at close range, face-on, px.
    gate_probability : float
        Chi-square gate: a consistent innovation passes with this probability.
    attitude_source : str
        "off", "roll_pitch" (BNO055 gravity direction) or "full" (also yaw, through an
        estimated yaw offset between the chip's magnetic frame and the world).
    history_s : float
        How far back a late measurement can be applied, s.
    tag_updates : bool
        False: IMU-only dead reckoning after the first fix (for evaluation).
    tag_measurement : str
        "corners" (per-corner reprojection, default) or "pose" (the PnP pose with its covariance).
    range_ref_m : float
        Corner sigma grows as ``1 + range / range_ref_m``.
    view_cos_min : float
        Corner sigma grows as ``1 / sqrt(max(cos(view angle), view_cos_min))``.
    tag_scale_sigma : float
        1-sigma of a tag's printed scale (fraction), shared by its four corners.
    edge_sigma_px : float
        1-sigma of the offset of a tag's fitted edges at a decision margin of 30, px (see
        ``fusion.update_tags.CornerNoise``): the range error of a blurred, low-contrast tag.
    max_iterations : int
        Iterated-EKF relinearisations per frame (1 = plain EKF).
    init_max_ambiguity : float
        A single tag initialises only if IPPE's error ratio (best / second) is below this.
    reinit_max_ambiguity : float
        A single tag reinitialises only if its error ratio is below this and its pose agrees with
        the prediction (chi-square, 3 dof, at ``gate_probability``); otherwise a reinitialisation
        waits for several tags or for the state to be lost (a far single tag's two IPPE poses
        are often within noise of each other, and the wrong one is a metre off).
    init_max_reproj_px : float
        A tag pose initialises only if its reprojection RMS is below this, px.
    init_sigma_velocity : float
        1-sigma of the velocity at initialisation, m/s (it starts at zero).
    init_gravity_align : bool
        At initialisation, if the IMU is still, refine roll/pitch (and the accel bias) with the
        mean accelerometer reading.
    divergence_frames : int
        Consecutive frames with tags whose innovations all fail the gate before reinitialising ...
    divergence_s : float
        ... or failures (three at least) that have lasted this long, s (a 10 fps camera).
    tracking_timeout_s : float
        After this long without an accepted tag update the state is "coasting".
    tracking_sigma_m : float
        "tracking" also needs the position pinned: a 1-sigma (sqrt of the position covariance's
        trace) at most this, m. Above it, with tags accepted, the state stays "initializing"
        until it first gets there after a (re)initialisation, and is "coasting" after that (the
        pose rests on the IMU more than on the tags: a far lone tag after an outage).
    lost_sigma_m : float
        Largest 1-sigma position after which the state is "lost".
    consistency : ConsistencyOptions
        The innovation monitor that scales the pixel noise to what the images show.
    attitude_sigma_rad : float
        1-sigma of the BNO055 attitude measurement, rad.
    attitude_rate_hz : float
        Rate of BNO055 attitude updates (its errors are correlated; do not use every sample).
    yaw_offset_tau_s : float
        Time constant of the yaw-offset estimate for attitude_source "full", s.
    max_imu_gap_s : float
        A gap between IMU samples longer than this is logged and counted, and widens the
        covariance by what the rig may have done in it: ``gap_accel_sigma`` (m/s^2) and
        ``gap_rate_sigma`` (rad/s) held through the gap. A gap of more than 10 times it ends
        in a reinitialisation at the next fix.
    """

    noise: ImuNoise = ImuNoise()
    pixel_sigma_px: float = 0.5  # measured: NEES 1-3 on the simulated rig (1.0 gave NEES < 1)
    gate_probability: float = 0.9999
    attitude_source: str = "off"
    history_s: float = 1.0
    tag_updates: bool = True
    tag_measurement: str = "corners"
    range_ref_m: float = 4.0
    view_cos_min: float = 0.2
    tag_scale_sigma: float = 0.002
    edge_sigma_px: float = 0.25
    max_iterations: int = 3
    init_max_ambiguity: float = 0.3
    reinit_max_ambiguity: float = 0.3
    init_max_reproj_px: float = 3.0
    init_sigma_velocity: float = 0.5
    init_gravity_align: bool = True
    divergence_frames: int = 10
    divergence_s: float = 1.0
    tracking_timeout_s: float = 0.5
    tracking_sigma_m: float = 0.03
    lost_sigma_m: float = 1.0
    attitude_sigma_rad: float = math.radians(2.0)
    attitude_rate_hz: float = 10.0
    yaw_offset_tau_s: float = 5.0
    max_imu_gap_s: float = 0.1
    gap_accel_sigma: float = 1.0
    gap_rate_sigma: float = 0.2
    consistency: ConsistencyOptions = ConsistencyOptions()

    def __post_init__(self) -> None:
        if self.attitude_source not in ATTITUDE_SOURCES:
            raise ValueError(f"attitude_source must be one of {ATTITUDE_SOURCES}, "
                             f"got {self.attitude_source!r}")
        if self.tag_measurement not in TAG_MEASUREMENTS:
            raise ValueError(f"tag_measurement must be one of {TAG_MEASUREMENTS}, "
                             f"got {self.tag_measurement!r}")
        if not 0.0 < self.gate_probability < 1.0:
            raise ValueError(f"gate_probability must be in (0, 1), got {self.gate_probability}")
        for name in ("pixel_sigma_px", "history_s", "range_ref_m", "view_cos_min", "init_sigma_velocity",
                     "tracking_timeout_s", "tracking_sigma_m", "lost_sigma_m", "attitude_sigma_rad",
                     "attitude_rate_hz", "yaw_offset_tau_s", "max_imu_gap_s", "init_max_reproj_px",
                     "divergence_s", "gap_accel_sigma", "gap_rate_sigma"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"FilterOptions.{name} must be > 0, got {v!r}")
        if self.max_iterations < 1 or self.divergence_frames < 1:
            raise ValueError("max_iterations and divergence_frames must be >= 1")

    def to_dict(self) -> dict:
        d = {k: getattr(self, k) for k in self.__dataclass_fields__ if k not in ("noise", "consistency")}
        d["noise"] = self.noise.to_dict()
        d["consistency"] = {k: getattr(self.consistency, k) for k in self.consistency.__dataclass_fields__}
        return d


@dataclass(frozen=True)
class FusedEstimate:
    """The fused state at one instant.

    Attributes
    ----------
    t_ns : int                       IMU clock, ns
    T_world_imu, T_world_cam : Pose
    v_world : numpy.ndarray (3,)     m/s
    gyro_bias : numpy.ndarray (3,)   rad/s, imu frame
    accel_bias : numpy.ndarray (3,)  m/s^2, imu frame
    P : numpy.ndarray (24, 24)       error-state covariance [dp, dv, dtheta (imu), dbg, dba, dK]
    sigma_position_m : numpy.ndarray (3,)     1-sigma of the IMU position, world axes
    sigma_attitude_rad : numpy.ndarray (3,)   1-sigma of the attitude error, imu axes
    state : str                      one of ``STATES``
    seconds_since_tag : float or None  since the last accepted tag update (None: none yet)
    reset_count : int                (re)initialisations so far (1 after the first fix)
    accel_gain : numpy.ndarray (3, 3) or None  the accelerometer's sensitivity correction ``K``
    """

    t_ns: int
    T_world_imu: Pose
    T_world_cam: Pose
    v_world: np.ndarray
    gyro_bias: np.ndarray
    accel_bias: np.ndarray
    P: np.ndarray
    sigma_position_m: np.ndarray
    sigma_attitude_rad: np.ndarray
    state: str
    seconds_since_tag: float | None = None
    reset_count: int = 0
    accel_gain: np.ndarray | None = None

    @property
    def sigma_velocity_mps(self) -> np.ndarray:
        return np.sqrt(np.clip(np.diag(self.P)[V_SL], 0.0, None))

    def to_dict(self) -> dict:
        """JSON for ``/api/v1/pose`` (SI units, 1-sigma figures)."""

        d = estimate_document(self)
        d["gyro_bias_radps"] = [float(a) for a in self.gyro_bias]
        d["accel_bias_mps2"] = [float(a) for a in self.accel_bias]
        d["sigma"]["gyro_bias_radps"] = [float(a) for a in np.sqrt(np.clip(np.diag(self.P)[BG_SL], 0, None))]
        d["sigma"]["accel_bias_mps2"] = [float(a) for a in np.sqrt(np.clip(np.diag(self.P)[BA_SL], 0, None))]
        if self.accel_gain is not None:
            d["accel_gain"] = [float(a) for a in np.ravel(self.accel_gain)]
            d["sigma"]["accel_gain"] = [float(a) for a in np.sqrt(np.clip(np.diag(self.P)[KA_SL], 0, None))]
        return d


@dataclass(frozen=True)
class FrameUpdate:
    """What one frame did to the filter.

    Attributes
    ----------
    t_ns : int                  the frame's exposure time as given (camera clock), ns
    accepted : bool
    reason : str                "ok", "initialized", "reinitialized", "not_initialized: ...",
                                "gate", "all_tags_gated", "no_corners", "too_old", "tag_updates_off", ...
    n_tags, n_corners : int     tags / corners used
    innovation_rms_px : float   RMS pixel residual before the update (NaN when not computed)
    mahalanobis : float         sqrt of the frame's NIS before the update
    gate : float                sqrt of the chi-square gate (accepted iff mahalanobis <= gate)
    reinitialized : bool        this frame (re)initialised the state
    n_rejected_tags : int       tags dropped by the per-tag gate
    latency_s : float           latest IMU time minus the frame's time, s
    estimate : FusedEstimate or None   the state at the frame's time, after this frame (causal)
    """

    t_ns: int
    accepted: bool
    reason: str
    n_tags: int = 0
    n_corners: int = 0
    innovation_rms_px: float = float("nan")
    mahalanobis: float = float("nan")
    gate: float = float("nan")
    reinitialized: bool = False
    n_rejected_tags: int = 0
    latency_s: float = float("nan")
    estimate: FusedEstimate | None = field(default=None, repr=False)

    def to_dict(self) -> dict:
        def num(v):
            return None if v is None or not math.isfinite(v) else float(v)

        return {
            "t_ns": int(self.t_ns), "accepted": bool(self.accepted), "reason": self.reason,
            "n_tags": int(self.n_tags), "n_corners": int(self.n_corners),
            "innovation_rms_px": num(self.innovation_rms_px), "mahalanobis": num(self.mahalanobis),
            "gate": num(self.gate), "reinitialized": bool(self.reinitialized),
            "n_rejected_tags": int(self.n_rejected_tags), "latency_s": num(self.latency_s),
        }


@dataclass
class _Entry:
    """One point of the history: readings at ``t_ns`` and the state after everything applied there."""

    t_ns: int
    accel: np.ndarray
    gyro: np.ndarray
    x: NominalState | None = None
    P: np.ndarray | None = None
    q_att: np.ndarray | None = None  # a BNO055 attitude applied here
    frame: tuple | None = None  # (observations, tag_pose) applied here
    imu: bool = True  # a real IMU sample (False: a point made at a frame's time)


class PoseFilter:
    """Error-state EKF of ``T_world_imu`` (see the module docstring).

    Parameters
    ----------
    camera : CameraCalibration
    tagmap : TagMap
    extrinsics : Extrinsics
        ``T_imu_cam`` and ``time_offset_s`` (``t_imu = t_cam + offset``).
    options : FilterOptions or None
    """

    def __init__(self, camera: CameraCalibration, tagmap: TagMap, extrinsics: Extrinsics,
                 options: FilterOptions | None = None):
        self.camera = camera
        self.tagmap = tagmap
        self.extrinsics = extrinsics
        self.options = options or FilterOptions()
        self._T_imu_cam = extrinsics.T_imu_cam
        self._offset_ns = int(round(extrinsics.time_offset_s * 1e9))
        o = self.options
        self._corner_noise = CornerNoise(o.pixel_sigma_px, o.range_ref_m, o.view_cos_min, o.tag_scale_sigma,
                                         o.edge_sigma_px)
        self._hist: list[_Entry] = []
        self._times: list[int] = []
        self._initialized = False
        self._converged = False  # "tracking" reached since the last (re)initialisation
        self._last_accept_t: int | None = None
        self._last_att_t: int | None = None
        self._yaw = YawOffsetEstimator(o.yaw_offset_tau_s)
        self._consecutive_fail = 0
        self._first_fail_t: int | None = None
        self._monitor = ConsistencyMonitor(o.consistency)
        self._needs_reinit: str | None = None
        self._reinit_count = 0
        self._reinit_reason: str | None = None
        self._last_update: FrameUpdate | None = None
        self._counts = {"imu": 0, "frames": 0, "accepted": 0, "rejected": 0, "tags_gated": 0,
                        "attitude_updates": 0, "attitude_rejected": 0, "imu_out_of_order": 0,
                        "imu_gaps": 0, "frames_too_old": 0}
        o.noise.log_summary()

    # ------------------------------------------------------------------ IMU
    def add_imu(self, sample) -> None:
        """Add one IMU sample (``t_ns``, ``accel`` m/s^2 specific force, ``gyro`` rad/s; optional
        ``quat_wxyz``); bad samples are counted and dropped."""
        t = int(sample.t_ns)
        a = np.asarray(sample.accel, float).reshape(3)
        w = np.asarray(sample.gyro, float).reshape(3)
        if not math.isfinite(a.sum() + w.sum()):  # a sum is finite only if every term is
            self._counts["imu_out_of_order"] += 1
            return
        if self._hist and t <= self._hist[-1].t_ns:
            if not self._insert_late_imu(t, a, w):
                self._counts["imu_out_of_order"] += 1
            return
        self._counts["imu"] += 1
        e = _Entry(t, a, w)
        if self._hist and self._initialized:
            prev = self._hist[-1]
            gap = (t - prev.t_ns) * 1e-9
            if gap > self.options.max_imu_gap_s:
                self._counts["imu_gaps"] += 1
                n_gaps = self._counts["imu_gaps"]
                if n_gaps <= 5 or n_gaps % 100 == 0:  # a starved host makes many: count, do not flood
                    log.warning("IMU gap of %.3f s (%d so far)", gap, n_gaps)
                if gap > LONG_GAP_FACTOR * self.options.max_imu_gap_s:
                    # integrating across a long silence is meaningless: start again at the next fix
                    self._needs_reinit = f"IMU gap of {gap:.2f} s"
            e.x, e.P = self._step(prev, e)
            if gap > self.options.max_imu_gap_s:
                e.P = self._gap_inflated(e.P, gap)
            self._maybe_attitude(e, sample)
        self._append(e)

    def _insert_late_imu(self, t: int, a: np.ndarray, w: np.ndarray) -> bool:
        """A sample older than frame points placed after the newest sample (a frame exposed ahead
        of the IMU): put it before them, let them hold its readings, re-propagate. False when the
        sample is simply out of order (older than another sample)."""
        k = bisect.bisect_left(self._times, t)  # the first point at or after t
        if k == 0 or self._times[k] == t or any(h.imu for h in self._hist[k:]):
            return False
        self._counts["imu"] += 1
        self._hist.insert(k, _Entry(t, a, w))
        self._times.insert(k, t)
        for h in self._hist[k + 1:]:
            h.accel, h.gyro = a, w
        if self._hist[k - 1].x is not None:
            self._repropagate(k - 1)
        return True

    def _gap_inflated(self, P: np.ndarray, gap: float) -> np.ndarray:
        """The covariance after a gap in the IMU stream (a starved host, a UART stall): what the
        rig did in it is unknown beyond the two readings that bound it, an acceleration of
        ``gap_accel_sigma`` and a rate of ``gap_rate_sigma`` held through it."""
        sa, sw = self.options.gap_accel_sigma, self.options.gap_rate_sigma
        P = P.copy()
        k = np.arange(3)
        P[P_SL, P_SL][k, k] += (0.5 * sa * gap * gap) ** 2
        P[V_SL, V_SL][k, k] += (sa * gap) ** 2
        P[P_SL, V_SL][k, k] += 0.5 * sa * sa * gap**3
        P[V_SL, P_SL][k, k] += 0.5 * sa * sa * gap**3
        P[TH_SL, TH_SL][k, k] += (sw * gap) ** 2
        return P

    def _step(self, prev: _Entry, e: _Entry) -> tuple[NominalState, np.ndarray]:
        dt = (e.t_ns - prev.t_ns) * 1e-9
        return propagate(prev.x, prev.P, 0.5 * (prev.accel + e.accel), 0.5 * (prev.gyro + e.gyro), dt,
                         self.options.noise)

    def _append(self, e: _Entry) -> None:
        self._hist.append(e)
        self._times.append(e.t_ns)
        horizon = e.t_ns - int(self.options.history_s * 1e9)
        if self._times[0] < horizon and len(self._times) > 64:
            k = bisect.bisect_left(self._times, horizon)
            k = min(k, len(self._times) - 2)
            if k > 0:
                del self._hist[:k]
                del self._times[:k]

    def _maybe_attitude(self, e: _Entry, sample) -> None:
        o = self.options
        q = getattr(sample, "quat_wxyz", None)
        if o.attitude_source == "off" or q is None:
            return
        learn_yaw = o.attitude_source == "full" and self._is_tracking(e.t_ns)
        due = self._last_att_t is None or (e.t_ns - self._last_att_t) * 1e-9 >= 1.0 / o.attitude_rate_hz
        if not (learn_yaw or due):
            return  # checked before the quaternion: 9 samples in 10 end here
        q = np.asarray(q, float)
        if not np.all(np.isfinite(q)) or abs(np.linalg.norm(q) - 1.0) > 0.1:
            return
        if learn_yaw:
            self._yaw.add(e.t_ns, e.x.R_world_imu, q)
        if not due:
            return
        calib = getattr(sample, "calib", None)
        if calib is not None and getattr(calib, "sys", 3) == 0 and getattr(calib, "gyro", 3) == 0:
            return  # the chip's fusion has not started
        self._last_att_t = e.t_ns
        e.q_att = q
        self._apply_attitude(e, count=True)

    def _apply_attitude(self, e: _Entry, count: bool = False) -> None:
        o = self.options
        if o.attitude_source == "full" and not self._yaw.ready:
            return
        psi = self._yaw.yaw_offset_rad if o.attitude_source == "full" else None
        res = attitude_update(e.x, e.P, e.q_att, o.attitude_source, o.attitude_sigma_rad, psi,
                              o.gate_probability)
        if res.accepted:
            e.x, e.P = res.x, res.P
        if count:
            self._counts["attitude_updates" if res.accepted else "attitude_rejected"] += 1

    # ------------------------------------------------------------------ frames
    def add_frame(self, t_ns: int, detections: Sequence, tag_pose) -> FrameUpdate:
        """Apply one frame's tags at its exposure time ``t_ns`` (camera clock, ns).

        ``detections``: objects with ``id`` and ``corners_px`` (4, 2); ``tag_pose``: the frame's
        ``TagPoseResult`` or None (used to initialise, to reinitialise and in "pose" mode).
        """
        self._counts["frames"] += 1
        t = int(t_ns) + self._offset_ns
        obs = corner_observations(detections, self.tagmap)
        latency = (self._hist[-1].t_ns - t) * 1e-9 if self._hist else float("nan")
        if not self._initialized:
            up = self._initialize(t, tag_pose, int(t_ns), latency, reinit=False)
            return self._finish(up)
        if not self.options.tag_updates:
            return self._finish(FrameUpdate(int(t_ns), False, "tag_updates_off", latency_s=latency))
        if obs.n == 0:
            return self._finish(FrameUpdate(int(t_ns), False, "no_corners", latency_s=latency,
                                            estimate=self._estimate_at_time(t)))
        k = self._insert(t)
        if k is None:
            self._counts["frames_too_old"] += 1
            return self._finish(FrameUpdate(int(t_ns), False, "too_old", latency_s=latency))
        e = self._hist[k]
        why = self._needs_reinit or ("lost" if self._state_name(e) == "lost" else None)
        if why is not None and self._good_fix(tag_pose, e):
            re = self._initialize(t, tag_pose, int(t_ns), latency, reinit=True, why=why)
            if re.accepted:
                self._needs_reinit = None
                return self._finish(re)
        res = self._apply_frame(e, obs, tag_pose)
        if res.tag_nis is not None:
            self._monitor.add(t, res.tag_nis)
        if res.accepted:
            e.frame = (obs, tag_pose)
            self._repropagate(k)
            if np.trace(e.P[P_SL, P_SL]) <= self.options.tracking_sigma_m ** 2:
                self._converged = True  # from here on, a loose fix is "coasting", not "initializing"
            self._consecutive_fail = 0
            self._first_fail_t = None
            self._last_accept_t = max(self._last_accept_t or t, t)
            self._counts["accepted"] += 1
        else:
            self._counts["rejected"] += 1
            # any refusal of corners that were there (gated, predicted behind the camera, ...)
            self._consecutive_fail += 1
            if self._first_fail_t is None:
                self._first_fail_t = t
        self._counts["tags_gated"] += res.n_rejected_tags
        up = FrameUpdate(int(t_ns), res.accepted, res.reason, res.n_tags, res.n_corners,
                         res.innovation_rms_px, res.mahalanobis, res.gate, False, res.n_rejected_tags,
                         latency,
                         self._entry_estimate(e))
        o = self.options
        diverged = (self._consecutive_fail >= o.divergence_frames
                    or (self._consecutive_fail >= 3 and (t - self._first_fail_t) * 1e-9 >= o.divergence_s))
        if diverged and not self._good_fix(tag_pose, None):
            diverged = False  # nothing trustworthy to start again from: keep coasting (sigma grows)
        if diverged or not e.x.is_finite():
            why = (f"{self._consecutive_fail} consecutive frames failed the gate ({res.reason})" if diverged
                   else "non-finite state")
            re = self._initialize(t, tag_pose, int(t_ns), latency, reinit=True, why=why)
            if re.accepted:
                return self._finish(re)
        return self._finish(up)

    def _good_fix(self, tag_pose, e: _Entry | None) -> bool:
        """A tag pose good enough to reinitialise from: several tags, or one unambiguous tag that
        agrees with the prediction at ``e`` (a state lost to its covariance agrees with anything;
        without ``e``, a state that diverged, a single tag is never enough)."""
        o = self.options
        if tag_pose is None or tag_pose.reproj_rms_px > o.init_max_reproj_px:
            return False
        if tag_pose.n_tags > 1:
            return True
        if tag_pose.ambiguity > o.reinit_max_ambiguity or e is None or not e.x.is_finite():
            return False
        p_pred = e.x.p_world_imu + e.x.R_world_imu @ self._T_imu_cam.t
        d = tag_pose.T_world_cam.t - p_pred
        C = e.P[P_SL, P_SL] + np.asarray(tag_pose.cov_cam, float)[3:, 3:] * max(o.pixel_sigma_px, 1.0) ** 2
        try:
            m2 = float(d @ np.linalg.solve(C, d))
        except np.linalg.LinAlgError:
            return False
        return m2 <= chi2_gate(3, o.gate_probability)

    def _finish(self, up: FrameUpdate) -> FrameUpdate:
        self._last_update = up
        return up

    def _apply_frame(self, e: _Entry, obs, tag_pose) -> TagUpdate:
        o = self.options
        if o.tag_measurement == "pose":
            if tag_pose is None:
                return TagUpdate(False, "no_tag_pose", e.x, e.P)
            if tag_pose.n_tags == 1 and tag_pose.ambiguity > o.init_max_ambiguity:
                return TagUpdate(False, "ambiguous_single_tag", e.x, e.P, n_tags=1)
            cov = tag_pose.cov_cam * (o.pixel_sigma_px**2)
            res = tag_pose_update(e.x, e.P, tag_pose.T_world_cam, cov, self._T_imu_cam, o.gate_probability,
                                  tag_pose.n_tags)
        else:
            noise = self._corner_noise
            if self._monitor.scale != 1.0:
                noise = replace(noise, base_px=noise.base_px * self._monitor.scale)
            res = tag_corner_update(e.x, e.P, obs, self.camera, self._T_imu_cam, noise,
                                    o.gate_probability, o.max_iterations)
        if res.accepted:
            e.x, e.P = res.x, res.P
        return res

    def _insert(self, t: int) -> int | None:
        """Index of a history entry at time ``t`` (creating it by partial propagation), or None."""
        k = bisect.bisect_right(self._times, t) - 1
        if k < 0 or self._hist[k].x is None:
            return None
        if self._hist[k].t_ns == t:
            return k
        self._hist.insert(k + 1, self._entry_between(k, t))
        self._times.insert(k + 1, t)
        return k + 1

    def _next(self, k: int) -> _Entry | None:
        return self._hist[k + 1] if k + 1 < len(self._hist) else None

    def _entry_between(self, k: int, t: int) -> _Entry:
        """A new entry at ``t`` after history entry ``k``: readings interpolated, state propagated."""
        prev = self._hist[k]
        e = _Entry(t, *readings_at(prev, self._next(k), t), imu=False)
        e.x, e.P = self._step(prev, e)
        return e

    def _repropagate(self, k: int) -> None:
        """Recompute the states after entry ``k`` (re-applying their measurements)."""
        for i in range(k + 1, len(self._hist)):
            e = self._hist[i]
            e.x, e.P = self._step(self._hist[i - 1], e)
            if e.q_att is not None:
                self._apply_attitude(e)
            if e.frame is not None:
                self._apply_frame(e, *e.frame)

    # ------------------------------------------------------------------ (re)initialisation
    def _initialize(self, t: int, tag_pose, t_cam_ns: int, latency: float, reinit: bool,
                    why: str = "") -> FrameUpdate:
        o = self.options
        prefix = "reinit_failed" if reinit else "not_initialized"
        if tag_pose is None:
            return FrameUpdate(t_cam_ns, False, f"{prefix}: no tag pose", latency_s=latency)
        if tag_pose.n_tags == 1 and tag_pose.ambiguity > o.init_max_ambiguity:
            return FrameUpdate(t_cam_ns, False, f"{prefix}: ambiguous single tag", n_tags=1,
                               latency_s=latency)
        if tag_pose.reproj_rms_px > o.init_max_reproj_px:
            return FrameUpdate(t_cam_ns, False, f"{prefix}: reprojection {tag_pose.reproj_rms_px:.1f} px",
                               n_tags=tag_pose.n_tags, latency_s=latency)
        k = bisect.bisect_right(self._times, t) - 1
        if k < 0 and self._hist:
            return FrameUpdate(t_cam_ns, False, f"{prefix}: frame older than the IMU history",
                               latency_s=latency)
        T_world_imu = tag_pose.T_world_cam @ self._T_imu_cam.inverse()
        old = self._hist[k].x if (reinit and k >= 0) else None
        # keep what was learnt of the biases, unless the old state had run away
        sane = (old is not None and old.is_finite() and np.all(np.abs(old.gyro_bias) < 0.1)
                and np.all(np.abs(old.accel_bias) < 1.0))
        sane = sane and bool(np.all(np.abs(old.accel_gain) < 0.1))
        gb = old.gyro_bias if sane else None
        ab = old.accel_bias if sane else None
        ka = old.accel_gain if sane else None
        x = NominalState.from_pose(T_world_imu, gyro_bias=gb, accel_bias=ab, accel_gain=ka)
        P = self._initial_covariance(x, tag_pose)
        if o.init_gravity_align:
            x, P = self._gravity_align(x, P, k)
        # Drop everything up to the new entry: its states (if any) belong to the old estimate.
        if k >= 0:
            accel, gyro = readings_at(self._hist[k], self._next(k), t)
            keep_from = k + 1
        else:
            accel = self._hist[0].accel if self._hist else np.array([0.0, 0.0, o.noise.gravity])
            gyro = self._hist[0].gyro if self._hist else np.zeros(3)
            keep_from = 0
        e = _Entry(t, accel, gyro, x, P, imu=not self._hist or self._hist[-1].t_ns == t)
        self._hist = [e] + [h for h in self._hist[keep_from:] if h.t_ns > t]
        for h in self._hist[1:]:
            h.frame, h.q_att = None, None
        self._times = [h.t_ns for h in self._hist]
        self._repropagate(0)
        self._initialized = True
        self._converged = False
        self._consecutive_fail = 0
        self._first_fail_t = None
        self._last_accept_t = t
        self._counts["accepted"] += 1
        if reinit:
            self._reinit_count += 1
            self._reinit_reason = why
            log.warning("filter reinitialised from a %d-tag pose: %s", tag_pose.n_tags, why)
        else:
            log.info("filter initialised from a %d-tag pose", tag_pose.n_tags)
        return FrameUpdate(t_cam_ns, True, "reinitialized" if reinit else "initialized", tag_pose.n_tags,
                           4 * tag_pose.n_tags, float(tag_pose.reproj_rms_px), float("nan"), float("nan"),
                           True, 0, latency, self._entry_estimate(e))

    def _initial_covariance(self, x: NominalState, tag_pose) -> np.ndarray:
        o = self.options
        P = np.zeros((DIM, DIM))
        R_ic = self._T_imu_cam.R
        C = np.asarray(tag_pose.cov_cam, float) * max(o.pixel_sigma_px, 1.0) ** 2
        C_th = R_ic @ C[:3, :3] @ R_ic.T  # dtheta_imu = R_imu_cam dtheta_cam
        Jt = x.R_world_imu @ skew(self._T_imu_cam.t)
        C_p = C[3:, 3:] + Jt @ C_th @ Jt.T
        P[TH_SL, TH_SL] = C_th + np.eye(3) * math.radians(0.3) ** 2
        P[P_SL, P_SL] = C_p + np.eye(3) * 0.005**2
        P[V_SL, V_SL] = np.eye(3) * o.init_sigma_velocity**2
        P[BG_SL, BG_SL] = np.eye(3) * o.noise.gyro_bias_prior**2
        P[BA_SL, BA_SL] = np.eye(3) * o.noise.accel_bias_prior**2
        P[KA_SL, KA_SL] = np.eye(9) * o.noise.accel_gain_prior**2
        return 0.5 * (P + P.T)

    def _gravity_align(self, x: NominalState, P: np.ndarray, k: int) -> tuple[NominalState, np.ndarray]:
        """If the last 0.2 s of IMU samples are still, update attitude and accel bias with their mean."""
        if k < 0:
            return x, P
        t_end = self._hist[k].t_ns
        lo = bisect.bisect_left(self._times, t_end - 200_000_000)
        win = self._hist[lo:k + 1]
        if len(win) < 5:
            return x, P
        A = np.array([h.accel for h in win])
        W = np.array([h.gyro for h in win])
        g = self.options.noise.gravity
        if abs(np.linalg.norm(A.mean(axis=0)) - g) > 0.2 or np.max(np.linalg.norm(W, axis=1)) > 0.05 \
                or np.max(np.std(A, axis=0)) > 0.1:
            return x, P
        z = A.mean(axis=0)
        g_imu = x.R_world_imu.T @ np.array([0.0, 0.0, g])
        # The reading is (I + K)^-1 f + b, to first order f - K f + b.
        H = np.zeros((3, DIM))
        H[:, TH_SL] = skew(g_imu)
        H[:, BA_SL] = np.eye(3)
        H[:, KA_SL] = -np.kron(np.eye(3), g_imu[None, :])
        # Residual motion of a hand-held or floating rig: 0.05 m/s^2 per axis.
        R = np.eye(3) * (0.05**2 + self.options.noise.accel_noise_density**2 * 100.0 / len(win))
        try:
            res = ekf_update(np.zeros(DIM), P, H, z - (g_imu - x.accel_gain @ g_imu + x.accel_bias), R)
        except np.linalg.LinAlgError:
            return x, P
        return inject(x, res.x), reset_covariance(res.P, res.x[TH_SL])

    # ------------------------------------------------------------------ outputs
    def _is_tracking(self, t: int) -> bool:
        if self._last_accept_t is None:
            return False
        return (t - self._last_accept_t) * 1e-9 <= self.options.tracking_timeout_s

    def _state_name(self, e: _Entry) -> str:
        P = e.P
        sig = math.sqrt(max(P[0, 0], P[1, 1], P[2, 2], 0.0))  # the position block comes first
        if not e.x.is_finite() or sig > self.options.lost_sigma_m:
            return "lost"
        if self.options.tag_updates and self._is_tracking(e.t_ns):
            if P[0, 0] + P[1, 1] + P[2, 2] <= self.options.tracking_sigma_m ** 2:
                return "tracking"
            if not self._converged:
                return "initializing"
        return "coasting"

    def _seconds_since_tag(self, t: int) -> float | None:
        return None if self._last_accept_t is None else max(0.0, (t - self._last_accept_t) * 1e-9)

    def _entry_estimate(self, e: _Entry) -> FusedEstimate:
        T_world_imu = e.x.T_world_imu
        d = np.clip(np.diag(e.P), 0.0, None)
        return FusedEstimate(
            t_ns=e.t_ns, T_world_imu=T_world_imu, T_world_cam=T_world_imu @ self._T_imu_cam,
            v_world=e.x.v_world.copy(), gyro_bias=e.x.gyro_bias.copy(), accel_bias=e.x.accel_bias.copy(),
            P=e.P.copy(), sigma_position_m=np.sqrt(d[P_SL]), sigma_attitude_rad=np.sqrt(d[TH_SL]),
            state=self._state_name(e), seconds_since_tag=self._seconds_since_tag(e.t_ns),
            reset_count=self._reinit_count + (1 if self._initialized else 0),
            accel_gain=e.x.accel_gain.copy(),
        )

    def _estimate_at_time(self, t: int) -> FusedEstimate | None:
        """State at time ``t`` (IMU clock) by propagating from the history, without storing it."""
        k = bisect.bisect_right(self._times, t) - 1
        if k < 0 or self._hist[k].x is None:
            return None
        if self._hist[k].t_ns == t:
            return self._entry_estimate(self._hist[k])
        return self._entry_estimate(self._entry_between(k, t))

    def estimate_at(self, t_ns: int) -> FusedEstimate | None:
        """The fused state at ``t_ns`` (a frame's exposure time by default), from the history.

        Uses every measurement received so far (so it is causal at the moment of the call); None
        before initialisation or outside the history.
        """
        if not self._initialized:
            return None
        t = int(t_ns) + self._offset_ns
        if t > self._hist[-1].t_ns:
            return None
        return self._estimate_at_time(t)

    def predict_camera(self, t_ns: int) -> tuple[Pose, float, float] | None:
        """(``T_world_cam`` at ``t_ns`` (camera clock), largest 1-sigma of the position in m and of
        the attitude in rad): where to look for the tags of a frame exposed then.

        The nominal state alone is propagated from the last IMU sample before ``t_ns`` (the sigmas
        are that sample's): the cheap prediction a search needs once a frame. None before
        initialisation, while a reinitialisation is due, before the history, or more than
        ``max_imu_gap_s`` past the last sample.
        """
        if not self._initialized or self._needs_reinit:
            return None
        t = int(t_ns) + self._offset_ns
        k = bisect.bisect_right(self._times, t) - 1
        if k < 0 or self._hist[k].x is None:
            return None
        prev, nxt = self._hist[k], self._next(k)
        x = prev.x
        if t > prev.t_ns:
            if nxt is None and (t - prev.t_ns) * 1e-9 > self.options.max_imu_gap_s:
                return None
            accel, gyro = readings_at(prev, nxt, t)
            x = propagate_nominal(x, 0.5 * (prev.accel + accel), 0.5 * (prev.gyro + gyro),
                                  (t - prev.t_ns) * 1e-9, self.options.noise.gravity)
        d = np.diagonal(prev.P)
        return (x.T_world_imu @ self._T_imu_cam, math.sqrt(max(d[0], d[1], d[2], 0.0)),
                math.sqrt(max(d[6], d[7], d[8], 0.0)))

    def latest_state(self) -> tuple[int, NominalState, np.ndarray, np.ndarray] | None:
        """(IMU time ns, nominal state, accel, gyro) of the latest IMU sample; None before
        initialisation (what ``fusion.dead_reckoning.DeadReckoner`` starts from)."""
        if not self._initialized or not self._hist or self._hist[-1].x is None:
            return None
        e = self._hist[-1]
        return e.t_ns, e.x, e.accel, e.gyro

    def estimate(self) -> FusedEstimate | None:
        """The fused state at the latest IMU time; None before initialisation."""
        if not self._initialized or not self._hist or self._hist[-1].x is None:
            return None
        return self._entry_estimate(self._hist[-1])

    def status(self) -> dict:
        """State, counts, last innovation statistics and reinitialisations (JSON-ready)."""
        est = self.estimate()
        return {
            "state": "initializing" if est is None else est.state,
            "seconds_since_tag": None if est is None or est.seconds_since_tag is None
            else round(est.seconds_since_tag, 3),
            "initialized": self._initialized,
            "t_ns": None if est is None else int(est.t_ns),
            "consistency": self._monitor.status(),
            "counts": dict(self._counts),
            "consecutive_gate_failures": self._consecutive_fail,
            "reinit_count": self._reinit_count,
            "reinit_reason": self._reinit_reason,
            "last_update": None if self._last_update is None else self._last_update.to_dict(),
            "yaw_offset_rad": self._yaw.yaw_offset_rad if self._yaw.ready else None,
            "options": self.options.to_dict(),
        }


__all__ = ["FilterOptions", "FusedEstimate", "FrameUpdate", "PoseFilter", "replace"]
