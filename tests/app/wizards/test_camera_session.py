"""A simulated operator session through the camera wizard's REST API, and its refusals."""

from __future__ import annotations

import time

import cv2
import numpy as np
import pytest

from calibration_store.store import CalibrationStore
from core.board import BoardSpec
from tests.app.wizards.board_runtime import START_CAMERA, TRUE_CAMERA, BoardRuntime, quick_camera

TOKEN = "camera-wizard-test-token-0123456789"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
BASE = "/api/v1/wizards/camera"


@pytest.fixture
def session(tmp_path, make_app):
    store = CalibrationStore(tmp_path / "calibration.json")
    rt = BoardRuntime(quick_camera(seed=1), store=store)
    app = make_app(rt, config_dir=tmp_path, token=TOKEN)
    client = app.test_client()
    yield rt, client, store
    wiz = app.extensions.get("seapose.camera_wizard")
    if wiz is not None:
        wiz.close()
    rt.stop()


def _distortion_difference_px(dist: np.ndarray) -> tuple[float, float]:
    """Mean and max (px) over the image of |distort_true(ray) - distort(ray)|, with the true K."""
    u, v = np.meshgrid(np.linspace(0, 639, 33), np.linspace(0, 479, 25))
    px = np.stack([u.ravel(), v.ravel()], axis=1).reshape(-1, 1, 2)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 60, 1e-12)
    xy = cv2.undistortPoints(px, TRUE_CAMERA.K, TRUE_CAMERA.dist, criteria=crit).reshape(-1, 2)
    rays = np.concatenate([xy, np.ones((len(xy), 1))], axis=1)
    a, _ = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), TRUE_CAMERA.K, TRUE_CAMERA.dist)
    b, _ = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), TRUE_CAMERA.K, dist)
    e = np.linalg.norm(a.reshape(-1, 2) - b.reshape(-1, 2), axis=1)
    return float(e.mean()), float(e.max())


def _wait(client, pred, timeout=90.0):
    deadline = time.monotonic() + timeout
    st = client.get(BASE).get_json()
    while not pred(st) and time.monotonic() < deadline:
        time.sleep(0.1)
        st = client.get(BASE).get_json()
    return st


@pytest.mark.slow  # > 10 s on a loaded 2-core host; make test runs it
def test_operator_session_recovers_the_simulated_intrinsics(session):
    rt, client, store = session
    r = client.post(f"{BASE}/start", json={"board": {"kind": "checkerboard", "cols": 10, "rows": 7,
                                                     "square_m": 0.025}}, headers=AUTH)
    assert r.status_code == 200, r.get_json()
    assert r.get_json()["state"] == "collecting"
    st = _wait(client, lambda s: s["good_enough"] or rt.finished)
    st = _wait(client, lambda s: rt.finished, timeout=60)  # let the operator finish the script
    assert st["good_enough"], st["guidance"]
    assert st["n_samples"] >= 12
    assert all(p["progress"] == 1.0 for p in st["progress"]), st["progress"]
    assert all(st["coverage"]["corners"].values())
    assert st["rejected"].get("moving", 0) > 0  # boards in motion between poses were refused
    assert st["rejected"].get("similar", 0) > 0  # held poses give one sample, not many

    r = client.post(f"{BASE}/calibrate", json={}, headers=AUTH)
    assert r.status_code == 200, r.get_json()
    res = r.get_json()["result"]
    K, K_true = np.array(res["K"]), TRUE_CAMERA.K
    for (i, j) in ((0, 0), (1, 1), (0, 2), (1, 2)):
        assert abs(K[i, j] - K_true[i, j]) / K_true[i, j] < 0.01, (res["K"], K_true)
    assert abs(res["dist"][0] - TRUE_CAMERA.dist[0]) < 0.02, res["dist"]
    assert np.allclose(res["dist"][2:4], TRUE_CAMERA.dist[2:4], atol=0.002), res["dist"]
    # k2 and k3 trade off against each other: compare what the distortion does to the image instead
    mean_px, max_px = _distortion_difference_px(np.array(res["dist"]))
    assert mean_px < 0.1 and max_px < 1.0, (mean_px, max_px)
    assert res["rms_px"] < 0.3
    assert res["held_out"]["test_rms_px"] < 0.5
    assert len(res["views"]) == st["n_samples"] and "sample_id" in res["views"][0]
    assert set(res["std"]) >= {"fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3"}

    # drop the worst sample: recalibrated without it
    worst = max(res["views"], key=lambda v: v["rms_px"])["sample_id"]
    r = client.post(f"{BASE}/drop", json={"sample_ids": [worst]}, headers=AUTH)
    assert r.status_code == 200
    res2 = r.get_json()["result"]
    assert res2["n_views"] == res["n_views"] - 1
    assert worst not in [v["sample_id"] for v in res2["views"]]

    assert client.get(f"{BASE}/undistorted.jpg").status_code == 200
    assert client.get(f"{BASE}/samples/{res2['views'][0]['sample_id']}.jpg").mimetype == "image/jpeg"

    assert not store.path.exists()
    r = client.post(f"{BASE}/accept", headers=AUTH)
    assert r.status_code == 200, r.get_json()
    assert r.get_json()["state"] == "accepted"
    saved = store.load()
    assert saved.ok
    cam = saved.calibration.camera
    assert np.allclose(cam.K, res2["K"]) and cam.flip == START_CAMERA.flip
    assert rt.calibration.camera.rms_px == pytest.approx(res2["rms_px"])


