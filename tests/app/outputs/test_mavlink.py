"""The MAVLink output, decoded by pymavlink from a real UDP socket on 127.0.0.1: frame conversion,
covariance, reset counter, silence while the filter cannot be trusted, TIMESYNC, heartbeat, the
health line, and a scripted simulated run (rate, truth, a forced reinitialisation)."""

from __future__ import annotations

import socket
import time

import numpy as np
import pytest

from app.compose import mavlink_output, pipeline_options, run_with_outputs
from app.config import Config, load_config
from app.outputs.base import OutputContext
from app.outputs.mavlink import CAM_ORIENTATIONS, R_NED_WORLD, MavlinkOutput, to_odometry, upper_triangle
from calibration_store.schema import Calibration, TagMap
from core.geometry import Pose, exp_so3, rotmat_to_quat
from core.samples import Frame, ImuSample
from fusion.filter import FusedEstimate

mavlink2 = pytest.importorskip("pymavlink.dialects.v20.ardupilotmega")


class Receiver:
    """A plain UDP socket on 127.0.0.1 whose datagrams pymavlink's MAVLink 2 parser decodes."""

    def __init__(self):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.2)
        self.port = self.sock.getsockname()[1]
        self.mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        self.mav.robust_parsing = True
        self.msgs: list = []
        self.peer = None

    def read(self, until=None, timeout: float = 10.0) -> list:
        """Collect messages until ``until(msgs)`` is true (at most ``timeout`` s), or without
        ``until`` until nothing arrives for 0.2 s."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if until is not None and until(self.msgs):
                break
            try:
                data, self.peer = self.sock.recvfrom(65536)
            except TimeoutError:
                if until is None:
                    break
                continue
            self.msgs += [m for m in (self.mav.parse_buffer(data) or []) if m.get_type() != "BAD_DATA"]
        return self.msgs

    def of(self, kind: str) -> list:
        return [m for m in self.msgs if m.get_type() == kind]

    def send(self, msg) -> None:
        self.sock.sendto(msg.pack(self.mav), self.peer)

    def close(self):
        self.sock.close()


@pytest.fixture
def rx():
    r = Receiver()
    yield r
    r.close()


# A body at world (1, 2, -3) (3 m deep), level, its bow towards world +x (east): NED (2, 1, 3),
# yaw +90 degrees. Its columns: forward = +x, right = -y (south), down = -z.
R_WORLD_BODY = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])
T_WORLD_BODY = Pose(R_WORLD_BODY, np.array([1.0, 2.0, -3.0]))
T_BODY_CAM = Pose(CAM_ORIENTATIONS["forward"], np.array([0.20, 0.05, 0.10]))  # 20 cm ahead, 10 cm low


def _estimate(state="tracking", reset_count=1, t_ns=1_000_000_000, P=None, T_imu_cam=None,
              T_world_body=T_WORLD_BODY, v_world=(0.0, 0.0, 0.0)):
    T_world_cam = T_world_body @ T_BODY_CAM
    # the IMU at the body's origin, axes along the body's, unless told otherwise
    T_imu_cam = T_BODY_CAM if T_imu_cam is None else T_imu_cam
    T_world_imu = T_world_cam @ T_imu_cam.inverse()
    P = np.diag([0.01, 0.04, 0.09, 1e-4, 2e-4, 3e-4, 1e-4, 4e-4, 9e-4] + [1e-6] * 6) if P is None else P
    d = np.diag(P)
    return FusedEstimate(t_ns=t_ns, T_world_imu=T_world_imu, T_world_cam=T_world_cam,
                         v_world=np.asarray(v_world, float), gyro_bias=np.zeros(3), accel_bias=np.zeros(3),
                         P=P, sigma_position_m=np.sqrt(d[:3]), sigma_attitude_rad=np.sqrt(d[6:9]),
                         state=state, seconds_since_tag=0.0, reset_count=reset_count)


def test_a_known_pose_arrives_as_the_expected_ned_position_quaternion_and_covariance(rx):
    out = MavlinkOutput(f"udpout:127.0.0.1:{rx.port}", T_body_cam=T_BODY_CAM, blocking=True)
    est = {"now": None}
    out.start(OutputContext(Calibration(), TagMap(), lambda: est["now"]))
    script = [  # (state, reset_count, sent?)
        ("initializing", 0, False), ("tracking", 1, True), ("coasting", 1, True), ("lost", 1, False),
        ("tracking", 2, True),
    ]
    out.on_frame(None, None)  # no estimate at all yet: nothing
    for k, (state, reset, _) in enumerate(script):
        est["now"] = _estimate(state, reset, t_ns=(k + 1) * 100_000_000)
        out.on_imu(ImuSample(est["now"].t_ns, np.zeros(3), np.array([0.0, 0.0, 0.1])))
        out.on_frame(None, None)
    est["now"] = _estimate("tracking", 2, t_ns=9 * 100_000_000, P=np.eye(15) * 0.36)  # sigma 0.6 > 0.5
    out.on_frame(None, None)
    rx.read(until=lambda m: sum(x.get_type() == "ODOMETRY" for x in m) >= 3)
    out.close()
    health = out.health()
    rx.read(timeout=0.5)

    odo = rx.of("ODOMETRY")
    sent = [(k + 1) * 100_000 for k, (_, _, s) in enumerate(script) if s]
    assert [m.time_usec for m in odo] == sent  # silent while initializing, lost, or sigma too large
    assert [m.reset_counter for m in odo] == [1, 1, 2]
    m = odo[0]
    assert m.get_srcComponent() == mavlink2.MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY
    assert (m.frame_id, m.child_frame_id) == (mavlink2.MAV_FRAME_LOCAL_FRD, mavlink2.MAV_FRAME_BODY_FRD)
    assert np.allclose([m.x, m.y, m.z], [2.0, 1.0, 3.0], atol=1e-5)
    q = np.array(m.q)
    q_expected = np.array([np.cos(np.pi / 4), 0.0, 0.0, np.sin(np.pi / 4)])  # yaw +90 deg about down
    assert min(np.abs(q - q_expected).max(), np.abs(q + q_expected).max()) < 1e-5
    # world variances (x 0.01, y 0.04, z 0.09) -> NED (n = y, e = x, d = -z); attitude in body axes
    cov = np.array(m.pose_covariance)
    assert np.allclose(cov[[0, 6, 11]], [0.04, 0.01, 0.09], rtol=1e-5)
    assert np.allclose(cov[[15, 18, 20]], [1e-4, 4e-4, 9e-4], rtol=1e-4)
    assert np.allclose(np.array(m.velocity_covariance)[[0, 6, 11]], [1e-4, 2e-4, 3e-4], rtol=1e-4)
    assert m.estimator_type == mavlink2.MAV_ESTIMATOR_TYPE_VIO and 1 <= m.quality <= 100
    # the gyro's 0.1 rad/s about imu z (= body down) is the yaw rate
    assert np.allclose([m.rollspeed, m.pitchspeed, m.yawspeed], [0.0, 0.0, 0.1], atol=1e-6)
    assert rx.of("HEARTBEAT") and rx.of("HEARTBEAT")[0].get_srcComponent() == 197
    assert health["counts"]["sent"] == 3 and health["counts"]["withheld_lost"] == 1
    assert health["counts"]["withheld_initializing"] == 2 and health["counts"]["withheld_sigma"] == 1
    assert health["errors"] == 0 and health["rate_hz"] > 0 and health["url"].startswith("udpout:")


def test_vision_messages_carry_the_same_pose(rx):
    out = MavlinkOutput(f"udpout:127.0.0.1:{rx.port}", T_body_cam=T_BODY_CAM, message="vision", blocking=True)
    est = _estimate(v_world=(0.5, 0.0, 0.0))  # half a metre a second east, bow first
    out.start(OutputContext(Calibration(), TagMap(), lambda: est))
    out.on_frame(None, None)
    rx.read(until=lambda m: any(x.get_type() == "VISION_SPEED_ESTIMATE" for x in m))
    out.close()
    pos, = rx.of("VISION_POSITION_ESTIMATE")
    vel, = rx.of("VISION_SPEED_ESTIMATE")
    assert np.allclose([pos.x, pos.y, pos.z], [2.0, 1.0, 3.0], atol=1e-5)
    assert np.allclose([pos.roll, pos.pitch, pos.yaw], [0.0, 0.0, np.pi / 2], atol=1e-5)
    assert np.allclose([vel.x, vel.y, vel.z], [0.0, 0.5, 0.0], atol=1e-6)  # NED: east
    assert pos.reset_counter == vel.reset_counter == 1


def test_covariance_follows_the_lever_arm_like_a_finite_difference():
    """An IMU away from the body's origin and turned: each error direction of P maps like the
    difference of two poses (an oracle independent of the Jacobian)."""
    R_imu_cam = exp_so3(np.array([0.3, -0.2, 0.5])) @ CAM_ORIENTATIONS["forward"]
    T_imu_cam = Pose(R_imu_cam, np.array([0.1, -0.3, 0.2]))
    base = _estimate(T_imu_cam=T_imu_cam, P=np.zeros((15, 15)))
    o0 = to_odometry(base, T_BODY_CAM, None)
    eps = 1e-6
    for k in list(range(3)) + list(range(6, 9)):
        d = np.zeros(3)
        d[k % 3] = eps
        Ti = base.T_world_imu
        Ti2 = Pose(Ti.R, Ti.t + d) if k < 3 else Pose(Ti.R @ exp_so3(d), Ti.t.copy())
        moved = _estimate(T_imu_cam=T_imu_cam, T_world_body=(Ti2 @ T_imu_cam) @ T_BODY_CAM.inverse())
        o1 = to_odometry(moved, T_BODY_CAM, None)
        dp = (o1.p_ned - o0.p_ned) / eps
        R_ned_body0 = R_NED_WORLD @ T_WORLD_BODY.R
        R_ned_body1 = R_NED_WORLD @ (Ti2 @ T_imu_cam @ T_BODY_CAM.inverse()).R
        dth = _log(R_ned_body0.T @ R_ned_body1) / eps
        P = np.zeros((15, 15))
        P[k, k] = 1.0
        C = to_odometry(_estimate(T_imu_cam=T_imu_cam, P=P), T_BODY_CAM, None).pose_cov
        expected = np.outer(np.r_[dp, dth], np.r_[dp, dth])
        assert np.allclose(C, expected, atol=1e-4), k


def _log(R):
    from core.geometry import log_so3

    return log_so3(R)


def test_upper_triangle_is_row_major():
    C = np.arange(36.0).reshape(6, 6)
    tri = upper_triangle(C)
    assert len(tri) == 21 and tri[:7] == [0, 1, 2, 3, 4, 5, 7] and tri[-1] == 35


def test_timesync_is_answered_in_the_senders_clock(rx):
    out = MavlinkOutput(f"udpout:127.0.0.1:{rx.port}", T_body_cam=T_BODY_CAM)
    est = _estimate(t_ns=5_000_000_000)
    out.start(OutputContext(Calibration(), TagMap(), lambda: est))
    out.on_frame(None, None)
    rx.read(until=lambda m: any(x.get_type() == "ODOMETRY" for x in m))
    rx.send(rx.mav.timesync_encode(0, 123_456_789))
    rx.read(until=lambda m: any(x.get_type() == "TIMESYNC" for x in m))
    out.close()
    h = out.health()
    ts, = rx.of("TIMESYNC")
    assert ts.ts1 == 123_456_789
    assert 5_000_000_000 <= ts.tc1 < 5_000_000_000 + 60 * 10**9  # the estimates' clock, carried on
    assert h["counts"]["timesync"] == 1


def test_gps_origin_is_sent_when_configured(rx):
    m = "outputs.mavlink."
    cfg = load_config(env={}, overrides={m + "url": f"udpout:127.0.0.1:{rx.port}", m + "system_id": 7,
                                         m + "origin_lat_deg": 47.5, m + "origin_lon_deg": -3.25,
                                         m + "origin_alt_m": 2.0})
    out = mavlink_output(cfg)
    out.start(OutputContext(Calibration(), TagMap(), lambda: None))
    rx.read(until=lambda m: any(x.get_type() == "SET_GPS_GLOBAL_ORIGIN" for x in m))
    out.close()
    o, = rx.of("SET_GPS_GLOBAL_ORIGIN")
    assert (o.target_system, o.latitude, o.longitude, o.altitude) == (7, 475_000_000, -32_500_000, 2000)
    assert rx.of("HEARTBEAT")[0].get_srcSystem() == 7


def test_a_bad_link_is_a_clear_error_in_the_health_line(tmp_path):
    out = MavlinkOutput(str(tmp_path / "no-such-serial"), baud=57600)
    with pytest.raises(OSError):
        out.open()
    out.start(OutputContext(Calibration(), TagMap(), lambda: None))
    deadline = time.monotonic() + 10
    while out.health()["state"] != "error" and time.monotonic() < deadline:
        time.sleep(0.02)
    h = out.health()
    out.close()
    assert h["state"] == "error" and h["errors"] == 1 and "no-such-serial" in h["last_error"]


class _Gap:
    """The simulator with every sensor silent from ``t0`` to ``t1`` s (a cable's blip): the filter,
    which will not integrate across so long a silence, must reinitialise at the next fix."""

    def __init__(self, rig, t0: float, t1: float):
        self.rig, self.calibration, self.tagmap = rig, rig.calibration, rig.tagmap
        self.t0, self.t1 = int(t0 * 1e9), int(t1 * 1e9)

    def events(self):
        first = None
        for ev in self.rig.events():
            first = ev.t_ns if first is None else first
            if self.t0 <= ev.t_ns - first < self.t1:
                continue
            yield ev


class _States:
    name = "states"

    def __init__(self):
        self.frames: list = []

    def start(self, context):
        self.context = context

    def on_imu(self, sample):
        pass

    def on_frame(self, frame: Frame, result):
        est = self.context.estimate()
        self.frames.append((None if est is None else est.state, None if est is None else est.t_ns // 1000,
                            frame.T_world_cam_true))

    def health(self):
        return {}

    def close(self):
        pass


def test_a_simulated_run_streams_odometry_at_the_camera_rate_and_counts_a_reinitialisation(sim_rig, rx):
    cfg = load_config(env={}, overrides={"outputs.mavlink.url": f"udpout:127.0.0.1:{rx.port}",
                                         "outputs.mavlink.max_sigma_m": 0.5})
    out = mavlink_output(cfg, blocking=True)
    # the body is the camera itself: its pose is the truth, in NED
    out.T_body_cam = Pose(CAM_ORIENTATIONS["forward"], np.zeros(3))
    states = _States()
    rig = _Gap(sim_rig(duration_s=3.0, fps=10.0), 1.0, 2.2)
    result = run_with_outputs(rig, [states, out], options=pipeline_options(Config()))
    rx.read(timeout=1.0)
    odo = rx.of("ODOMETRY")
    h = out.health()
    fps = 10.0
    sendable = [f for f in states.frames if f[0] in ("tracking", "coasting", "vision_only")]
    assert result.summary["frames"] == len(states.frames) >= 15
    assert len(odo) == len(sendable) >= 10 and h["counts"]["sent"] == len(odo)
    assert [m.time_usec for m in odo] == [f[1] for f in sendable]  # none from other states
    dt = np.diff([m.time_usec for m in odo]) * 1e-6
    assert abs(np.median(dt) - 1.0 / fps) < 0.02 and dt.max() > 1.1  # a frame's message, sensor time
    # a reinitialisation after the IMU gap, and the counter says so
    assert sorted({m.reset_counter for m in odo}) == [1, 2]
    assert [m.reset_counter for m in odo] == sorted(m.reset_counter for m in odo)
    # the pose is the truth in NED, within the filter's error
    truth = {f[1]: f[2] for f in sendable}
    err = []
    for m in odo:
        T = truth[m.time_usec]
        T_ned = Pose(R_NED_WORLD @ T.R @ CAM_ORIENTATIONS["forward"].T, R_NED_WORLD @ T.t)
        err.append(np.linalg.norm(np.array([m.x, m.y, m.z]) - T_ned.t))
        q = np.array(m.q)
        qt = rotmat_to_quat(T_ned.R)
        assert min(np.abs(q - qt).max(), np.abs(q + qt).max()) < 0.1
    assert np.median(err) < 0.05


def test_replay_feeds_mavlink_at_real_time_and_refuses_a_bad_link(tmp_path, rx, capsys):
    import json

    from app.cli import main

    rec = tmp_path / "dive.mcap"
    assert main(["simulate", "--scenario", "tank", "--duration", "1.0", "--out", str(rec)]) == 0
    capsys.readouterr()
    t0 = time.monotonic()
    assert main(["replay", str(rec), "--mavlink", f"udpout:127.0.0.1:{rx.port}"]) == 0
    wall = time.monotonic() - t0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    rx.read(timeout=0.5)
    h = summary["outputs"]["mavlink"]
    assert h["state"] == "closed" and h["errors"] == 0 and h["counts"]["sent"] == len(rx.of("ODOMETRY")) >= 20
    assert wall >= 0.9 * summary["duration_s"]  # paced at real time, not as fast as it can
    assert main(["replay", str(rec), "--mavlink", str(tmp_path / "no-such-serial")]) == 2
    assert "no-such-serial" in capsys.readouterr().err
    assert main(["replay", str(rec), "--mavlink", "bogus:1"]) == 2
    assert "outputs.mavlink.url" in capsys.readouterr().err
