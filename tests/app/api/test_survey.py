"""``/api/v1/survey`` on the simulated ``survey`` scenario: a short survey recording, solve, discard,
solve again, accept into tagmap.json with history; the 409s of calls out of turn; the token."""

from __future__ import annotations

import pytest

from tests.app.live_server import wait_for

TOKEN = "survey-test-token-0123456789"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
ROUTES = ("start", "stop", "solve", "accept", "discard")


@pytest.fixture(scope="module")
def setup(tmp_path_factory, make_app):
    from app.compose import build_runtime
    from app.config import Config
    from calibration_store.store import TagMapStore
    from drivers.sim.rig import SimRig
    from tests.app.live_server import free_port

    root = tmp_path_factory.mktemp("survey")
    data = root / "data"
    data.mkdir()
    from app.outputs.viz3d import Viz3D

    rt = build_runtime(Config(), SimRig("survey", seed=0, realtime=True))
    viz = Viz3D(host="127.0.0.1", port=free_port(), rate_hz=10.0)
    viz.open()
    rt.add_output(viz)
    rt.start()
    app = make_app(rt, config_dir=root / "c", data_dir=data, token=TOKEN)
    store = TagMapStore(root / "c" / "tagmap.json")
    store.save(rt.tagmap)  # the hand-measured map on disk, as a live server has it
    app.extensions["seapose.tagmap_store"] = store
    yield app.test_client(), rt, store, data, viz
    session = app.extensions.get("seapose.survey")
    if session is not None:
        session.close()
    rt.stop()


def poses(doc: dict) -> dict:
    """Tag id -> (position, orientation, sigmas) of a tag-map document, rounded to 1e-9."""
    return {t["id"]: tuple(round(v, 9) for k in ("position", "orientation_wxyz", "sigma_position_m")
                           for v in t.get(k, ())) for t in doc["tags"]}


def state(client) -> dict:
    r = client.get("/api/v1/survey")
    assert r.status_code == 200
    return r.get_json()


def test_state_changes_need_the_token_and_reads_are_open(setup):
    client, *_ = setup
    for route in ROUTES:
        assert client.post(f"/api/v1/survey/{route}").status_code == 401, route
        bad = {"Authorization": "Bearer nope"}
        assert client.post(f"/api/v1/survey/{route}", headers=bad).status_code == 401
    assert state(client)["state"] == "idle"


def test_calls_out_of_turn_are_409_with_a_reason(setup):
    client, *_ = setup
    for route, why in (("stop", "no survey recording"), ("solve", "no survey recording to solve"),
                       ("accept", "no survey result"), ("discard", "no survey result")):
        r = client.post(f"/api/v1/survey/{route}", headers=AUTH)
        assert r.status_code == 409, route
        assert why in r.get_json()["error"], r.get_json()


def test_bad_bodies_are_400(setup):
    client, *_ = setup
    assert client.post("/api/v1/survey/start", json={"name": "x"}, headers=AUTH).status_code == 400
    assert client.post("/api/v1/survey/solve", json={"anchors": "5"}, headers=AUTH).status_code == 400
    assert client.post("/api/v1/survey/solve", json={"anchors": [True]}, headers=AUTH).status_code == 400
    assert client.post("/api/v1/survey/accept", json={"force": "yes"}, headers=AUTH).status_code == 400


def test_openapi_documents_every_survey_route(setup):
    client, *_ = setup
    paths = client.get("/api/v1/openapi.json").get_json()["paths"]
    for route in ROUTES:
        op = paths[f"/api/v1/survey/{route}"]["post"]
        assert "x-undocumented" not in op and op["security"]
    assert "security" not in paths["/api/v1/survey"]["get"]


