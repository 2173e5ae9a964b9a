"""Smooth camera trajectories with exact derivatives: position, velocity, acceleration, attitude, rates.

A ``BodyTrajectory`` combines a position path ``p_world_cam(t)`` and a roll/pitch/yaw
path of a *body* frame (x forward, y left, z up; ``R_world_body = Rz(yaw) Ry(pitch) Rx(roll)``)
with a fixed camera mount ``R_body_cam``. Both paths return their value and first two
time derivatives analytically (sums of sines, or periodic cubic splines, which are C2),
so the IMU model can compute specific force and angular rate without finite differences.

References
----------
Body rates of ZYX Euler angles: ``omega_body = Rx^T Ry^T [0,0,yaw'] + Rx^T [0,pitch',0] + [roll',0,0]``
(e.g. Sola 2017, "Quaternion kinematics for the error-state Kalman filter", sec. 4.1).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from scipy.interpolate import CubicSpline

from core.geometry import Pose, rpy_to_rotmat

log = logging.getLogger(__name__)

# Camera mounts on the body (x forward, y left, z up), columns = camera axes in body.
# Looking down: image right = body right (-y), image down = body backward (-x), optical axis = -z.
R_BODY_CAM_DOWN = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
# Looking forward: image right = -y, image down = -z, optical axis = +x.
R_BODY_CAM_FORWARD = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


@dataclass(frozen=True)
class TrajectoryState:
    """The camera's exact kinematic state at time ``t``.

    Attributes
    ----------
    t : float
        Trajectory time, s.
    p_world_cam : numpy.ndarray (3,)
        Camera position in world, m.
    v_world : numpy.ndarray (3,)
        Camera velocity in world, m/s.
    a_world : numpy.ndarray (3,)
        Camera acceleration in world (no gravity), m/s^2.
    R_world_cam : numpy.ndarray (3, 3)
        Camera orientation.
    omega_cam : numpy.ndarray (3,)
        Angular rate in the camera frame (body rates), rad/s: ``dR/dt = R [omega]x``.
    alpha_cam : numpy.ndarray (3,)
        Angular acceleration ``d omega_cam / dt``, camera frame, rad/s^2.
    """

    t: float
    p_world_cam: np.ndarray
    v_world: np.ndarray
    a_world: np.ndarray
    R_world_cam: np.ndarray
    omega_cam: np.ndarray
    alpha_cam: np.ndarray

    @property
    def T_world_cam(self) -> Pose:
        return Pose(self.R_world_cam, self.p_world_cam)


class Trajectory(Protocol):
    """Anything that gives the camera's exact state at a time (s)."""

    def state(self, t: float) -> TrajectoryState: ...


