"""The MAVLink output: the fused pose to an autopilot (ArduSub) as ODOMETRY, or as
VISION_POSITION_ESTIMATE + VISION_SPEED_ESTIMATE, at the camera rate (pymavlink, MAVLink 2).

Frames. Our ``world`` (the tag map's frame, z up) is taken as ENU-like: world x is east, y is
north, z is up. The autopilot's local frame is NED: ``n = y``, ``e = x``, ``d = -z``
(``R_ned_world``). The vehicle body is FRD; where the camera sits on it is the configuration's
``T_body_cam`` (``cam_x_m``, ``cam_y_m``, ``cam_z_m`` like ArduPilot's ``VISO_POS_*``, and the
named ``cam_orientation``). The pose sent is the vehicle body's, ``T_ned_body``, so ArduPilot's
``VISO_POS_*`` must stay 0 and ``VISO_ORIENT`` 0 (the offset is applied here, once).

What is sent, and when (DESIGN.md "Filter states"): nothing while the filter is
``initializing`` or ``lost``, or while its largest 1-sigma position exceeds ``max_sigma_m``;
while ``coasting`` the grown covariance goes with the pose. ``reset_counter`` is the estimate's
``reset_count`` (mod 256), so the autopilot sees every reinitialisation as a jump to accept.
Time stamps are the sender's clock (the sensor clock of the estimates, microseconds), and an
incoming TIMESYNC request is answered on that clock. A HEARTBEAT goes out every second as
``MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY``; an optional SET_GPS_GLOBAL_ORIGIN (every 10 s) lets
ArduSub's EKF start without a GPS.

References: MAVLink common.xml (ODOMETRY #331, VISION_POSITION_ESTIMATE #102, TIMESYNC #111);
ArduPilot "Non-GPS Navigation" / "Cameras and Gimbals: VISO" documentation.
"""

from __future__ import annotations

import logging
import math
import os
import time
from dataclasses import dataclass

import numpy as np

from app.outputs.base import QueuedOutput
from core.geometry import Pose, rotmat_to_quat, rotmat_to_rpy, skew
from core.samples import Frame, ImuSample
from fusion.pipeline import FrameResult
from fusion.state import BG_SL, P_SL, TH_SL, V_SL

log = logging.getLogger(__name__)

# world (x east, y north, z up) -> NED
R_NED_WORLD = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])

# R_body_cam (columns: the camera's x right, y down, z optical axis in body FRD) per named mount.
CAM_ORIENTATIONS: dict[str, np.ndarray] = {
    # looking forward, image upright: x right = body right, y down = body down, z = forward
    "forward": np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]),
    # looking down, image top towards the bow: x = right, y = aft, z = down
    "down": np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]),
}

HEARTBEAT_S = 1.0
ORIGIN_S = 10.0
SEND_STATES = ("tracking", "coasting", "vision_only")


def upper_triangle(C: np.ndarray) -> list[float]:
    """Row-major upper triangle of a square matrix (MAVLink's 21 / 9 covariance fields)."""
    n = C.shape[0]
    return [float(C[i, j]) for i in range(n) for j in range(i, n)]


def body_pose(T_world_cam: Pose, T_body_cam: Pose) -> Pose:
    """``T_ned_body`` from the camera's pose in the world and its mount on the vehicle."""
    T_world_body = T_world_cam @ T_body_cam.inverse()
    return Pose(R_NED_WORLD @ T_world_body.R, R_NED_WORLD @ T_world_body.t)


@dataclass(frozen=True)
class Odometry:
    """One estimate in ArduPilot's conventions.

    Attributes
    ----------
    t_us : int                     sender's time, microseconds
    p_ned : ndarray (3,)           body origin, m, NED
    q_ned_body_wxyz : ndarray (4,)
    rpy : ndarray (3,)             roll, pitch, yaw of ``R_ned_body``, rad
    v_body : ndarray (3,)          body origin velocity, m/s, FRD
    v_ned : ndarray (3,)           the same in NED
    rate_body : ndarray (3,)       angular rate, rad/s, FRD (bias-corrected gyro)
    pose_cov : ndarray (6, 6)      [x y z (NED, m), roll pitch yaw (body, rad)]
    vel_cov : ndarray (6, 6)       [vx vy vz (FRD, m/s), rates (rad/s)]
    vel_ned_cov : ndarray (3, 3)
    sigma_m : float                largest 1-sigma of the body position
    """

    t_us: int
    p_ned: np.ndarray
    q_ned_body_wxyz: np.ndarray
    rpy: np.ndarray
    v_body: np.ndarray
    v_ned: np.ndarray
    rate_body: np.ndarray
    pose_cov: np.ndarray
    vel_cov: np.ndarray
    vel_ned_cov: np.ndarray
    sigma_m: float