@pytest.mark.slow  # > 10 s on a loaded 2-core host; make test runs it
def test_record_solve_discard_solve_accept(setup):
    client, rt, store, data, viz = setup
    prior = rt.tagmap
    r = client.post("/api/v1/survey/start", headers=AUTH)
    assert r.status_code == 201, r.get_json()
    assert r.get_json()["state"] == "recording"
    name = r.get_json()["recording"]
    # one recording at a time, whoever asks
    assert client.post("/api/v1/survey/start", headers=AUTH).status_code == 409
    assert client.post("/api/v1/recordings", json={"name": "other"}, headers=AUTH).status_code == 409
    assert client.post("/api/v1/survey/solve", headers=AUTH).status_code == 409  # still recording

    # live guidance: record until two tags have the views the solver needs (the simulator renders
    # few frames a second on a loaded machine: wait on the condition, not on a time)
    def enough():
        g = state(client)["guidance"]
        return g if g and sum(t["enough_views"] for t in g["tags"]) >= 2 else None

    g = wait_for(enough, 180, "two tags with enough views")
    th = g["thresholds"]
    assert th["min_views"] == 6 and th["min_spread_deg"] > 0
    for t in g["tags"]:
        assert t["views"] <= t["frames_seen"] and t["views_expected"] <= t["views"]
        assert t["enough"] == (t["enough_views"] and t["enough_spread"])
        assert 0 <= t["spread_deg"] <= 180
    r = client.post("/api/v1/survey/stop", headers=AUTH)
    assert r.status_code == 200 and r.get_json()["state"] == "recorded"
    assert (data / name).is_file()
    assert client.post("/api/v1/survey/stop", headers=AUTH).status_code == 409
    assert client.post("/api/v1/survey/solve", json={"anchors": [999]}, headers=AUTH).status_code == 409

    def solve() -> dict:
        r = client.post("/api/v1/survey/solve", headers=AUTH)
        assert r.status_code == 202, r.get_json()
        assert client.post("/api/v1/survey/solve", headers=AUTH).status_code == 409  # one at a time
        progress = []

        def done():
            s = state(client)
            if s["progress"] is not None:
                progress.append(s["progress"])
            return s if s["state"] in ("solved", "failed") else None

        s = wait_for(done, 240, "the solve")
        assert s["state"] == "solved", s["error"]
        assert progress == sorted(progress) and progress[-1] == 1.0
        return s

    s = solve()
    res = s["result"]
    surveyed = [t for t in res["tags"] if t["status"] == "surveyed"]
    assert surveyed, res
    for t in surveyed:
        assert len(t["surveyed"]["position"]) == 3 and len(t["sigma_position_m"]) == 3
        assert all(v > 0 for v in t["sigma_position_m"] + t["sigma_orientation_rad"])
        if t["mapped"]:
            assert t["prior"] is not None and t["moved_m"] is not None
    for t in res["refused"]:
        assert t["reason"]

    # the review in the 3D view: prior and surveyed side by side, the sigma ellipsoids
    def drawn(prefix: str) -> list[str]:
        return [n for n in list(viz.server.scene._handle_from_node_name) if n.startswith(prefix)]

    ids = [t["id"] for t in surveyed]
    wait_for(lambda: len(drawn("/survey/sigma/")) == len(ids), 60, "the sigma ellipsoids in the 3D view")
    assert {f"/survey/surveyed/{i}" for i in ids} <= set(drawn("/survey/surveyed/"))
    assert {f"/survey/prior/{t['id']}" for t in surveyed if t["mapped"]} <= set(drawn("/survey/prior/"))
    assert client.post("/api/v1/survey/discard", headers=AUTH).status_code == 200
    assert state(client)["result"] is None
    wait_for(lambda: not drawn("/survey"), 60, "the review gone from the 3D view")
    assert client.post("/api/v1/survey/accept", headers=AUTH).status_code == 409
    assert client.post("/api/v1/survey/discard", headers=AUTH).status_code == 409

    s = solve()
    history_before = len(store.history())
    r = client.post("/api/v1/survey/accept", headers=AUTH)
    assert r.status_code == 200, r.get_json()
    body = r.get_json()
    assert body["survey"]["state"] == "idle" and body["survey"]["accepted"]["recording"] == name
    # saved through the store, with the hand-measured map kept in its history
    assert len(store.history()) == history_before + 1
    loaded = store.load()
    want = poses(s["result"]["tagmap"])
    assert loaded.ok and poses(loaded.tagmap.to_dict()) == want
    assert any(t.sigma_position_m is not None for t in loaded.tagmap.tags)
    # and in force in the runtime, as a tag-map PUT does
    assert poses(rt.tagmap.to_dict()) == want != poses(prior.to_dict())
    assert poses(client.get("/api/v1/tagmap").get_json()["tagmap"]) == want
    assert client.post("/api/v1/survey/accept", headers=AUTH).status_code == 409  # twice
