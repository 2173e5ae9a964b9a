"""Camera-only pose estimation: a Kalman filter over the tag-only camera poses.

Used instead of the EKF when there is no IMU (a recording without ``/imu``, a rig without a
BNO055, an IMU that died). The state is the camera's pose and its rates,

    x = [p_world_cam (3), v_world (3), R_world_cam (SO(3)), w_cam (3)],

with a 12-dim error state ``[dp, dv, dtheta, dw]`` (``dtheta`` on the right, camera frame, as
``fusion.tag_pose.TagPoseResult.cov_cam``; ``w_cam`` the angular rate in the camera frame).
Between frames the velocity and angular rate are driven by white acceleration and angular
acceleration noise and decay with the time constant ``motion_tau_s`` (integrated
Ornstein-Uhlenbeck, Singer's model; ``inf``: the "nearly constant velocity" model), so the
covariance grows honestly while no tag is seen (the position 1-sigma as ``sqrt(q t^3 / 3)`` at
first, ``sqrt(q tau^2 t)`` once ``t >> tau``) and the mean does not run off: a diver or a
vehicle does not keep the velocity it had when the tags went out of view for seconds (at
constant velocity, a turbid run's camera-only estimate was 2-5 m off after 5 s without a tag,
where the last tag pose held was 30-60 cm off). Each frame's tag-only pose (with its
Gauss-Newton covariance, scaled to the configured pixel noise, or to the noise its own residual
shows when that is larger: real footage is rarely as clean as the simulator's) is one 6-dof
measurement, gated by its NIS.

References
----------
Bar-Shalom, Li, Kirubarajan, "Estimation with Applications to Tracking and Navigation", 2001,
sec. 6.2.2 (continuous white-noise acceleration model, its ``Q``) and 8.2.3 (Singer's
exponentially correlated acceleration; here the velocity is the correlated one); Sola, Deray, Atchuthan, "A
micro Lie theory for state estimation in robotics", 2018 (right perturbations on SO(3)).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np

from core.geometry import Pose, exp_so3, log_so3
from fusion.ekf import chi2_gate
from fusion.state import estimate_document

log = logging.getLogger(__name__)

DIM = 12
P_SL, V_SL, TH_SL, W_SL = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12)
STATE = "vision_only"


@dataclass(frozen=True)
class VisionOnlyOptions:
    """Settings of the camera-only estimator.

    Attributes
    ----------
    accel_noise : float
        White acceleration noise density of the motion model, m/s^2/sqrt(Hz).
    angular_accel_noise : float
        White angular acceleration noise density, rad/s^2/sqrt(Hz). Both 2.0: on the simulated
        camera-only runs (tank survey at 30 fps, the hand-held extrinsics wobble at 10 fps) the
        estimate is then as close to the truth as the tag poses (median and 90th percentile) with
        a third of their jitter; at 0.5 it lagged the wobble (90th percentile 3.4x the tags').
    motion_tau_s : float
        Time constant of the velocity's and angular rate's decay while nothing measures them, s
        (``inf``: constant velocity). 0.3: on a camera-only ``turbid_wall`` run (seed 21) 69 cm
        RMSE, NEES 1.65, against 74 cm, 2.97 at 1 s and 132 cm at constant velocity; the tank
        survey and the 10 fps wobble are the same at all three.
    pixel_sigma_px : float
        Tag corner noise (1 sigma) the tag pose covariance is scaled to, px.
    tag_pose_sigma_px : float
        Pixel sigma the tag poses' ``cov_cam`` was computed for (the pipeline's ``sigma_px``).
    gate_probability : float
        Chi-square gate of a tag pose (6 dof).
    init_max_ambiguity, init_max_reproj_px : float
        A pose good enough to start from: several tags, or one with IPPE's error ratio below this
        and a reprojection RMS below ``init_max_reproj_px``, whose other IPPE solution misfits
        beyond ``single_tag_alt_probability`` of the pixel noise (``TagPoseResult.resolved``).
    single_tag_alt_probability : float
        The probability above; a lone tag it does not settle updates the state only when the
        prediction tells IPPE's two poses apart.
    init_sigma_velocity, init_sigma_rate : float
        1-sigma of the unknown velocity (m/s) and angular rate (rad/s) at the start.
    divergence_frames : int
        This many gated frames in a row restart the estimator from the next good pose.
    lost_sigma_m : float
        Largest position 1-sigma before the state is "lost" (and restarts at the next good pose).
    """

    accel_noise: float = 2.0
    angular_accel_noise: float = 2.0
    motion_tau_s: float = 0.3
    pixel_sigma_px: float = 0.5
    tag_pose_sigma_px: float = 1.0
    gate_probability: float = 0.9999
    init_max_ambiguity: float = 0.3
    single_tag_alt_probability: float = 0.95
    init_max_reproj_px: float = 3.0
    init_sigma_velocity: float = 0.5
    init_sigma_rate: float = 1.0
    divergence_frames: int = 10
    lost_sigma_m: float = 2.0

    def __post_init__(self) -> None:
        for name in ("accel_noise", "angular_accel_noise", "pixel_sigma_px", "tag_pose_sigma_px",
                     "init_sigma_velocity", "init_sigma_rate", "lost_sigma_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be > 0, got {v!r}")
        if not self.motion_tau_s > 0:  # inf: constant velocity
            raise ValueError(f"motion_tau_s must be > 0, got {self.motion_tau_s!r}")
        if not 0 < self.gate_probability < 1:
            raise ValueError(f"gate_probability must be in (0, 1), got {self.gate_probability!r}")
        if not 0 <= self.single_tag_alt_probability < 1:
            raise ValueError("single_tag_alt_probability must be in [0, 1), "
                             f"got {self.single_tag_alt_probability!r}")
        if self.divergence_frames < 1:
            raise ValueError("divergence_frames must be >= 1")

    def to_dict(self) -> dict:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


@dataclass(frozen=True)
class VisionEstimate:
    """The camera-only state at one instant: the fields of ``fusion.filter.FusedEstimate`` its
    consumers read (poses, velocity, sigmas, state), without IMU biases.

    Attributes
    ----------
    t_ns : int                        camera clock, ns
    T_world_cam, T_world_imu : Pose   (the IMU pose through ``T_imu_cam``, for the 3D view)
    v_world : numpy.ndarray (3,)      camera velocity, m/s
    w_cam : numpy.ndarray (3,)        angular rate, camera frame, rad/s
    P : numpy.ndarray (12, 12)        error-state covariance [dp, dv, dtheta (cam), dw]
    sigma_position_m : numpy.ndarray (3,)
    sigma_attitude_rad : numpy.ndarray (3,)   camera axes
    state : str                       "vision_only" ("seconds_since_tag" says how long it has
                                      coasted on the motion model) or "lost"
    seconds_since_tag : float         since the last accepted tag pose, s
    """

    t_ns: int
    T_world_cam: Pose
    T_world_imu: Pose
    v_world: np.ndarray
    w_cam: np.ndarray
    P: np.ndarray
    sigma_position_m: np.ndarray
    sigma_attitude_rad: np.ndarray
    state: str
    seconds_since_tag: float
    reset_count: int = 0  # (re)starts so far, as FusedEstimate's (MAVLink's reset_counter)

    @property
    def sigma_velocity_mps(self) -> np.ndarray:
        return np.sqrt(np.clip(np.diag(self.P)[V_SL], 0.0, None))

    def to_dict(self) -> dict:
        """JSON for ``/api/v1/pose``, the keys of ``FusedEstimate.to_dict`` that apply (no biases)."""

        d = estimate_document(self)
        d["estimator"] = STATE
        d["angular_rate_cam_radps"] = [float(a) for a in self.w_cam]
        return d


@dataclass(frozen=True)
class VisionUpdate:
    """What one frame did (the keys of ``fusion.filter.FrameUpdate.to_dict``).

    ``reason``: "ok", "initialized", "reinitialized", "no_tag_pose", "not_initialized: ...",
    "ambiguous_single_tag", "gate", "too_old".
    """

    t_ns: int
    accepted: bool
    reason: str
    n_tags: int = 0
    mahalanobis: float = float("nan")
    gate: float = float("nan")
    reinitialized: bool = False
    estimate: VisionEstimate | None = field(default=None, repr=False)

    def to_dict(self) -> dict:
        def num(v):
            return None if v is None or not math.isfinite(v) else float(v)

        return {"t_ns": int(self.t_ns), "accepted": bool(self.accepted), "reason": self.reason,
                "n_tags": int(self.n_tags), "n_corners": 4 * int(self.n_tags), "innovation_rms_px": None,
                "mahalanobis": num(self.mahalanobis), "gate": num(self.gate),
                "reinitialized": bool(self.reinitialized), "n_rejected_tags": 0, "latency_s": 0.0,
                "estimator": STATE}


def _process(dt: float, w_cam: np.ndarray, qa: float, qw: float, tau: float = math.inf
             ) -> tuple[np.ndarray, np.ndarray]:
    """(F, Q) of the error state over ``dt`` s: per axis, the position and velocity (attitude and
    rate alike, attitude on the right) of a velocity that decays with ``tau`` (module docstring;
    Bar-Shalom 6.2.2 at ``tau = inf``)."""
    eye = np.eye(3)
    a, g, qpp, qpv, qvv = _decay(dt, tau)
    F = np.eye(DIM)
    F[P_SL, V_SL] = eye * g
    F[V_SL, V_SL] = eye * a
    F[TH_SL, TH_SL] = exp_so3(-w_cam * g)  # R_true = R Exp(dth): dth moves into the new body frame
    F[TH_SL, W_SL] = eye * g
    F[W_SL, W_SL] = eye * a
    Q = np.zeros((DIM, DIM))
    for (i, j), q in (((P_SL, V_SL), qa), ((TH_SL, W_SL), qw)):
        Q[i, i] = eye * (q * qpp)
        Q[i, j] = Q[j, i] = eye * (q * qpv)
        Q[j, j] = eye * (q * qvv)
    return F, Q


def _decay(dt: float, tau: float) -> tuple[float, float, float, float, float]:
    """(velocity factor ``a``, position gain per unit velocity ``g``, and the noise's position,
    cross and velocity variances per unit density) of the integrated Ornstein-Uhlenbeck process
    over ``dt``; the constant-velocity model's at ``tau = inf``."""
    if math.isinf(tau):
        return 1.0, dt, dt**3 / 3.0, dt**2 / 2.0, dt
    a = math.exp(-dt / tau)
    g = tau * (1.0 - a)
    return (a, g, tau**2 * (dt - 2.0 * g + 0.5 * tau * (1.0 - a * a)),
            0.5 * g * g, 0.5 * tau * (1.0 - a * a))


