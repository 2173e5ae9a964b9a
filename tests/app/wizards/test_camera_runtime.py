"""The wizard inside the real server runtime, fed in real time by the board simulator as a camera-only rig."""

from __future__ import annotations

import time

import numpy as np
import pytest

from app.compose import build_runtime
from app.config import Config
from calibration_store.schema import Extrinsics
from calibration_store.store import CalibrationStore
from drivers.sim_board import SimBoardCamera, SimBoardRig, operator_script

BASE = "/api/v1/wizards/camera"


@pytest.mark.slow  # > 10 s on a loaded 2-core host; make test runs it
def test_real_runtime_session_reaches_good_enough_and_saves(tmp_path, make_app):
    probe = SimBoardCamera(realtime=False)
    script = operator_script(probe.board, probe.camera, seed=3, hold=5, move=3)
    camera = SimBoardCamera(script=script, realtime=True, fps=30.0, seed=3)
    store = CalibrationStore(tmp_path / "calibration.json")
    rt = build_runtime(Config(), SimBoardRig(camera), store=store)
    rt.start()
    app = make_app(rt, config_dir=tmp_path, token=None, TESTING=False)
    client = app.test_client()
    try:
        assert client.post(f"{BASE}/start", json={}).status_code == 200
        deadline = time.monotonic() + 60
        st = client.get(BASE).get_json()
        while not st["good_enough"] and time.monotonic() < deadline and camera.status()["state"] == "running":
            time.sleep(0.25)
            st = client.get(BASE).get_json()
        assert st["good_enough"], (st["guidance"], st["rejected"])
        r = client.post(f"{BASE}/calibrate", json={})
        assert r.status_code == 200, r.get_json()
        K = np.array(r.get_json()["result"]["K"])
        assert np.allclose(np.diag(K)[:2], np.diag(camera.camera.K)[:2], rtol=0.01)
        # another tool saves the extrinsics meanwhile (seapose calibrate extrinsics --save): kept
        store.update(extrinsics=Extrinsics(time_offset_s=0.012))
        assert client.post(f"{BASE}/accept").get_json()["state"] == "accepted"
        on_disk = store.load().calibration
        assert rt.calibration.camera.fx == on_disk.camera.fx == K[0, 0]
        assert on_disk.extrinsics.time_offset_s == rt.calibration.extrinsics.time_offset_s == 0.012
    finally:
        app.extensions["seapose.camera_wizard"].close()
        rt.stop()