def test_state_changes_need_the_token_and_cancel_leaves_calibration_alone(session):
    rt, client, store = session
    assert client.post(f"{BASE}/start", json={}).status_code == 401
    assert client.post(f"{BASE}/accept").status_code == 401
    assert client.get(BASE).status_code == 200  # reads are open
    r = client.post(f"{BASE}/start", json={"board": {"cols": 1}}, headers=AUTH)
    assert r.status_code == 400 and "board" in r.get_json()["error"]
    r = client.post(f"{BASE}/start", json={"board": {"kind": "circles"}}, headers=AUTH)
    assert r.status_code == 400
    assert client.post(f"{BASE}/accept", headers=AUTH).status_code == 409  # nothing to accept
    assert client.post(f"{BASE}/start", json={}, headers=AUTH).status_code == 200
    st = _wait(client, lambda s: s["n_samples"] >= 5, timeout=30)
    r = client.post(f"{BASE}/calibrate", json={}, headers=AUTH)
    assert r.status_code == 409 and "good enough" in r.get_json()["error"]
    r = client.post(f"{BASE}/drop", json={"sample_ids": [9999]}, headers=AUTH)
    assert r.status_code == 404
    r = client.post(f"{BASE}/drop", json={"sample_ids": "all"}, headers=AUTH)
    assert r.status_code == 400
    assert st["guidance"] and isinstance(st["guidance"][0], str)
    r = client.post(f"{BASE}/cancel", headers=AUTH)
    assert r.get_json()["state"] == "cancelled"
    assert rt.applied == [] and not store.path.exists()
    assert rt.calibration.camera is START_CAMERA


def test_mjpeg_stream_sends_annotated_frames(session):
    rt, client, _ = session
    client.post(f"{BASE}/start", json={}, headers=AUTH)
    _wait(client, lambda s: s["frames_seen"] >= 2, timeout=30)
    r = client.get(f"{BASE}/stream.mjpg?max_s=1.5&fps=5")
    assert r.status_code == 200 and r.mimetype.startswith("multipart/x-mixed-replace")
    body = r.get_data()
    assert body.count(b"Content-Type: image/jpeg") >= 2
    assert client.get(f"{BASE}/frame.jpg").mimetype == "image/jpeg"
    assert client.get(f"{BASE}/undistorted.jpg").status_code == 409  # no result yet


@pytest.mark.slow  # > 10 s on a loaded 2-core host; make test runs it
def test_charuco_session_with_partial_close_ups(tmp_path, make_app):
    board = BoardSpec("charuco", 7, 5, 0.035, dictionary="DICT_4X4_50")
    rt = BoardRuntime(quick_camera(board, seed=2))
    app = make_app(rt, config_dir=tmp_path, token=None)
    client = app.test_client()
    try:
        assert client.post(f"{BASE}/start", json={"board": board.to_dict()}).status_code == 200
        st = _wait(client, lambda s: rt.finished)
        assert st["good_enough"], st["guidance"]
        assert st["board"]["kind"] == "charuco"
        assert any(s["n_corners"] < board.n_corners for s in st["samples"])  # partial views were kept
        res = client.post(f"{BASE}/calibrate", json={}).get_json()["result"]
        K = np.array(res["K"])
        idx = ([0, 1, 0, 1], [0, 1, 2, 2])  # fx, fy, cx, cy
        assert np.allclose(K[idx], TRUE_CAMERA.K[idx], rtol=0.01)
    finally:
        app.extensions["seapose.camera_wizard"].close()
        rt.stop()