class VisionOnlyEstimator:
    """Kalman filter of ``T_world_cam`` over tag poses (see the module docstring).

    Parameters
    ----------
    T_imu_cam : Pose
        Only to report ``T_world_imu`` alongside ``T_world_cam``.
    options : VisionOnlyOptions or None
    """

    def __init__(self, T_imu_cam: Pose | None = None, options: VisionOnlyOptions | None = None,
                 misfit=None):
        """``misfit``: a ``fusion.map_misfit.MapMisfit`` of the map the tag poses use, or None;
        when the map does not fit itself, the position covariance is held at the floor it says
        (a map error is the same in every frame: the tag poses' errors do not average out)."""
        self.options = options or VisionOnlyOptions()
        self._misfit = misfit
        self._T_cam_imu = (T_imu_cam or Pose(np.eye(3), np.zeros(3))).inverse()
        o = self.options
        self._qa = o.accel_noise**2
        self._qw = o.angular_accel_noise**2
        self._r_scale = (o.pixel_sigma_px / o.tag_pose_sigma_px) ** 2  # at least this
        self._gate = math.sqrt(chi2_gate(6, o.gate_probability))
        self._t: int | None = None
        self._p = np.zeros(3)
        self._v = np.zeros(3)
        self._R = np.eye(3)
        self._w = np.zeros(3)
        self._P = np.eye(DIM)
        self._last_tag_t: int | None = None
        self._fails = 0
        self._restart: str | None = None
        self._reinit_count = 0
        self._reinit_reason: str | None = None
        self._last_update: VisionUpdate | None = None
        self._counts = {"frames": 0, "accepted": 0, "rejected": 0, "no_tag_pose": 0}

    @property
    def initialized(self) -> bool:
        return self._t is not None

    # ------------------------------------------------------------------ model
    def _predicted(self, t_ns: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(p, v, R, w, P) propagated to ``t_ns`` without storing it."""
        dt = max(0.0, (t_ns - self._t) * 1e-9)
        if dt == 0.0:
            return self._p, self._v, self._R, self._w, self._P
        tau = self.options.motion_tau_s
        a, g = _decay(dt, tau)[:2]
        F, Q = _process(dt, self._w, self._qa, self._qw, tau)
        return (self._p + self._v * g, self._v * a, self._R @ exp_so3(self._w * g), self._w * a,
                F @ self._P @ F.T + Q)

    def _propagate(self, t_ns: int) -> None:
        self._p, self._v, self._R, self._w, self._P = self._predicted(t_ns)
        self._t = max(self._t, t_ns)

    def _good_fix(self, tag_pose) -> bool:
        o = self.options
        return (tag_pose is not None and tag_pose.reproj_rms_px <= o.init_max_reproj_px
                and tag_pose.resolved(o.init_max_ambiguity, o.pixel_sigma_px, o.single_tag_alt_probability))

    def _initialize(self, t_ns: int, tag_pose, why: str | None) -> VisionUpdate:
        o = self.options
        T = tag_pose.T_world_cam
        self._t, self._p, self._R = int(t_ns), T.t.copy(), T.R.copy()
        self._v, self._w = np.zeros(3), np.zeros(3)
        P = np.zeros((DIM, DIM))
        cov = self._measurement_cov(tag_pose)  # [dtheta, dp]
        P[TH_SL, TH_SL] = cov[:3, :3]
        P[P_SL, P_SL] = cov[3:, 3:]
        P[P_SL, TH_SL] = cov[3:, :3]
        P[TH_SL, P_SL] = cov[:3, 3:]
        P[V_SL, V_SL] = np.eye(3) * o.init_sigma_velocity**2
        P[W_SL, W_SL] = np.eye(3) * o.init_sigma_rate**2
        self._P = P
        self._last_tag_t = int(t_ns)
        self._fails = 0
        self._restart = None
        if why is not None:
            self._reinit_count += 1
            self._reinit_reason = why
            log.warning("vision-only estimator restarted from a tag pose: %s", why)
        else:
            log.info("vision-only estimator started from a %d-tag pose", tag_pose.n_tags)
        return VisionUpdate(int(t_ns), True, "reinitialized" if why else "initialized", tag_pose.n_tags,
                            reinitialized=why is not None, estimate=self._estimate(self._t))

    def _measurement_cov(self, tag_pose) -> np.ndarray:
        """``cov_cam`` scaled to the pixel noise: the configured one, or the a-posteriori one of the
        pose's own residual when larger, ``sum r^2 / (2 n - 6)`` over its n corners (its RMS is
        ``sqrt(sum r^2 / n)``), so a blurred frame does not make the estimator overconfident."""
        n = 4 * max(tag_pose.n_tags, 1)
        sigma_fit = tag_pose.reproj_rms_px * math.sqrt(n / (2.0 * n - 6.0))
        scale = max(self._r_scale, (sigma_fit / self.options.tag_pose_sigma_px) ** 2)
        return tag_pose.cov_cam * scale

    # ------------------------------------------------------------------ frames
    def add_frame(self, t_ns: int, tag_pose) -> VisionUpdate:
        """Apply one frame's tag-only pose (a ``TagPoseResult`` or None) at its exposure time."""
        self._counts["frames"] += 1
        t = int(t_ns)
        up = self._add(t, tag_pose)
        self._last_update = up
        self._counts["accepted" if up.accepted else ("no_tag_pose" if tag_pose is None else "rejected")] += 1
        return up

    def _add(self, t: int, tag_pose) -> VisionUpdate:
        o = self.options
        if self._t is None:
            if not self._good_fix(tag_pose):
                why = "no tag pose" if tag_pose is None else "no unambiguous tag pose yet"
                return VisionUpdate(t, False, f"not_initialized: {why}")
            return self._initialize(t, tag_pose, None)
        if t < self._t:
            return VisionUpdate(t, False, "too_old")
        self._propagate(t)
        if self._restart is None and self._state_name(t) == "lost":
            self._restart = "position 1-sigma above lost_sigma_m"
        if self._restart is not None and self._good_fix(tag_pose):
            return self._initialize(t, tag_pose, self._restart)
        if tag_pose is None:
            return VisionUpdate(t, False, "no_tag_pose", estimate=self._estimate(t))
        if self._misfit is not None:
            self._misfit.add(t, tag_pose)
        if tag_pose.n_tags == 1 and tag_pose.ambiguity > o.init_max_ambiguity:
            return VisionUpdate(t, False, "ambiguous_single_tag", 1, estimate=self._estimate(t))
        H = np.zeros((6, DIM))
        H[:3, TH_SL] = np.eye(3)
        H[3:, P_SL] = np.eye(3)
        Rm = self._measurement_cov(tag_pose)
        S = H @ self._P @ H.T + Rm
        try:
            y, d = self._innovation(tag_pose.T_world_cam, S)
            alt = tag_pose.alt_T_world_cam
            if (tag_pose.n_tags == 1 and alt is not None and not tag_pose.resolved(
                    o.init_max_ambiguity, o.pixel_sigma_px, o.single_tag_alt_probability)):
                # A lone tag the pixels do not settle: the prediction must. Both of IPPE's poses
                # within the gate: neither is taken (on a turbid camera-only run the wrong one,
                # 60-80 cm off, passed the gate of a prediction with a 20-30 cm sigma); only the
                # other within it: that one is the tag's pose.
                y_alt, d_alt = self._innovation(alt, S)
                if d_alt <= self._gate:
                    if d <= self._gate:
                        return VisionUpdate(t, False, "ambiguous_single_tag", 1, estimate=self._estimate(t))
                    y, d = y_alt, d_alt
        except np.linalg.LinAlgError:
            return VisionUpdate(t, False, "singular", tag_pose.n_tags, estimate=self._estimate(t))
        if d > self._gate:
            self._fails += 1
            if self._fails >= o.divergence_frames and self._good_fix(tag_pose):
                return self._initialize(t, tag_pose, f"{self._fails} consecutive tag poses failed the gate")
            return VisionUpdate(t, False, "gate", tag_pose.n_tags, d, self._gate, estimate=self._estimate(t))
        K = np.linalg.solve(S, H @ self._P).T  # P H^T S^-1 (S and P symmetric)
        dx = K @ y
        IKH = np.eye(DIM) - K @ H
        self._P = IKH @ self._P @ IKH.T + K @ Rm @ K.T  # Joseph form: stays symmetric positive
        self._P = 0.5 * (self._P + self._P.T)
        if self._misfit is not None:
            self._P = self._misfit.floor_fix(self._P, P_SL, tag_pose.T_world_cam,
                                             self._misfit.corners(tag_pose.tag_ids))
        self._p = self._p + dx[P_SL]
        self._v = self._v + dx[V_SL]
        self._R = self._R @ exp_so3(dx[TH_SL])
        self._w = self._w + dx[W_SL]
        self._fails = 0
        self._last_tag_t = t
        return VisionUpdate(t, True, "ok", tag_pose.n_tags, d, self._gate, estimate=self._estimate(t))

    def _innovation(self, T_world_cam: Pose, S: np.ndarray) -> tuple[np.ndarray, float]:
        """A pose's innovation ``[dtheta, dp]`` (as ``cov_cam``) from the state, and its
        Mahalanobis distance under ``S``."""
        y = np.concatenate([log_so3(self._R.T @ T_world_cam.R), T_world_cam.t - self._p])
        return y, math.sqrt(max(float(y @ np.linalg.solve(S, y)), 0.0))

    # ------------------------------------------------------------------ outputs
    def _state_name(self, t: int, P: np.ndarray | None = None) -> str:
        P = self._P if P is None else P
        sig = math.sqrt(max(P[0, 0], P[1, 1], P[2, 2], 0.0))
        if sig > self.options.lost_sigma_m or not np.isfinite(self._p).all():
            return "lost"
        return STATE  # DESIGN.md's state without an IMU; seconds_since_tag tells a coast apart

    def _estimate(self, t: int) -> VisionEstimate:
        p, v, R, w, P = self._predicted(t)
        T_world_cam = Pose(R, p)
        d = np.clip(np.diag(P), 0.0, None)
        since = (t - self._last_tag_t) * 1e-9 if self._last_tag_t is not None else math.inf
        return VisionEstimate(
            t_ns=int(t), T_world_cam=T_world_cam, T_world_imu=T_world_cam @ self._T_cam_imu,
            v_world=v.copy(), w_cam=w.copy(), P=P.copy(), sigma_position_m=np.sqrt(d[P_SL]),
            sigma_attitude_rad=np.sqrt(d[TH_SL]), state=self._state_name(t, P), seconds_since_tag=since,
            reset_count=self._reinit_count + 1)

    def estimate_at(self, t_ns: int) -> VisionEstimate | None:
        """The state predicted to ``t_ns`` (not before the latest frame); None before the first fix."""
        if self._t is None or t_ns < self._t:
            return None
        return self._estimate(int(t_ns))

    def estimate(self) -> VisionEstimate | None:
        """The state at the latest frame; None before the first fix."""
        return None if self._t is None else self._estimate(self._t)

    def predict_camera(self, t_ns: int) -> tuple[Pose, float, float] | None:
        """(``T_world_cam`` at ``t_ns``, largest position 1-sigma m, largest attitude 1-sigma rad): where
        the tracking detector searches (as ``PoseFilter.predict_camera``); None when not following."""
        if self._t is None or self._restart is not None or t_ns < self._t:
            return None
        p, _, R, _, P = self._predicted(int(t_ns))
        d = np.diagonal(P)
        return Pose(R, p), math.sqrt(max(d[0], d[1], d[2], 0.0)), math.sqrt(max(d[6], d[7], d[8], 0.0))

    def status(self) -> dict:
        """State, counts, the last update and restarts (JSON-ready; the keys of ``PoseFilter.status``)."""
        est = self.estimate()
        return {
            "state": "initializing" if est is None else est.state,
            "estimator": STATE,
            "initialized": est is not None,
            "t_ns": None if est is None else int(est.t_ns),
            "seconds_since_tag": None if est is None else float(est.seconds_since_tag),
            "counts": dict(self._counts),
            "consecutive_gate_failures": self._fails,
            "reinit_count": self._reinit_count,
            "reinit_reason": self._reinit_reason,
            "last_update": None if self._last_update is None else self._last_update.to_dict(),
            "options": self.options.to_dict(),
        }
