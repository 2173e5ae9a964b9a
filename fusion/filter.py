"""The public pose filter: an error-state EKF of the IMU pose, fed by BNO055 samples and tag frames.

``PoseFilter`` keeps a short history of (IMU sample, state, covariance) so that a camera
frame, which reaches it up to ~35 ms after the IMU samples of its exposure, is applied at its
own time and the later samples are re-propagated. It initialises from the first good tag
pose (multi-tag, or one unambiguous tag) plus gravity alignment, propagates through outages,
gates every frame (chi-square) and reinitialises when innovations keep failing the gate.

The parts, each a job: ``filter_types`` (options and results), ``filter_history`` (the history
and re-propagation), ``filter_init`` ((re)initialisation) and ``filter_status`` (the state
machine and status); every name still imports from here.
"""

from __future__ import annotations

import bisect
import logging
import math
from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from calibration_store.schema import CameraCalibration, Extrinsics, TagMap
from core.geometry import Pose
from fusion.consistency import ConsistencyMonitor
from fusion.filter_history import HistoryEntry, ImuHistoryMixin
from fusion.filter_init import InitialisationMixin
from fusion.filter_status import FilterStatusMixin
from fusion.filter_types import (
    ATTITUDE_SOURCES,
    LONG_GAP_FACTOR,
    STATES,
    TAG_MEASUREMENTS,
    FilterOptions,
    FrameUpdate,
    FusedEstimate,
)
from fusion.map_misfit import MapMisfit
from fusion.propagate import propagate_nominal, readings_at
from fusion.state import P_SL, TH_SL, NominalState
from fusion.update_attitude import YawOffsetEstimator, attitude_update
from fusion.update_tags import CornerNoise, TagUpdate, corner_observations, tag_corner_update, tag_pose_update

log = logging.getLogger(__name__)


class PoseFilter(ImuHistoryMixin, InitialisationMixin, FilterStatusMixin):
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
        self._hist: list[HistoryEntry] = []
        self._times: list[int] = []
        self._initialized = False
        self._converged = False  # "tracking" reached since the last (re)initialisation
        self._last_accept_t: int | None = None
        self._last_att_t: int | None = None
        self._yaw = YawOffsetEstimator(o.yaw_offset_tau_s)
        self._consecutive_fail = 0
        self._first_fail_t: int | None = None
        self._monitor = ConsistencyMonitor(o.consistency)
        self._misfit = MapMisfit(tagmap, camera, o.map_misfit, o.pixel_sigma_px)
        self._needs_reinit: str | None = None
        self._reinit_count = 0
        self._init_tags = 0  # tags of the fix the state was (re)initialised from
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
        e = HistoryEntry(t, a, w)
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
            if gap > self.options.max_imu_gap_s:
                e.gap_s = gap  # kept on the entry: a re-propagation across it widens it again
            self._step(prev, e)
            self._maybe_attitude(e, sample)
        self._append(e)

    def _maybe_attitude(self, e: HistoryEntry, sample) -> None:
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

    def _apply_attitude(self, e: HistoryEntry, count: bool = False) -> None:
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
        self._misfit.add(t, tag_pose, self._monitor.scale)
        obs = self._misfit.widen(corner_observations(detections, self.tagmap))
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
        if self._outvoted(tag_pose, e):
            re = self._initialize(t, tag_pose, int(t_ns), latency, reinit=True,
                                  why=f"a {tag_pose.n_tags}-tag fix contradicts the state begun from "
                                      f"{self._init_tags} tag(s), not yet tracking")
            if re.accepted:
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

    def _finish(self, up: FrameUpdate) -> FrameUpdate:
        self._last_update = up
        return up

    def _apply_frame(self, e: HistoryEntry, obs, tag_pose) -> TagUpdate:
        o = self.options
        if o.tag_measurement == "pose":
            if tag_pose is None:
                return TagUpdate(False, "no_tag_pose", e.x, e.P)
            if not self._resolved(tag_pose, o.init_max_ambiguity):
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
            P = res.P
            if self._misfit.sigma_m > 0:
                # The tilt as known before these tags (the posterior's would count them twice), in
                # world axes, the larger of roll's and pitch's; the floor for the tags the update used.
                # No better than the accelerometer's bias before any tag (its prior) allows: gravity
                # cannot tell a tilt from a horizontal bias, and what the filter knows beyond that it
                # learnt from earlier frames of the same map (credited, a map drawn afresh, tags
                # 1.5 cm off, read NEES 6.0 with 10 % of frames beyond 3 sigma; with this, 3.5, 0 %).
                R_wi = e.x.R_world_imu
                P_w = R_wi @ e.P[TH_SL, TH_SL] @ R_wi.T
                sig_tilt = math.sqrt(max(float(P_w[0, 0]), float(P_w[1, 1]),
                                         (o.noise.accel_bias_prior / o.noise.gravity) ** 2))
                used = res.used if res.used is not None else np.ones(obs.n // 4, bool)
                obj = obs.obj_world.reshape(-1, 4, 3)[used].reshape(-1, 3)
                P = self._misfit.floor_fix(P, P_SL, res.x.T_world_imu @ self._T_imu_cam, obj, sig_tilt)
            e.x, e.P = res.x, P
        return res


    # ------------------------------------------------------------------ outputs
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


__all__ = ["ATTITUDE_SOURCES", "LONG_GAP_FACTOR", "STATES", "TAG_MEASUREMENTS", "FilterOptions",
           "FrameUpdate", "FusedEstimate", "HistoryEntry", "PoseFilter", "replace"]
