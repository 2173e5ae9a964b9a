"""The wizard's state machine and sample gates, fed frame by frame (no worker thread, no server)."""

from __future__ import annotations

import time
from dataclasses import replace

import cv2
import numpy as np
import pytest

from app.wizards.camera import CameraWizard, WizardError, WizardOptions
from calibration_store.schema import Calibration
from core.board import BoardSpec
from core.samples import Frame
from drivers.sim_board import SimBoardCamera


class StillRuntime:
    """Just enough runtime: a calibration and somewhere to apply one."""

    def __init__(self):
        self.calibration = Calibration()
        self.store = None  # in memory only
        self.applied = []
        self._latest = None

    def latest_frame(self):
        return self._latest

    def wait_frame(self, after_seq, timeout=1.0):
        time.sleep(timeout)
        return None

    def apply_calibration(self, cal, *, save=True):
        self.applied.append(cal)
        self.calibration = cal
        return None


@pytest.fixture
def sim():
    return SimBoardCamera(BoardSpec(), realtime=False, seed=7)


def _frame(img, i):
    return Frame(t_ns=i * 33_000_000, image=img, seq=i)


def test_gates_reject_moving_blurred_and_similar_views_with_reasons(sim):
    wiz = CameraWizard(StillRuntime())
    wiz.start(worker=False)
    pose = sim.script[0].T_cam_obj
    img = sim.render(pose)
    v = wiz.ingest(_frame(np.full_like(img, 120), 0))
    assert v["code"] == "no_board" and "10x7" in v["reason"]
    v = wiz.ingest(_frame(img, 1))
    assert v["code"] == "moving"  # no previous detection to compare with: wait for a still board
    v = wiz.ingest(_frame(sim.render(pose), 2))
    assert v["accepted"] and v["sample_id"] == 0
    v = wiz.ingest(_frame(sim.render(pose), 3))
    assert v["code"] == "similar" and "sample 0" in v["reason"]
    shifted = cv2.warpAffine(img, np.float32([[1, 0, 6], [0, 1, 0]]), (img.shape[1], img.shape[0]),
                             borderValue=110)
    v = wiz.ingest(_frame(shifted, 4))
    assert v["code"] == "moving" and v["motion_px"] == pytest.approx(6.0, abs=0.3)
    other = sim.render(sim.script[9].T_cam_obj)  # a tilted view, but out of focus
    blurred = cv2.GaussianBlur(other, (0, 0), 2.5)
    wiz.ingest(_frame(blurred, 5))
    v = wiz.ingest(_frame(blurred, 6))
    assert v["code"] == "blurred" and "edge width" in v["reason"]
    st = wiz.status()
    assert st["n_samples"] == 1
    assert st["rejected"] == {"no_board": 1, "moving": 3, "similar": 1, "blurred": 1}
    assert st["last"]["code"] == "blurred"
    assert wiz.annotated_jpeg()[:2] == b"\xff\xd8"


def test_state_machine_refuses_out_of_order_calls(sim):
    rt = StillRuntime()
    wiz = CameraWizard(rt, WizardOptions(max_samples=3))
    with pytest.raises(WizardError):
        wiz.calibrate()
    with pytest.raises(WizardError):
        wiz.accept()
    with pytest.raises(WizardError):
        wiz.resume()
    wiz.start(worker=False)
    i = 0
    for step in sim.script[:6]:
        for _ in range(2):
            wiz.ingest(_frame(sim.render(step.T_cam_obj), i))
            i += 1
    st = wiz.status()
    assert st["n_samples"] == 3 and st["last"]["code"] == "full"
    with pytest.raises(WizardError, match="at least 4"):
        wiz.calibrate(force=True)
    wiz.cancel()
    assert wiz.state == "cancelled" and rt.applied == []
    assert wiz.ingest(_frame(sim.render(sim.script[0].T_cam_obj), 99))["code"] == "not_collecting"


def test_forced_calibration_drop_resume_and_accept_keep_flip(sim):
    rt = StillRuntime()
    wiz = CameraWizard(rt)
    wiz.start(worker=False)
    i = 0
    for step in sim.script[:10]:
        for _ in range(2):
            wiz.ingest(_frame(sim.render(step.T_cam_obj), i))
            i += 1
    assert wiz.status()["n_samples"] == 10
    with pytest.raises(WizardError, match="not good enough"):
        wiz.calibrate()
    st = wiz.calibrate(force=True)
    assert st["state"] == "result" and st["result"]["n_views"] == 10
    st = wiz.drop([0, 1])
    assert st["result"]["n_views"] == 8
    assert {v["sample_id"] for v in st["result"]["views"]} == set(range(2, 10))
    wiz.resume()
    assert wiz.state == "collecting"
    close_up = sim.script[15].T_cam_obj
    wiz.ingest(_frame(sim.render(close_up), i))
    assert wiz.ingest(_frame(sim.render(close_up), i + 1))["accepted"]
    st = wiz.calibrate(force=True)
    assert st["result"]["n_views"] == 9
    # the flip in force is kept (a calibration is of the frames as flipped), not reset to a default
    rt.calibration = replace(rt.calibration, camera=replace(rt.calibration.camera, flip="both"))
    st = wiz.accept()
    assert st["state"] == "accepted" and st["saved"]["persisted"] is False
    cam = rt.applied[-1].camera
    assert cam.flip == "both" and cam.rms_px == pytest.approx(st["result"]["rms_px"])
    assert rt.applied[-1].saved_at is not None


def test_charuco_session_counts_partial_views():
    board = BoardSpec("charuco", 7, 5, 0.035, dictionary="DICT_4X4_50")
    sim = SimBoardCamera(board, realtime=False, seed=8)
    wiz = CameraWizard(StillRuntime())
    wiz.start(board, worker=False)
    img = sim.render(sim.script[0].T_cam_obj)
    h, w = img.shape
    half = img.copy()
    half[:, w // 2 + 40:] = 110  # the right part of the board hidden
    wiz.ingest(_frame(half, 0))
    v = wiz.ingest(_frame(half, 1))
    assert v["accepted"], v
    assert wiz.status()["samples"][0]["n_corners"] < board.n_corners


def test_a_view_leaning_the_other_way_is_kept_though_ros_calls_it_the_same(sim):
    wiz = CameraWizard(StillRuntime())
    wiz.start(worker=False)
    up, down = sim.script[9], sim.script[10]  # tilted about the board's x axis, one way then the other
    assert {up.label, down.label} == {"tilt up", "tilt down"}
    for i, step in enumerate((up, up, down, down)):
        v = wiz.ingest(_frame(sim.render(step.T_cam_obj), i))
    assert v["accepted"] and "new tilt direction" in v["reason"], v
    leans = [s["tilt"][0] for s in wiz.status()["samples"]]
    assert leans[0] * leans[1] < 0
