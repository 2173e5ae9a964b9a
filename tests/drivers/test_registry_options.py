"""open_rig hands the configured IMU rate and camera exposure to the backends that use them."""

from __future__ import annotations

import pytest

import drivers.bno055.live as live_mod
import drivers.camera as camera_mod
from calibration_store.schema import TagMap
from drivers.registry import open_rig


def test_sim_rig_samples_at_the_configured_imu_rate():
    rig = open_rig("sim:tank", realtime=False, duration_s=0.5, imu_hz=50.0)
    try:
        n = sum(1 for e in rig.events() if hasattr(e, "accel"))
    finally:
        rig.close()
    assert rig.imu_hz == 50.0 and n == pytest.approx(25, abs=1)


def test_live_rig_gets_the_exposure_in_seconds_and_the_imu_read_rate(monkeypatch):
    seen: dict = {}

    class Stop(Exception):
        pass

    def fake_camera(device, **kw):
        seen["camera"] = kw
        return object()

    def fake_imu(port, **kw):
        seen["imu"] = kw
        raise Stop

    monkeypatch.setattr(camera_mod, "open_camera", fake_camera)
    monkeypatch.setattr(live_mod, "LiveImuSource", fake_imu)
    with pytest.raises(Stop):
        open_rig("live", tagmap=TagMap(), exposure_s=0.004, imu_hz=50.0)
    assert seen["camera"]["exposure"] == 0.004 and seen["imu"]["rate_hz"] == 50.0
