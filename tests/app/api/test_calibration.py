"""Calibration page API: in force, upload (validated), history, restore, download; tag map edits."""

from __future__ import annotations

import json

from calibration_store.schema import Calibration


def _cal_doc(fx: float) -> dict:
    d = Calibration().to_dict()
    d["camera"]["K"][0][0] = fx
    return d


def test_upload_history_restore_roundtrip(live):
    assert live.request("PUT", "/api/v1/calibration", json=_cal_doc(600.0)).status_code == 200
    r = live.request("PUT", "/api/v1/calibration", json=_cal_doc(610.0))
    assert r.status_code == 200 and r.json()["calibration"]["camera"]["K"][0][0] == 610.0
    assert live.runtime.calibration.camera.fx == 610.0
    on_disk = json.loads((live.config_dir / "calibration.json").read_text())
    assert on_disk["camera"]["K"][0][0] == 610.0 and on_disk["saved_at"]
    hist = live.get("/api/v1/calibration/history").json()["entries"]
    assert hist and "fx=600.0" in hist[0]["summary"]
    r = live.request("POST", f"/api/v1/calibration/history/{hist[0]['id']}/restore")
    assert r.status_code == 200, r.text
    assert live.runtime.calibration.camera.fx == 600.0
    assert live.get("/api/v1/calibration").json()["calibration"]["camera"]["K"][0][0] == 600.0
    r = live.get("/api/v1/calibration/download")
    assert "attachment" in r.headers["Content-Disposition"]
    assert Calibration.from_dict(r.json()).camera.fx == 600.0


def test_bad_calibration_is_refused_and_nothing_changes(live):
    path = live.config_dir / "calibration.json"
    before = path.read_bytes() if path.exists() else None
    fx_before = live.runtime.calibration.camera.fx
    bad = _cal_doc(-5.0)
    r = live.request("PUT", "/api/v1/calibration", json=bad)
    assert r.status_code == 400 and "camera.K[0][0]" in r.json()["error"]
    r = live.request("PUT", "/api/v1/calibration", json={"schema": "nope/9"})
    assert r.status_code == 400 and "schema" in r.json()["error"]
    r = live.request("PUT", "/api/v1/calibration", data="hello", headers={"Content-Type": "text/plain"})
    assert r.status_code == 415
    assert live.runtime.calibration.camera.fx == fx_before
    after = path.read_bytes() if path.exists() else None
    assert after == before
    r = live.request("POST", "/api/v1/calibration/history/not-an-entry/restore")
    assert r.status_code == 404


def test_adafruit_legacy_list_upload_as_file(live):
    offsets = list(range(100, 122))
    files = {"file": ("calibration.json", json.dumps(offsets), "application/json")}
    r = live.request("PUT", "/api/v1/calibration", files=files)
    assert r.status_code == 200, r.text
    assert r.json()["calibration"]["imu"]["bno055_offsets"] == offsets
    files = {"file": ("calibration.json", b"\xff\xfe garbage", "application/json")}
    assert live.request("PUT", "/api/v1/calibration", files=files).status_code == 400


def test_tagmap_add_edit_delete(live):
    tid = min(set(range(587)) - set(live.runtime.tagmap.by_id()))  # an id the source's map lacks
    r = live.request("POST", "/api/v1/tagmap/tags", json={"id": tid, "size": 0.12, "position": [1, 2, 0],
                                                         "orientation_wxyz": [1, 0, 0, 0]})
    assert r.status_code == 201, r.text
    assert tid in live.runtime.tagmap.by_id()
    assert live.request("POST", "/api/v1/tagmap/tags", json={"id": tid, "size": 0.1}).status_code == 409
    r = live.request("PATCH", f"/api/v1/tagmap/tags/{tid}", json={"size": 0.2})
    assert r.status_code == 200
    tag = live.runtime.tagmap.by_id()[tid]
    assert tag.size == 0.2 and list(tag.T_world_tag.t) == [1, 2, 0]
    r = live.request("PATCH", f"/api/v1/tagmap/tags/{tid}", json={"size": -1})
    assert r.status_code == 400 and "size" in r.json()["error"]
    r = live.request("PATCH", f"/api/v1/tagmap/tags/{tid}", json={"orientation_wxyz": [5, 0, 0, 0]})
    assert r.status_code == 400 and "orientation_wxyz" in r.json()["error"]
    assert live.request("PATCH", "/api/v1/tagmap/tags/586", json={"size": 0.1}).status_code in (200, 404)
    assert live.request("PATCH", f"/api/v1/tagmap/tags/{tid}", json={"colour": 1}).status_code == 400
    assert live.request("DELETE", f"/api/v1/tagmap/tags/{tid}").status_code == 200
    assert tid not in live.runtime.tagmap.by_id()
    assert live.request("DELETE", f"/api/v1/tagmap/tags/{tid}").status_code == 404
    r = live.get("/api/v1/tagmap").json()
    assert r["persistent"] is False and r["tagmap"]["schema"] == "seapose.tagmap/1"


