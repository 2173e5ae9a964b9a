"""The BNO055 wizard: step logic on scripted samples, and the whole walk against the emulated chip."""

from __future__ import annotations

import time

import numpy as np
import pytest

from app.runtime import Broadcaster
from app.wizards.imu import ImuWizard, WizardError
from calibration_store.schema import Calibration
from tests.app.live_server import TOKEN
from tests.app.wizards.imu_motion import FACE_ORDER, FACE_R, ScriptedMotion, start_emulated_server


class _Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


class _FakeRuntime:
    def __init__(self, device=None):
        self.calibration = Calibration()
        self.store = None  # in memory only
        self.bus = Broadcaster()
        self.device = device
        self.rec = None
        self.saved: list[Calibration] = []

    def snapshot(self) -> dict:
        return {"imu": self.rec}

    def imu_record(self) -> dict | None:
        return self.rec

    def imu_device(self):
        return self.device

    def apply_calibration(self, cal, save=True):
        self.calibration = cal
        self.saved.append(cal)
        return None


def test_steps_faces_and_straighten_on_scripted_samples():
    clock = _Clock()
    motion = ScriptedMotion()
    rt = _FakeRuntime()
    wiz = ImuWizard(rt, face_hold_s=1.0, clock=clock)
    assert wiz.state()["current_step"] == "gyro"
    seen_steps = []
    with pytest.raises(WizardError):
        wiz.straighten()
    for i in range(int(motion.total_s * 100)):
        clock.t = i / 100
        rt.rec = motion(int(i * 1e7)).to_record()
        wiz.feed(rt.rec)
        cur = wiz.current_step()
        if not seen_steps or seen_steps[-1] != cur:
            seen_steps.append(cur)
    assert seen_steps == ["gyro", "mag", "accel", "system", "done"]
    st = wiz.state()
    assert st["complete"] and all(st["faces"].values())
    assert st["levels"] == {"sys": 3, "gyro": 3, "accel": 3, "mag": 3}
    assert len(st["history"]["t_s"]) > 20 and st["history"]["mag"][-1] == 3
    q_ref = wiz.straighten()
    assert np.allclose(np.abs(q_ref), np.abs(wiz.state()["quat_wxyz"]))
    assert np.allclose(np.abs(wiz.state()["display_quat_wxyz"]), [1, 0, 0, 0], atol=1e-6)
    with pytest.raises(WizardError, match="no BNO055"):
        wiz.save()


def test_face_needs_stillness_and_hold_time():
    clock = _Clock()
    wiz = ImuWizard(_FakeRuntime(), face_hold_s=2.0, clock=clock)
    g = FACE_R["+x"].T @ np.array([0.0, 0.0, 9.81])
    for i in range(150):  # 1.5 s on +x: not long enough
        clock.t = i / 100
        wiz.feed({"t_ns": i * 10_000_000, "accel": list(g), "gyro": [0, 0, 0], "calib": {}})
    assert not wiz.faces_done["+x"]
    for i in range(150, 300):  # on +x but turning: does not count
        clock.t = i / 100
        wiz.feed({"t_ns": i * 10_000_000, "accel": list(g), "gyro": [0.3, 0, 0], "calib": {}})
    assert not wiz.faces_done["+x"]
    for i in range(300, 520):
        clock.t = i / 100
        wiz.feed({"t_ns": i * 10_000_000, "accel": list(g), "gyro": [0, 0, 0], "calib": {}})
    assert wiz.faces_done["+x"] and sum(wiz.faces_done.values()) == 1
    # a starved feeder gets 2.2 s of sensor time in one burst of wall time: the hold still counts
    g = FACE_R["-z"].T @ np.array([0.0, 0.0, 9.81])
    for i in range(600, 820):
        wiz.feed({"t_ns": i * 10_000_000, "accel": list(g), "gyro": [0, 0, 0], "calib": {}})
    assert wiz.faces_done["-z"]
    assert wiz.face_of([0.0, 0.0, -9.8]) == "-z" and wiz.face_of([5.0, 5.0, 5.0]) is None


@pytest.fixture
def emulated(tmp_path):
    srv = start_emulated_server(tmp_path, TOKEN)
    yield srv.url, srv.runtime, srv.emulator, srv.motion, srv.store
    srv.close()


@pytest.mark.slow  # > 10 s on a loaded 2-core host; make test runs it
def test_wizard_walks_its_steps_against_the_emulated_bno055_and_saves(emulated):
    import requests

    url, rt, emu, motion, store = emulated
    auth = {"Authorization": f"Bearer {TOKEN}"}
    # reading is open (DESIGN.md: read endpoints need no token); acting is not
    assert requests.get(url + "/api/v1/wizards/imu", timeout=5).status_code == 200
    assert requests.post(url + "/api/v1/wizards/imu/start", timeout=5).status_code == 401
    t_end = time.monotonic() + 15
    while rt.snapshot().get("imu") is None and time.monotonic() < t_end:
        time.sleep(0.05)
    assert rt.snapshot().get("imu") is not None, "no sample from the emulated chip"
    r = requests.post(url + "/api/v1/wizards/imu/start", headers=auth, timeout=5)
    assert r.status_code == 200
    steps_seen: list[str] = []
    faces_seen: set[str] = set()
    t_end = time.monotonic() + motion.total_s + 15
    st = None
    while time.monotonic() < t_end:
        st = requests.get(url + "/api/v1/wizards/imu", headers=auth, timeout=5).json()
        if not steps_seen or steps_seen[-1] != st["current_step"]:
            steps_seen.append(st["current_step"])
        if st["face_up"]:
            faces_seen.add(st["face_up"])
        if st["complete"] and all(st["faces"].values()):
            break
        time.sleep(0.1)
    assert st is not None and st["complete"], f"wizard stuck at {st and st['current_step']}: {st}"
    # the script starts with the chip still, so a walk that began late may skip the first steps
    order = ["gyro", "mag", "accel", "system", "done"]
    assert steps_seen == order[order.index(steps_seen[0]):]
    assert all(st["faces"].values()), st["faces"]
    assert faces_seen >= set(FACE_ORDER[1:])
    assert st["device"] is True
    r = requests.post(url + "/api/v1/wizards/imu/straighten", headers=auth, timeout=5)
    assert r.status_code == 200 and len(r.json()["reference_quat_wxyz"]) == 4
    # another part (the camera wizard) saves the camera meanwhile: the IMU save must keep it
    from calibration_store.schema import CameraCalibration

    store.update(camera=CameraCalibration(rms_px=0.31))
    r = requests.post(url + "/api/v1/wizards/imu/save", headers=auth, timeout=10)
    assert r.status_code == 200, r.text
    saved = r.json()
    assert len(saved["offsets"]) == 22 and saved["levels"]["sys"] == 3
    on_disk = store.load()
    assert on_disk.ok and list(on_disk.calibration.imu.bno055_offsets) == saved["offsets"]
    assert on_disk.calibration.imu.levels == {"sys": 3, "gyro": 3, "accel": 3, "mag": 3}
    assert on_disk.calibration.camera.rms_px == 0.31 and rt.calibration.camera.rms_px == 0.31
    r = requests.post(url + "/api/v1/wizards/imu/load", headers=auth, timeout=10)
    assert r.status_code == 200, r.text
    assert requests.post(url + "/api/v1/wizards/imu/save", timeout=5).status_code == 401
