"""The pose filter's settings and what it reports: ``FilterOptions``, ``FusedEstimate``, ``FrameUpdate``.

Also the names the filter's states and modes take (``STATES``, ``ATTITUDE_SOURCES``,
``TAG_MEASUREMENTS``). Everything here imports from ``fusion.filter`` as well.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np

from core.geometry import Pose
from fusion.consistency import ConsistencyOptions
from fusion.map_misfit import MapMisfitOptions
from fusion.noise import ImuNoise
from fusion.state import BA_SL, BG_SL, KA_SL, KG_SL, V_SL, estimate_document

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
    single_tag_alt_probability : float
        ... and only if IPPE's other solution misfits the corners beyond this probability of the
        pixel noise (``pixel_sigma_px`` as the innovation monitor scales it;
        ``TagPoseResult.resolved``): a ratio below 0.3 still chose the wrong solution for about
        10 % of the single tags on the simulated turbid recordings.
    init_max_reproj_px : float
        A tag pose initialises only if its reprojection RMS is below this, px ...
    inconsistent_fix_max_reproj_px : float
        ... or, with at least ``inconsistent_fix_min_tags`` tags, below this, its covariance
        widened by its misfit (a map off by centimetres: each tag fits, no one pose fits all).
    inconsistent_fix_min_tags : int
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
    map_misfit : MapMisfitOptions
        When the tag map counts as off by centimetres (``fusion.map_misfit``).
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
    single_tag_alt_probability: float = 0.95
    init_max_reproj_px: float = 3.0
    inconsistent_fix_max_reproj_px: float = 12.0
    inconsistent_fix_min_tags: int = 3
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
    map_misfit: MapMisfitOptions = MapMisfitOptions()

    def __post_init__(self) -> None:
        if self.attitude_source not in ATTITUDE_SOURCES:
            raise ValueError(f"attitude_source must be one of {ATTITUDE_SOURCES}, "
                             f"got {self.attitude_source!r}")
        if self.tag_measurement not in TAG_MEASUREMENTS:
            raise ValueError(f"tag_measurement must be one of {TAG_MEASUREMENTS}, "
                             f"got {self.tag_measurement!r}")
        if not 0.0 < self.gate_probability < 1.0:
            raise ValueError(f"gate_probability must be in (0, 1), got {self.gate_probability}")
        if not 0.0 <= self.single_tag_alt_probability < 1.0:
            raise ValueError("single_tag_alt_probability must be in [0, 1), "
                             f"got {self.single_tag_alt_probability}")
        for name in ("pixel_sigma_px", "history_s", "range_ref_m", "view_cos_min", "init_sigma_velocity",
                     "tracking_timeout_s", "tracking_sigma_m", "lost_sigma_m", "attitude_sigma_rad",
                     "attitude_rate_hz", "yaw_offset_tau_s", "max_imu_gap_s", "init_max_reproj_px",
                     "inconsistent_fix_max_reproj_px", "divergence_s", "gap_accel_sigma", "gap_rate_sigma"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"FilterOptions.{name} must be > 0, got {v!r}")
        if self.max_iterations < 1 or self.divergence_frames < 1 or self.inconsistent_fix_min_tags < 2:
            raise ValueError("max_iterations and divergence_frames must be >= 1, "
                             "inconsistent_fix_min_tags >= 2")

    def to_dict(self) -> dict:
        nested = ("noise", "consistency", "map_misfit")
        d = {k: getattr(self, k) for k in self.__dataclass_fields__ if k not in nested}
        d["noise"] = self.noise.to_dict()
        d["consistency"] = {k: getattr(self.consistency, k) for k in self.consistency.__dataclass_fields__}
        d["map_misfit"] = {k: getattr(self.map_misfit, k) for k in self.map_misfit.__dataclass_fields__}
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
    P : numpy.ndarray (33, 33)       error-state covariance [dp, dv, dtheta (imu), dbg, dba, dK, dG]
    sigma_position_m : numpy.ndarray (3,)     1-sigma of the IMU position, world axes
    sigma_attitude_rad : numpy.ndarray (3,)   1-sigma of the attitude error, imu axes
    state : str                      one of ``STATES``
    seconds_since_tag : float or None  since the last accepted tag update (None: none yet)
    reset_count : int                (re)initialisations so far (1 after the first fix)
    accel_gain : numpy.ndarray (3, 3) or None  the accelerometer's sensitivity correction ``K``
    gyro_gain : numpy.ndarray (3, 3) or None   the gyroscope's sensitivity correction ``G``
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
    gyro_gain: np.ndarray | None = None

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
        if self.gyro_gain is not None:
            d["gyro_gain"] = [float(a) for a in np.ravel(self.gyro_gain)]
            d["sigma"]["gyro_gain"] = [float(a) for a in np.sqrt(np.clip(np.diag(self.P)[KG_SL], 0, None))]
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