def to_odometry(est, T_body_cam: Pose, gyro_imu: np.ndarray | None) -> Odometry:
    """A ``fusion.filter.FusedEstimate`` as the vehicle body's odometry in NED / FRD.

    The error state is ``[dp (world), dv (world), dtheta (imu, R = R_hat Exp(dtheta)), dbg, dba]``;
    with ``p_body = p_imu + R_world_imu p_imu_body`` and ``R_world_body = R_world_imu R_imu_body``
    the Jacobians are ``d p_body = dp - R_world_imu [p_imu_body]x dtheta`` and
    ``dtheta_body = R_body_imu dtheta``; ``v_body = R_body_world v`` adds
    ``R_body_imu [R_imu_world v]x dtheta``, and the rate ``R_body_imu (gyro - bg)`` adds ``-R_body_imu dbg``.
    """
    T_world_body = est.T_world_cam @ T_body_cam.inverse()
    T_imu_body = est.T_world_imu.inverse() @ T_world_body
    R_wi = est.T_world_imu.R
    R_bi = T_imu_body.R.T
    p_ib = T_imu_body.t
    R_bw = T_world_body.R.T
    omega_imu = np.zeros(3)
    if gyro_imu is not None:
        omega_imu = np.asarray(gyro_imu, float) - est.gyro_bias
        if est.gyro_gain is not None:
            omega_imu = omega_imu + est.gyro_gain @ omega_imu  # (I + G) (gyro - bg)
    # the body origin's velocity adds the lever arm's omega x r
    v_world = est.v_world + R_wi @ np.cross(omega_imu, p_ib)
    v_body = R_bw @ v_world
    R_ned_body = R_NED_WORLD @ T_world_body.R

    J = np.zeros((6, est.P.shape[0]))
    J[0:3, P_SL] = R_NED_WORLD
    J[0:3, TH_SL] = -R_NED_WORLD @ R_wi @ skew(p_ib)
    J[3:6, TH_SL] = R_bi
    pose_cov = J @ est.P @ J.T
    Jv = np.zeros((6, est.P.shape[0]))
    Jv[0:3, V_SL] = R_bw
    Jv[0:3, TH_SL] = R_bi @ skew(R_wi.T @ est.v_world)
    Jv[3:6, BG_SL] = -R_bi
    vel_cov = Jv @ est.P @ Jv.T
    Jn = R_NED_WORLD @ est.P[V_SL, V_SL] @ R_NED_WORLD.T
    sigma = math.sqrt(max(float(np.max(np.diag(pose_cov)[:3])), 0.0))
    return Odometry(
        t_us=int(est.t_ns) // 1000, p_ned=R_NED_WORLD @ T_world_body.t,
        q_ned_body_wxyz=rotmat_to_quat(R_ned_body), rpy=rotmat_to_rpy(R_ned_body),
        v_body=v_body, v_ned=R_NED_WORLD @ v_world, rate_body=R_bi @ omega_imu,
        pose_cov=0.5 * (pose_cov + pose_cov.T), vel_cov=0.5 * (vel_cov + vel_cov.T),
        vel_ned_cov=0.5 * (Jn + Jn.T), sigma_m=sigma,
    )


def quality(state: str, sigma_m: float, max_sigma_m: float) -> int:
    """ODOMETRY ``quality`` (1 worst .. 100 best): 100 at zero sigma, falling linearly to 1 at
    ``max_sigma_m``; the filter's own trust, for ArduPilot's ``VISO_QUAL_MIN``."""
    if state not in SEND_STATES:
        return -1
    return int(max(1, min(100, round(100.0 * (1.0 - sigma_m / max_sigma_m)))))


