"""``DELETE /api/v1/recordings/<name>`` and the replay report: token, names, links, the live file, one job."""

from __future__ import annotations

import os
import time

import pytest

from tests.drivers import replay_fixtures as fx

TOKEN = "files-test-token-0123456789"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


@pytest.fixture
def setup(tmp_path, make_app):
    from app.compose import build_runtime
    from app.config import Config
    from drivers.recording.replay import ReplayRig

    src = tmp_path / "src.mcap"
    fx.write(src, fx.events(2.0))
    data = tmp_path / "data"
    data.mkdir()
    fx.write(data / "dive1.mcap", fx.events(1.0))
    outside = tmp_path / "secret.mcap"
    outside.write_bytes(b"outside the recordings folder")
    os.symlink(outside, data / "link.mcap")
    rt = build_runtime(Config(), ReplayRig(src, speed=1.0, loop=True))
    rt.start()
    app = make_app(rt, config_dir=tmp_path / "c", data_dir=data, token=TOKEN)
    yield app.test_client(), data, outside, rt
    jobs = app.extensions.get("seapose.recording_reports")
    if jobs is not None:
        jobs.close()
    rt.stop()


def test_delete_needs_the_token_and_a_plain_name(setup):
    client, data, outside, _ = setup
    assert client.delete("/api/v1/recordings/dive1.mcap").status_code == 401
    assert (data / "dive1.mcap").exists()
    for bad in ("..%2Fsecret.mcap", "dive1", ".hidden.mcap", "a%00b.mcap"):
        r = client.delete(f"/api/v1/recordings/{bad}", headers=AUTH)
        assert r.status_code in (400, 404), bad
        assert "error" in r.get_json()
    assert client.delete("/api/v1/recordings/nope.mcap", headers=AUTH).status_code == 404


def test_a_symlink_is_neither_deleted_nor_downloaded_nor_followed(setup):
    client, data, outside, _ = setup
    assert client.delete("/api/v1/recordings/link.mcap", headers=AUTH).status_code == 404
    assert client.get("/api/v1/recordings/link.mcap").status_code == 404
    assert client.post("/api/v1/recordings/link.mcap/report", headers=AUTH).status_code == 404
    assert (data / "link.mcap").is_symlink() and outside.read_bytes() == b"outside the recordings folder"


def test_delete_removes_the_file_and_refuses_the_live_one(setup):
    client, data, _, rt = setup
    r = client.delete("/api/v1/recordings/dive1.mcap", headers=AUTH)
    assert r.status_code == 200 and r.get_json() == {"deleted": "dive1.mcap"}
    assert not (data / "dive1.mcap").exists()
    assert client.post("/api/v1/recordings", json={"name": "live"}, headers=AUTH).status_code == 201
    try:
        r = client.delete("/api/v1/recordings/live.mcap", headers=AUTH)
        assert r.status_code == 409 and "stop it first" in r.get_json()["error"]
        assert client.post("/api/v1/recordings/live.mcap/report", headers=AUTH).status_code == 409
    finally:
        client.delete("/api/v1/recordings/current", headers=AUTH)
    assert (data / "live.mcap").exists()


@pytest.mark.slow  # > 10 s on a loaded 2-core host; make test runs it
def test_the_report_runs_seapose_replay_once_at_a_time(setup):
    client, data, _, _ = setup
    assert client.get("/api/v1/recordings/dive1.mcap/report").get_json()["state"] == "none"
    assert client.post("/api/v1/recordings/dive1.mcap/report").status_code == 401
    r = client.post("/api/v1/recordings/dive1.mcap/report", headers=AUTH)
    assert r.status_code == 202 and r.get_json()["state"] == "running"
    busy = client.post("/api/v1/recordings/dive1.mcap/report", headers=AUTH)
    assert busy.status_code == 409 and "being made" in busy.get_json()["error"]
    assert client.delete("/api/v1/recordings/dive1.mcap", headers=AUTH).status_code == 409
    t_end = time.monotonic() + 240
    st = None
    while time.monotonic() < t_end:
        st = client.get("/api/v1/recordings/dive1.mcap/report").get_json()
        if st["state"] != "running":
            break
        time.sleep(0.3)
    assert st["state"] == "done", st
    sm = st["summary"]
    assert sm["frames"] > 0 and sm["imu_samples"] > 0 and sm["file"].endswith("dive1.mcap")
    for plot in st["plots"]:
        png = client.get(f"/api/v1/recordings/dive1.mcap/report/{plot}")
        assert png.status_code == 200 and png.data[:4] == b"\x89PNG"
    assert client.get("/api/v1/recordings/dive1.mcap/report/..%2F..%2Fsecret.mcap").status_code == 404
    # the report is hidden from the listing and goes with its recording
    names = [r["name"] for r in client.get("/api/v1/recordings").get_json()["recordings"]]
    assert "dive1.mcap" in names and not any(n.startswith(".") for n in names)
    assert client.delete("/api/v1/recordings/dive1.mcap", headers=AUTH).status_code == 200
    assert not (data / ".reports" / "dive1.mcap").exists()
