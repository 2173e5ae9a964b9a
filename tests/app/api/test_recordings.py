"""``/api/v1/recordings``: auth, validation, start/stop/list/download through Flask's test client."""

from __future__ import annotations

import time

import pytest

from tests.drivers import replay_fixtures as fx

TOKEN = "api-test-token-0123456789"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


@pytest.fixture(scope="module")
def setup(tmp_path_factory, make_app):
    from app.compose import build_runtime
    from app.config import Config
    from drivers.recording.replay import ReplayRig

    root = tmp_path_factory.mktemp("api")
    src = root / "src.mcap"
    fx.write(src, fx.events(2.0))
    data = root / "data"
    data.mkdir()
    (data / "junk.mcap").write_bytes(b"not a recording at all")
    rt = build_runtime(Config(), ReplayRig(src, speed=1.0, loop=True))
    rt.start()
    app = make_app(rt, config_dir=root / "c", data_dir=data, token=TOKEN)
    yield app.test_client(), data
    rt.stop()


def test_state_changes_need_the_token(setup):
    client, _ = setup
    assert client.post("/api/v1/recordings", json={"name": "a"}).status_code == 401
    assert client.delete("/api/v1/recordings/current").status_code == 401
    assert client.post("/api/v1/recordings", json={"name": "a"},
                       headers={"Authorization": "Bearer nope"}).status_code == 401


@pytest.mark.parametrize("body,code", [({"name": "../etc/passwd"}, 400), ({"name": ""}, 400),
                                       ({"name": 5}, 400), ({"name": "ok", "extra": 1}, 400),
                                       ([1, 2], 400)])
def test_bad_bodies_are_400_with_a_reason(setup, body, code):
    client, _ = setup
    r = client.post("/api/v1/recordings", json=body, headers=AUTH)
    assert r.status_code == code and "error" in r.get_json()


def test_non_json_body_is_415(setup):
    client, _ = setup
    r = client.post("/api/v1/recordings", data="name=x", headers=AUTH, content_type="text/plain")
    assert r.status_code == 415


def test_start_stop_list_download(setup):
    client, data = setup
    r = client.post("/api/v1/recordings", headers=AUTH)  # no body: a time-stamped name
    assert r.status_code == 201
    name = r.get_json()["name"]
    assert name.startswith("seapose-") and name.endswith(".mcap")
    assert client.post("/api/v1/recordings", json={"name": "b"}, headers=AUTH).status_code == 409
    assert client.get("/api/v1/recordings/current").get_json()["recording"]["state"] == "recording"
    time.sleep(1.0)
    r = client.delete("/api/v1/recordings/current", headers=AUTH)
    assert r.status_code == 200 and r.get_json()["state"] == "stopped"
    assert client.delete("/api/v1/recordings/current", headers=AUTH).status_code == 409
    # the stopped recording is listed from the recorder's figures at once; a file found in the
    # folder is described once in the background (app.recording_index), listed as pending till then
    t_end = time.monotonic() + 60
    while True:
        listing = client.get("/api/v1/recordings").get_json()
        by_name = {i["name"]: i for i in listing["recordings"]}
        if not by_name["junk.mcap"]["pending"] or time.monotonic() > t_end:
            break
        time.sleep(0.2)
    assert by_name[name]["pending"] is False
    assert by_name["junk.mcap"]["error"]  # listed, with the reason it is unreadable
    assert by_name[name]["complete"] and by_name[name]["channels"]["/imu"] > 20
    assert client.post("/api/v1/recordings", json={"name": name}, headers=AUTH).status_code == 409
    r = client.get(f"/api/v1/recordings/{name}")
    assert r.status_code == 200 and r.data == (data / name).read_bytes()
    assert "attachment" in r.headers["Content-Disposition"]
    assert client.get("/api/v1/recordings/missing.mcap").status_code == 404
    assert client.get("/api/v1/recordings/..%2Fsrc.mcap").status_code in (400, 404)


def test_openapi_documents_the_routes(setup):
    client, _ = setup
    doc = client.get("/api/v1/openapi.json").get_json()
    assert doc["paths"]["/api/v1/recordings"]["post"]["operationId"] == "startRecording"
    assert doc["paths"]["/api/v1/recordings/current"]["delete"]["security"]
    assert doc["paths"]["/api/v1/recordings/{name}"]["get"]["operationId"] == "downloadRecording"
