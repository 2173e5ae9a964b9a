"""Issue 15, cases 4, 11 and 12 against a real server: malformed JSON, saved_at, a history flush."""

from __future__ import annotations

import hashlib
import json

import pytest

pytestmark = pytest.mark.slow


def _in_force(srv) -> tuple[bytes | None, int]:
    path = srv.config_dir / "calibration.json"
    data = path.read_bytes() if path.exists() else None
    hist = srv.config_dir / "history"
    return data, len(list(hist.glob("calibration-*.json"))) if hist.is_dir() else 0


def _nested(depth: int) -> str:
    return '{"deep": ' * depth + "1" + "}" * depth


def test_malformed_bodies_change_nothing(server):
    """Case 4: every malformed PUT answers 400 (never 500), GET /calibration stays 200, and the
    file in force and its history are unchanged."""
    cal = server.get("/api/v1/calibration").json()["calibration"]
    ok = server.request("PUT", "/api/v1/calibration", json=cal)  # a file in force to compare against
    assert ok.status_code == 200
    before = _in_force(server)
    cam = json.dumps(cal["camera"])[1:-1]
    base = json.dumps({k: v for k, v in cal.items() if k != "camera"})[:-1]
    bodies = {
        "500 levels in an unknown key": base + ', "camera": {' + cam + ', "notes": ' + _nested(500) + "}}",
        "100000 levels": "[" * 100_000 + "]" * 100_000,
        "33 levels": base + ', "camera": {' + cam + ', "notes": ' + _nested(33) + "}}",
        "a 400-digit integer": base + ', "camera": {' + cam + ', "notes": ' + "9" * 400 + "}}",
        "a 400-digit float": base + ', "camera": {' + cam + ', "notes": 0.' + "1" * 400 + "}}",
        "1e999": base + ', "camera": {' + cam + ', "notes": 1e999}}',
        "NaN": base + ', "camera": {' + cam + ', "notes": NaN}}',
        "Infinity as fx": json.dumps(cal).replace(str(cal["camera"]["K"][0][0]), "Infinity", 1),
    }
    answers = {}
    for what, body in bodies.items():
        r = server.request("PUT", "/api/v1/calibration", data=body.encode(),
                           headers={"Content-Type": "application/json"})
        answers[what] = r.status_code
        assert r.status_code == 400, (what, r.status_code, r.text[:300])
        assert r.json()["error"]
        assert server.get("/api/v1/calibration").status_code == 200, what
        assert _in_force(server) == before, what
    # the same as a multipart upload, and as a tag map
    r = server.request("PUT", "/api/v1/calibration",
                       files={"file": ("calibration.json", bodies["500 levels in an unknown key"].encode())})
    assert r.status_code == 400
    r = server.request("PUT", "/api/v1/tagmap", data=("[" * 5000 + "]" * 5000).encode(),
                       headers={"Content-Type": "application/json"})
    assert r.status_code == 400
    assert server.get("/api/v1/tagmap").status_code == 200
    assert server.get("/api/v1/calibration").status_code == 200 and _in_force(server) == before
    print(f"\nmalformed calibration PUTs: {answers}; file in force and history unchanged")


def test_status_shows_saved_at_after_a_save(server):
    """Case 11: the runtime keeps the copy the store wrote, with its stamp."""
    cal = server.get("/api/v1/calibration").json()["calibration"]
    cal["saved_at"] = None
    assert server.request("PUT", "/api/v1/calibration", json=cal).status_code == 200
    on_disk = json.loads((server.config_dir / "calibration.json").read_text())["saved_at"]
    shown = server.get("/api/v1/status").json()["calibration"]["saved_at"]
    print(f"\n/status calibration.saved_at after a save: {shown} (file: {on_disk})")
    assert shown is not None and shown == on_disk
    assert server.get("/api/v1/calibration").json()["calibration"]["saved_at"] == on_disk


def test_a_save_loop_cannot_flush_history(server):
    """Case 12: after a wizard's save, 7 PUTs of 1.5 MB and 3 small ones: history stays within
    8 MiB (the count limit, 100, is held by tests/calibration_store: a save here takes ~0.3 s),
    and the wizard's calibration is still there to restore."""
    from calibration_store.store import CalibrationStore

    store = CalibrationStore(server.config_dir / "calibration.json")
    good = store.load().calibration
    store.update(camera=good.camera, pin=True)  # what the camera wizard's Accept does
    wizard_bytes = (server.config_dir / "calibration.json").read_bytes()
    wizard_digest = hashlib.sha256(wizard_bytes).hexdigest()
    cal = server.get("/api/v1/calibration").json()["calibration"]
    for i in range(7):
        big = json.loads(json.dumps(cal))
        big["camera"]["notes"] = f"{i}" + "x" * 1_500_000
        assert server.request("PUT", "/api/v1/calibration", json=big, timeout=60).status_code == 200
    for i in range(3):
        small = json.loads(json.dumps(cal))
        small["camera"]["notes"] = f"loop {i}"
        assert server.request("PUT", "/api/v1/calibration", json=small).status_code == 200
    hist = sorted((server.config_dir / "history").glob("calibration-*.json"))
    total = sum(p.stat().st_size for p in hist)
    digests = {hashlib.sha256(p.read_bytes()).hexdigest(): p for p in hist}
    print(f"\nhistory after 10 saves (10.5 MB of them large): {len(hist)} entries, {total / 1e6:.2f} MB; "
          f"wizard's calibration kept: {wizard_digest in digests}")
    assert len(hist) <= 100
    assert total <= 8 * 1024 * 1024 + len(wizard_bytes)
    assert wizard_digest in digests
    entry_id = digests[wizard_digest].stem
    r = server.request("POST", f"/api/v1/calibration/history/{entry_id}/restore")
    assert r.status_code == 200, r.text
    assert (server.config_dir / "calibration.json").read_bytes() == wizard_bytes
