"""SimRig: arrival order, timestamps, ground truth, seeds, real-time pacing, close() from another thread."""

from __future__ import annotations

import threading
import time
from dataclasses import replace

import numpy as np
import pytest

from calibration_store.schema import Calibration, Extrinsics
from core.geometry import Pose, rpy_to_rotmat
from core.samples import Frame, ImuSample
from drivers.sim.rig import T0_NS, SimRig
from drivers.sources import Rig


def _split(events):
    return ([e for e in events if isinstance(e, Frame)], [e for e in events if isinstance(e, ImuSample)])


def test_is_a_rig_and_events_arrive_in_order():
    rig = SimRig("bench", duration_s=1.0, frame_latency_s=0.035)
    assert isinstance(rig, Rig)
    assert rig.calibration.camera.image_size == (640, 480)
    events = list(rig.events())
    frames, samples = _split(events)
    assert len(frames) == 30 and len(samples) == 100
    assert samples[0].t_ns == T0_NS and all(isinstance(e.t_ns, int) for e in events)
    assert np.all(np.diff([s.t_ns for s in samples]) == 10_000_000)
    assert [f.seq for f in frames] == list(range(30))
    # a frame arrives after every IMU sample up to its exposure + latency, and before later ones
    for i, e in enumerate(events):
        if isinstance(e, Frame):
            before = [s.t_ns for s in events[:i] if isinstance(s, ImuSample)]
            after = [s.t_ns for s in events[i + 1:] if isinstance(s, ImuSample)]
            arrival = e.t_ns + 35_000_000
            assert before and max(before) <= arrival
            assert not after or min(after) > arrival
    st = rig.status()
    assert st["state"] == "finished" and st["frames"] == 30 and st["samples"] == 100
    for key in ("fps", "imu_hz", "render_ms", "source", "scenario"):
        assert key in st


def test_frames_carry_ground_truth_and_images():
    rig = SimRig("tank", duration_s=0.3)
    frames, _ = _split(list(rig.events()))
    for f in frames:
        assert f.image.shape == (480, 640) and f.image.dtype == np.uint8
        T = rig.ground_truth(f.t_ns)
        np.testing.assert_allclose(f.T_world_cam_true.t, T.t)
        np.testing.assert_allclose(f.T_world_cam_true.R, T.R)
    assert frames[0].image.std() > 10


def test_seeds_repeat():
    def run(seed):
        ev = list(SimRig("tank_murky", seed=seed, duration_s=0.2).events())
        frames, samples = _split(ev)
        return [f.image for f in frames], [s.to_record() for s in samples]

    (fa, sa), (fb, sb), (fc, sc) = run(3), run(3), run(4)
    assert sa == sb and all(np.array_equal(a, b) for a, b in zip(fa, fb, strict=True))
    assert sa != sc and not np.array_equal(fa[0], fc[0])


def test_imu_follows_the_calibrated_mount():
    T_imu_cam = Pose(rpy_to_rotmat(0.3, -0.2, 0.1), np.array([0.03, -0.05, 0.01]))
    cal = replace(Calibration(), extrinsics=Extrinsics(T_imu_cam=T_imu_cam))
    rig = SimRig("bench", duration_s=0.1, calibration=cal)
    assert rig.calibration.extrinsics.T_imu_cam is T_imu_cam
    s = [e for e in rig.events() if isinstance(e, ImuSample)][5]
    T_cam_imu = T_imu_cam.inverse()
    h = 1_000_000  # ns

    def p_world_imu(t_ns):
        return (rig.ground_truth(t_ns) @ T_cam_imu).t

    a_fd = (p_world_imu(s.t_ns + h) - 2 * p_world_imu(s.t_ns) + p_world_imu(s.t_ns - h)) / 1e-6
    R_world_imu = (rig.ground_truth(s.t_ns) @ T_cam_imu).R
    # within noise, biases (0.04 m/s^2 sigma) and the 0.01 m/s^2 resolution
    np.testing.assert_allclose(s.accel, R_world_imu.T @ (a_fd + [0, 0, 9.81]), atol=0.2)


def test_camera_time_offset_shifts_frame_stamps():
    cal = replace(Calibration(), extrinsics=Extrinsics(time_offset_s=0.012))
    rig = SimRig("bench", duration_s=0.2, calibration=cal)
    frames, _ = _split(list(rig.events()))
    for f in frames:  # t_imu = t_cam + offset: the stamp is 12 ms before the true exposure
        T = rig.ground_truth(f.t_ns + 12_000_000)
        np.testing.assert_allclose(f.T_world_cam_true.t, T.t)
    assert frames[1].t_ns == T0_NS + 33_333_333 - 12_000_000


def test_realtime_pacing():
    rig = SimRig("bench", duration_s=1.0, realtime=True)
    t = time.monotonic()
    frames, samples = _split(list(rig.events()))
    elapsed = time.monotonic() - t
    # paced, never ahead of the clock; on a busy machine late frames are dropped, and counted
    assert len(samples) == 100 and elapsed >= 0.9
    assert len(frames) + rig.status()["dropped_frames"] == 30 and len(frames) >= 1
    assert all(b.t_ns - a.t_ns >= 33_000_000 for a, b in zip(frames, frames[1:], strict=False))


def test_close_from_another_thread_ends_events():
    rig = SimRig("bench", realtime=True)  # no duration: runs until close()
    got = []
    done = threading.Event()

    def consume():
        for e in rig.events():
            got.append(e)
        done.set()

    th = threading.Thread(target=consume, daemon=True)
    th.start()
    time.sleep(0.4)
    t = time.monotonic()
    rig.close()
    assert done.wait(2.0)
    assert time.monotonic() - t < 0.5
    assert got and rig.status()["state"] == "closed"
    assert list(rig.events()) == []


def test_water_switch_and_bad_arguments():
    assert SimRig("tank_murky").water is not None
    assert SimRig("tank_murky", water=False).water is None
    assert SimRig("tank", water=True).water is not None
    for kw in ({"fps": 0}, {"imu_hz": -1}, {"duration_s": -1.0}, {"frame_latency_s": float("nan")}):
        with pytest.raises(ValueError):
            SimRig("bench", **kw)
    with pytest.raises(ValueError):
        SimRig("nowhere")