def _pymavlink():
    """pymavlink's ``mavutil`` speaking MAVLink 2 (ODOMETRY is a MAVLink 2 message). pymavlink
    picks its protocol from ``MAVLINK20`` when ``mavutil`` is first imported; if it was imported
    before, its dialect is loaded again for MAVLink 2 (process-wide: pymavlink has one)."""
    os.environ["MAVLINK20"] = "1"
    from pymavlink import mavutil

    if mavutil.mavlink.WIRE_PROTOCOL_VERSION != "2.0":
        mavutil.set_dialect(mavutil.current_dialect)
    return mavutil


class MavlinkOutput(QueuedOutput):
    """Sends the fused pose over ``url`` (pymavlink's ``udpout:H:P``, ``udpin:H:P``, ``tcp:H:P``,
    ``tcpin:H:P`` or a serial device at ``baud``).

    Parameters
    ----------
    url : str
    baud : int
        Serial links only.
    message : {"odometry", "vision"}
        ODOMETRY, or VISION_POSITION_ESTIMATE + VISION_SPEED_ESTIMATE.
    T_body_cam : Pose
        The camera on the vehicle (body FRD).
    max_sigma_m : float
        Send nothing while the largest 1-sigma of the body position is above it.
    system_id : int
        Ours, which is the vehicle's (a companion computer shares its autopilot's system id); also
        the target of SET_GPS_GLOBAL_ORIGIN.
    origin : (lat deg, lon deg, alt m) or None
        Sent as SET_GPS_GLOBAL_ORIGIN when given.
    """

    name = "mavlink"
    tick_s = 0.05

    def __init__(self, url: str, *, baud: int = 115200, message: str = "odometry",
                 T_body_cam: Pose | None = None, max_sigma_m: float = 0.5, system_id: int = 1,
                 origin: tuple[float, float, float] | None = None, blocking: bool = False,
                 max_queue: int = 64):
        super().__init__(max_queue=max_queue, blocking=blocking)
        if message not in ("odometry", "vision"):
            raise ValueError(f"message must be 'odometry' or 'vision', got {message!r}")
        if not (isinstance(url, str) and url.strip()):
            raise ValueError("the MAVLink url must not be empty")
        if not (max_sigma_m > 0):
            raise ValueError(f"max_sigma_m must be > 0, got {max_sigma_m!r}")
        if not (1 <= int(system_id) <= 255):
            raise ValueError(f"system_id must be in 1..255, got {system_id!r}")
        self.url = url.strip()
        self.baud = int(baud)
        self.message = message
        if T_body_cam is None:
            T_body_cam = Pose(CAM_ORIENTATIONS["forward"], np.zeros(3))
        self.T_body_cam = T_body_cam
        self.max_sigma_m = float(max_sigma_m)
        self.system_id = int(system_id)
        self.origin = origin
        self.conn = None
        self._gyro_imu: np.ndarray | None = None
        self._clock: tuple[int, int] | None = None  # (sender t_ns, monotonic ns) of the last estimate
        self._next_heartbeat = 0.0
        self._next_origin = 0.0
        self._filter_state = "initializing"
        self.peer: dict | None = None
        self._mav = _pymavlink()  # an ImportError here is the caller's clear refusal

    # -- the pipeline thread ---------------------------------------------------------------
    def on_imu(self, sample: ImuSample) -> None:
        """Keep the latest gyro for the angular rate; pose messages go at the camera rate."""
        self._gyro_imu = np.asarray(sample.gyro, float)

    def on_frame(self, frame: Frame, result: FrameResult) -> None:
        est = self.context.estimate() if self.context is not None else None
        if est is None:
            self.stats.count("withheld_initializing")
            return
        self._put(("frame", (est, self._gyro_imu), None))

    # -- its own thread --------------------------------------------------------------------
    def opened(self) -> None:
        if self.conn is None:
            self.open()

    def open(self) -> None:
        """Open the link (``OSError`` for a serial device or a port that cannot be opened)."""
        mav = self._mav
        self.conn = mav.mavlink_connection(self.url, baud=self.baud, source_system=self.system_id,
                                           source_component=mav.mavlink.MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY,
                                           autoreconnect=True)
        log.info("MAVLink output on %s (system %d, component %d), sending %s", self.url, self.system_id,
                 mav.mavlink.MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY, self.message)

    def now_ns(self) -> int:
        """The sender's clock: the estimates' sensor time, carried on by the monotonic clock."""
        if self._clock is None:
            return time.monotonic_ns()
        t_ns, mono = self._clock
        return t_ns + (time.monotonic_ns() - mono)

    def handle(self, kind: str, event, result) -> bool:
        est, gyro = event
        self._clock = (int(est.t_ns), time.monotonic_ns())
        self._filter_state = est.state
        if est.state not in SEND_STATES:
            self.stats.count(f"withheld_{est.state}")
            return False
        odo = to_odometry(est, self.T_body_cam, gyro)
        if not (odo.sigma_m <= self.max_sigma_m):
            self.stats.count("withheld_sigma")
            return False
        reset = int(est.reset_count) % 256
        m = self.conn.mav
        if self.message == "odometry":
            ml = self._mav.mavlink
            m.odometry_send(odo.t_us, ml.MAV_FRAME_LOCAL_FRD, ml.MAV_FRAME_BODY_FRD,
                            *map(float, odo.p_ned), [float(v) for v in odo.q_ned_body_wxyz],
                            *map(float, odo.v_body), *map(float, odo.rate_body),
                            upper_triangle(odo.pose_cov), upper_triangle(odo.vel_cov), reset,
                            ml.MAV_ESTIMATOR_TYPE_VIO, quality(est.state, odo.sigma_m, self.max_sigma_m))
        else:
            m.vision_position_estimate_send(odo.t_us, *map(float, odo.p_ned), *map(float, odo.rpy),
                                            upper_triangle(odo.pose_cov), reset)
            # this message's covariance is the full 3 x 3, row-major (not a triangle)
            m.vision_speed_estimate_send(odo.t_us, *map(float, odo.v_ned),
                                         [float(v) for v in odo.vel_ned_cov.ravel()], reset)
        return True

    def tick(self) -> None:
        """Heartbeat, origin, and what came in (TIMESYNC requests answered, peers noted)."""
        if self.conn is None:
            return
        ml = self._mav.mavlink
        now = time.monotonic()
        if now >= self._next_heartbeat:
            self._next_heartbeat = now + HEARTBEAT_S
            status = ml.MAV_STATE_ACTIVE if self._filter_state in SEND_STATES else ml.MAV_STATE_STANDBY
            self.conn.mav.heartbeat_send(ml.MAV_TYPE_ONBOARD_CONTROLLER, ml.MAV_AUTOPILOT_INVALID, 0, 0,
                                         status)
            self.stats.count("heartbeat")
        if self.origin is not None and now >= self._next_origin:
            self._next_origin = now + ORIGIN_S
            lat, lon, alt = self.origin
            self.conn.mav.set_gps_global_origin_send(self.system_id, round(lat * 1e7), round(lon * 1e7),
                                                     round(alt * 1000.0), self.now_ns() // 1000)
            self.stats.count("origin")
        for _ in range(50):  # bounded: the heartbeat must not starve behind a flood
            msg = self.conn.recv_match(blocking=False)
            if msg is None:
                break
            kind = msg.get_type()
            if kind == "TIMESYNC" and msg.tc1 == 0:
                self.conn.mav.timesync_send(self.now_ns(), msg.ts1)
                self.stats.count("timesync")
            elif kind == "HEARTBEAT" and msg.get_srcComponent() != ml.MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY:
                self.peer = {"system": msg.get_srcSystem(), "component": msg.get_srcComponent(),
                             "type": int(msg.type), "seen_monotonic_s": round(now, 3)}

    def closed(self) -> None:
        if self.conn is not None:
            self.conn.close()

    def health(self) -> dict:
        h = super().health()
        h.update(url=self.url, message=self.message, filter_state=self._filter_state,
                 peer=None if self.peer is None else dict(self.peer))
        return h