class Path3(Protocol):
    """A C2 vector function of time: ``eval(t) -> (x, dx/dt, d2x/dt2)``, each (3,)."""

    def eval(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...


@dataclass(frozen=True)
class SineSum:
    """``offset + sum_k amps[k] * sin(2 pi freqs_hz[k] t + phases[k])``, per axis.

    Attributes
    ----------
    offset : numpy.ndarray (3,)
    amps : numpy.ndarray (n, 3)
    freqs_hz : numpy.ndarray (n,)
    phases : numpy.ndarray (n, 3), rad
    """

    offset: np.ndarray
    amps: np.ndarray
    freqs_hz: np.ndarray
    phases: np.ndarray

    def eval(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        w = 2.0 * np.pi * np.asarray(self.freqs_hz, float)[:, None]  # (n, 1) rad/s
        arg = w * t + self.phases
        s, c = np.sin(arg), np.cos(arg)
        x = self.offset + np.sum(self.amps * s, axis=0)
        dx = np.sum(self.amps * w * c, axis=0)
        ddx = -np.sum(self.amps * w * w * s, axis=0)
        return x, dx, ddx


@dataclass(frozen=True)
class SumPath:
    """The sum of several paths."""

    parts: tuple

    def eval(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        x, dx, ddx = np.zeros(3), np.zeros(3), np.zeros(3)
        for p in self.parts:
            a, b, c = p.eval(t)
            x, dx, ddx = x + a, dx + b, ddx + c
        return x, dx, ddx


class PeriodicSpline:
    """A periodic cubic spline (C2) through knots ``values[i]`` at ``times[i]``; repeats forever.

    Parameters
    ----------
    times : numpy.ndarray (n,)
        Increasing knot times, s; ``times[-1] - times[0]`` is the period.
    values : numpy.ndarray (n, 3)
        Knot values; ``values[-1]`` must equal ``values[0]``.
    """

    def __init__(self, times: np.ndarray, values: np.ndarray):
        self.period_s = float(times[-1] - times[0])
        self._cs = CubicSpline(times, values, axis=0, bc_type="periodic", extrapolate="periodic")
        self._d1 = self._cs.derivative(1)
        self._d2 = self._cs.derivative(2)

    def eval(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self._cs(t), self._d1(t), self._d2(t)


def euler_body_rates(
    rpy: np.ndarray, drpy: np.ndarray, ddrpy: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Body angular rate and acceleration of ``R = Rz(yaw) Ry(pitch) Rx(roll)``.

    Parameters
    ----------
    rpy, drpy, ddrpy : numpy.ndarray (3,)
        Roll, pitch, yaw (rad) and their first and second time derivatives.

    Returns
    -------
    omega_body, alpha_body : numpy.ndarray (3,)
        rad/s and rad/s^2 in the rotated (body) frame.
    """
    r, p, _ = rpy
    dr, dp, dy = drpy
    ddr, ddp, ddy = ddrpy
    sr, cr, sp, cp = np.sin(r), np.cos(r), np.sin(p), np.cos(p)
    omega = np.array([dr - dy * sp, dp * cr + dy * sr * cp, -dp * sr + dy * cr * cp])
    alpha = np.array([
        ddr - ddy * sp - dy * cp * dp,
        ddp * cr - dp * sr * dr + ddy * sr * cp + dy * (cr * dr * cp - sr * sp * dp),
        -ddp * sr - dp * cr * dr + ddy * cr * cp + dy * (-sr * dr * cp - cr * sp * dp),
    ])
    return omega, alpha


class BodyTrajectory:
    """Camera trajectory = position path + body roll/pitch/yaw path + fixed camera mount.

    Parameters
    ----------
    position : Path3
        ``p_world_cam(t)``, m.
    attitude_rpy : Path3
        Body roll, pitch, yaw (rad) of ``R_world_body``.
    R_body_cam : numpy.ndarray (3, 3)
        Camera mount, e.g. ``R_BODY_CAM_DOWN``.
    period_s : float or None
        The trajectory repeats with this period (None: it does not repeat).
    """

    def __init__(self, position: Path3, attitude_rpy: Path3, R_body_cam: np.ndarray,
                 period_s: float | None = None):
        self.position = position
        self.attitude_rpy = attitude_rpy
        self.R_body_cam = np.asarray(R_body_cam, float)
        self.period_s = period_s

    def state(self, t: float) -> TrajectoryState:
        t = float(t)
        p, v, a = self.position.eval(t)
        rpy, drpy, ddrpy = self.attitude_rpy.eval(t)
        R_world_body = rpy_to_rotmat(*rpy)
        omega_body, alpha_body = euler_body_rates(rpy, drpy, ddrpy)
        Rt = self.R_body_cam.T
        return TrajectoryState(
            t=t,
            p_world_cam=np.asarray(p, float),
            v_world=np.asarray(v, float),
            a_world=np.asarray(a, float),
            R_world_cam=R_world_body @ self.R_body_cam,
            omega_cam=Rt @ omega_body,
            alpha_cam=Rt @ alpha_body,
        )


def smooth_closed_path(
    waypoints_xy: np.ndarray, speed_mps: float, *, corner_sigma_m: float = 0.25, knot_dt_s: float = 0.5
) -> tuple[np.ndarray, np.ndarray]:
    """Knots of a closed polyline driven at constant speed, corners rounded by a Gaussian.

    Parameters
    ----------
    waypoints_xy : numpy.ndarray (n, 2)
        Corners of the closed polyline (the last joins the first), m.
    speed_mps : float
        Nominal speed along the path, m/s.
    corner_sigma_m : float
        Gaussian smoothing along the path, m (sets the turn radius).
    knot_dt_s : float
        Knot spacing in time, s.

    Returns
    -------
    times : numpy.ndarray (m + 1,), s, from 0 to the period
    xy : numpy.ndarray (m + 1, 2), m; ``xy[-1] == xy[0]``
    """
    from scipy.ndimage import gaussian_filter1d

    pts = np.vstack([waypoints_xy, waypoints_xy[:1]]).astype(float)
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    s_knots = np.concatenate([[0.0], np.cumsum(seg)])
    length = float(s_knots[-1])
    ds = 0.01  # m, dense sampling before smoothing
    n = int(round(length / ds))
    s = np.arange(n) * (length / n)
    dense = np.column_stack([np.interp(s, s_knots, pts[:, k]) for k in range(2)])
    sigma = corner_sigma_m / (length / n)
    dense = gaussian_filter1d(dense, sigma, axis=0, mode="wrap")
    period = length / speed_mps
    m = max(8, int(round(period / knot_dt_s)))
    idx = (np.arange(m) * n) // m
    xy = np.vstack([dense[idx], dense[:1]])
    times = np.linspace(0.0, period, m + 1)
    return times, xy
