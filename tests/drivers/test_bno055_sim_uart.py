"""SimUartRig: simulated frames + IMU samples read through the emulator and the real driver."""

from __future__ import annotations

import time

import numpy as np
import pytest

from calibration_store.schema import Calibration, ImuCalibration, TagMap
from core.samples import Frame, ImuSample
from drivers.sim_uart import SimUartRig
from drivers.sources import Rig
from tests.drivers import bno055_fixtures as fx

pytestmark = pytest.mark.timeout(120)   # two child processes (emulator, reader) start on a busy host


class FakeImuModel:
    def __init__(self):
        self.sample = fx.rotating_motion(rate_rps=0.2)


class FakeSim:
    """A real-time simulated rig on a clock starting at 0: frames at 20 Hz and its own IMU samples."""

    def __init__(self, duration_s: float):
        self.duration_s = duration_s
        self.calibration = Calibration(imu=ImuCalibration(bno055_offsets=fx.profile(5)))
        self.tagmap = TagMap()
        self.imu_model = FakeImuModel()
        self.closed = False

    def events(self):
        t0 = time.monotonic_ns()
        k = 0
        while not self.closed:
            t = k * 50_000_000
            if t > self.duration_s * 1e9:
                return
            while time.monotonic_ns() - t0 < t:
                time.sleep(0.002)
            yield self.imu_model.sample(t)            # the sim's own IMU sample: replaced
            yield Frame(t_ns=t, image=np.zeros((4, 4), np.uint8), seq=k)
            k += 1

    def status(self) -> dict:
        return {"state": "running"}

    def close(self) -> None:
        self.closed = True


def test_frames_from_the_sim_and_imu_through_the_uart():
    sim = FakeSim(duration_s=2.5)
    rig = SimUartRig(sim_rig=sim, boot_s=0.1)
    try:
        assert isinstance(rig, Rig)
        frames, imu = [], []
        t0 = time.monotonic()
        for ev in rig.events():
            (frames if isinstance(ev, Frame) else imu).append(ev)
        elapsed = time.monotonic() - t0
        assert elapsed < 4.0                                  # ended with the simulation
        assert len(frames) == 51
        assert all(isinstance(s, ImuSample) for s in imu)
        assert 60 <= len(imu) <= 260                          # ~100 Hz after the chip booted (loose:
        # the emulator shares a possibly busy CPU)
        # on the sim clock, and what the sim's IMU model said then (to the chip's LSBs + latency)
        for s in imu[::20]:
            assert -0.1e9 < s.t_ns < 2.7e9
            truth = sim.imu_model.sample(s.t_ns)
            assert np.allclose(s.gravity, truth.gravity, atol=0.05)
        assert rig.emulator.stats["reads"] > 100
        st = rig.status()
        assert st["source"] == "sim-uart" and st["imu"]["state"] == "running"
        assert rig.imu.get_offsets() == fx.profile(5)      # calibration restored into the chip
    finally:
        t0 = time.monotonic()
        rig.close()
        assert time.monotonic() - t0 < 3.0


def test_with_the_real_simulated_rig():
    rig = SimUartRig("tank", seed=1, duration_s=2.0, boot_s=0.1)
    try:
        n_frames = n_imu = 0
        for ev in rig.events():
            if isinstance(ev, Frame):
                n_frames += 1
            else:
                n_imu += 1
                assert np.isfinite(ev.accel).all() and abs(np.linalg.norm(ev.quat_wxyz) - 1) < 1e-3
        assert n_frames > 0 and n_imu > 20          # wiring, not rate: the CPU may be busy
    finally:
        rig.close()