def test_tagmap_upload_validated(live):
    good = {"schema": "seapose.tagmap/1", "family": "tag36h11",
            "tags": [{"id": 3, "size": 0.1, "position": [0, 0, 0], "orientation_wxyz": [1, 0, 0, 0]}]}
    assert live.request("PUT", "/api/v1/tagmap", json=good).status_code == 200
    assert [t.id for t in live.runtime.tagmap.tags] == [3]
    bad = dict(good, family="tag36h10")  # not an AprilTag 3 family
    r = live.request("PUT", "/api/v1/tagmap", json=bad)
    assert r.status_code == 400 and "family" in r.json()["error"]
    assert [t.id for t in live.runtime.tagmap.tags] == [3]


def test_tagmap_of_another_family_sets_the_id_range_and_the_detector(live):
    before = live.runtime.tagmap.to_dict()
    doc = {"schema": "seapose.tagmap/1", "family": "tag16h5",
           "tags": [{"id": 29, "size": 0.1555, "position": [0, 0, 0], "orientation_wxyz": [1, 0, 0, 0]}]}
    try:
        r = live.request("PUT", "/api/v1/tagmap", json=doc)
        assert r.status_code == 200, r.text
        view = live.get("/api/v1/tagmap").json()
        assert view["family"]["family"] == "tag16h5" and view["family"]["ids"] == [0, 29]
        assert {f["family"] for f in view["families"]} >= {"tag36h11", "tagCircle49h12"}
        assert live.runtime._pipeline.detector.detector.options.family == "tag16h5"
        r = live.request("POST", "/api/v1/tagmap/tags", json={"id": 30, "size": 0.1})
        assert r.status_code == 400 and "tag16h5 id 0..29" in r.json()["error"]
        assert live.request("PATCH", "/api/v1/tagmap/tags/40", json={"size": 0.1}).status_code == 400
        r = live.request("PUT", "/api/v1/tagmap", json=dict(doc, tags=[dict(doc["tags"][0], id=30)]))
        assert r.status_code == 400 and "tags[0].id" in r.json()["error"]
        assert [t.id for t in live.runtime.tagmap.tags] == [29]  # nothing changed
    finally:
        live.request("PUT", "/api/v1/tagmap", json=before)


def test_the_api_refuses_what_the_schema_refuses(live, schema_cases):
    """A variant of each field of a good calibration / tag map / tag edit that the published JSON
    Schema refuses is a 400 from the API, and nothing changes (every variant: test_json_schema)."""
    cal, tm = live.runtime.calibration.to_dict(), live.runtime.tagmap.to_dict()
    tag = {"id": 7, "size": 0.1, "position": [0, 0, 1], "orientation_wxyz": [1, 0, 0, 0]}
    good_map = {"schema": "seapose.tagmap/1", "family": "tag36h11",
                "tags": [dict(tag, sigma_position_m=[0.01, 0.01, 0.01], sigma_orientation_rad=None)]}
    cases = [("PUT", "/api/v1/calibration", "Calibration", cal),
             ("PUT", "/api/v1/tagmap", "TagMap", good_map),
             ("POST", "/api/v1/tagmap/tags", "TagEdit", tag)]
    for method, url, name, good in cases:
        refused = schema_cases.refused(name, good, per_field=True)  # each field once: ~80 requests
        assert len(refused) > 10
        for where, doc in refused:
            r = live.request(method, url, json=doc)
            assert r.status_code == 400, f"{method} {url} with {where}: {r.status_code} {r.text}"
            assert r.json()["error"]
    assert live.runtime.calibration.to_dict() == cal and live.runtime.tagmap.to_dict() == tm
