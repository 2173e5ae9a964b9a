"""Issue 15, cases 5 and 8 against a real ``--no-auth`` server: CSRF, DNS rebinding, a JSON 507."""

from __future__ import annotations

import pytest
from robust_server import start_server

pytestmark = pytest.mark.slow

EVIL = "http://evil.example"


@pytest.fixture(scope="module")
def open_server(tmp_path_factory):
    # no token (a closed lab network), a proxy name allowed, and no disk space to record
    srv = start_server(tmp_path_factory.mktemp("robust-open"), auth=False, min_free_mb=10_000_000,
                       config='[server]\nallowed_hosts = "seapose.lab"\n')
    yield srv
    srv.stop()


def _post(srv, path: str, **kw):
    return srv.request("POST", path, auth=False, **kw)


def test_cross_site_forms_are_refused_without_a_token(open_server):
    """Case 8: what a page on another site can make a browser send, to two routes that act."""
    srv = open_server
    before = sorted(p.name for p in srv.recordings_dir.iterdir())
    for path in ("/api/v1/recordings", "/api/v1/wizards/camera/start"):
        # an HTML form: urlencoded or text/plain, with the browser's Origin
        for ctype in ("application/x-www-form-urlencoded", "text/plain", "multipart/form-data; boundary=x"):
            r = _post(srv, path, data=b"", headers={"Content-Type": ctype, "Origin": EVIL})
            assert r.status_code == 403, (path, ctype, r.status_code, r.text)
            assert "cross-origin" in r.json()["error"]
        # the same form where the Origin is stripped (some privacy tools): the body type stops it
        r = _post(srv, path, data=b"", headers={"Content-Type": "application/x-www-form-urlencoded"})
        assert r.status_code == 415, (path, r.status_code, r.text)
        # fetch(..., {mode: "no-cors", method: "POST"}) with no body: no Content-Type, but an Origin
        r = _post(srv, path, headers={"Origin": EVIL})
        assert r.status_code == 403
        r = _post(srv, path, headers={"Sec-Fetch-Site": "cross-site"})
        assert r.status_code == 403
        r = _post(srv, path, headers={"Origin": "null"})
        assert r.status_code == 403
    assert srv.get("/api/v1/recordings/current").json()["recording"] is None
    assert srv.get("/api/v1/wizards/camera").json()["state"] == "idle"
    assert sorted(p.name for p in srv.recordings_dir.iterdir()) == before


def test_dns_rebinding_is_refused(open_server):
    """Case 8: a name the attacker points at the Pi: every request for it answers 421, reads too."""
    srv = open_server
    host = f"evil.example:{srv.port}"
    for method, path in (("GET", "/api/v1/pose"), ("GET", "/api/v1/stream"), ("POST", "/api/v1/recordings")):
        headers = {"Host": host, "Origin": f"http://{host}", "Content-Type": "application/json"}
        r = srv.request(method, path, auth=False, headers=headers, data=b"{}")
        assert r.status_code == 421, (method, path, r.status_code)
        assert "host name" in r.json()["error"]
    # the server's own names and addresses, and the configured proxy name, are answered
    for h in (f"127.0.0.1:{srv.port}", f"localhost:{srv.port}", "seapose.lab", f"[::1]:{srv.port}"):
        assert srv.get("/api/v1/pose", headers={"Host": h}).status_code == 200, h


def test_same_origin_mutations_pass_and_507_is_json(open_server):
    """Cases 8 and 5: the dashboard's own request passes the checks; with too little free space
    the start answers a JSON 507 (it was "internal error: LookupError"), and nothing is created."""
    srv = open_server
    origin = f"http://127.0.0.1:{srv.port}"
    r = _post(srv, "/api/v1/recordings", json={"name": "dive1"}, headers={"Origin": origin})
    print(f"\nstart with too little space: {r.status_code} {r.json()}")
    assert r.status_code == 507
    assert r.headers["Content-Type"].startswith("application/json")
    assert "free" in r.json()["error"] and "LookupError" not in r.json()["error"]
    r = _post(srv, "/api/v1/recordings", headers={"Origin": origin})  # no body: as the dashboard does
    assert r.status_code == 507
    assert not list(srv.recordings_dir.glob("*.mcap"))
    # a same-origin PUT with a multipart file (the calibration page's upload) passes the checks
    doc = b'{"schema": "seapose.tagmap/1", "family": "tag36h11", "tags": []}'
    r = srv.request("PUT", "/api/v1/tagmap", auth=False, headers={"Origin": origin},
                    files={"file": ("tagmap.json", doc)})
    assert r.status_code == 200, r.text
