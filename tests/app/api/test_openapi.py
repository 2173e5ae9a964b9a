"""The OpenAPI document matches the routes, and every state-changing route needs the token."""

from __future__ import annotations

import pytest

from app.openapi import flask_rule_to_path
from calibration_store.json_schema import json_schemas

STATE_CHANGING = {"post", "put", "patch", "delete"}


@pytest.fixture(scope="module")
def doc(live):
    r = live.get("/api/v1/openapi.json")
    assert r.status_code == 200
    return r.json()


def _routes(app) -> set[tuple[str, str]]:
    out = set()
    for rule in app.url_map.iter_rules():
        if rule.rule.startswith("/api/v1"):
            for m in (rule.methods or set()) - {"HEAD", "OPTIONS"}:
                out.add((flask_rule_to_path(rule.rule), m.lower()))
    return out


def test_document_is_openapi3(doc):
    assert doc["openapi"].startswith("3.")
    assert doc["components"]["securitySchemes"]["bearer"]["scheme"] == "bearer"
    ids = [op["operationId"] for item in doc["paths"].values() for op in item.values()]
    assert len(ids) == len(set(ids))


def test_document_shapes_are_the_schema_modules(doc):
    """The components are calibration_store.json_schema's, the bodies point at them, every $ref resolves."""
    comps = doc["components"]["schemas"]
    assert {k: v for k, v in comps.items() if k != "Error"} == json_schemas()
    body = doc["paths"]["/api/v1/tagmap/tags"]["post"]["requestBody"]["content"]["application/json"]
    assert body["schema"] == {"$ref": "#/components/schemas/TagEdit"}
    put = doc["paths"]["/api/v1/calibration"]["put"]["requestBody"]["content"]["application/json"]
    assert {"$ref": "#/components/schemas/Calibration"} in put["schema"]["oneOf"]

    def refs(node):
        if isinstance(node, dict):
            if "$ref" in node:
                yield node["$ref"]
            for v in node.values():
                yield from refs(v)
        elif isinstance(node, list):
            for v in node:
                yield from refs(v)

    found = set(refs(doc))
    assert found >= {"#/components/schemas/TagMap", "#/components/schemas/Pose"}
    for ref in found:
        assert ref.startswith("#/components/schemas/") and ref.rsplit("/", 1)[1] in comps, ref


def test_every_route_is_documented_and_every_documented_route_exists(live, doc):
    routes = _routes(live.app)
    documented = {(p, m) for p, item in doc["paths"].items() for m in item}
    assert routes - documented == set(), "routes missing from openapi.json"
    assert documented - routes == set(), "openapi.json documents routes the server does not have"


def test_own_routes_have_real_schemas(doc):
    others = ("/api/v1/recordings", "/api/v1/wizards/camera")  # other parts' blueprints
    undocumented = [(p, m) for p, item in doc["paths"].items() for m, op in item.items()
                    if op.get("x-undocumented") and not p.startswith(others)]
    assert undocumented == []


def _fill(path: str) -> str:
    return path.replace("{tag_id}", "1").replace("{entry_id}", "calibration-20260101T000000.000000Z") \
        .replace("{name}", "x").replace("{id}", "1")


def test_state_changing_routes_answer_401_without_token(live, doc):
    checked = []
    for path, item in doc["paths"].items():
        for method, op in item.items():
            if method in STATE_CHANGING or op.get("security"):
                assert op.get("security"), f"{method.upper()} {path} changes state but declares no security"
                url = _fill(path)
                for headers in ({}, {"Authorization": "Bearer wrong-token"}, {"Authorization": "Basic abc"}):
                    r = live.request(method.upper(), url, token=None, headers=headers, json={})
                    assert r.status_code == 401, f"{method.upper()} {url} with {headers}: {r.status_code}"
                    assert r.json()["error"]
                checked.append((method, path))
    assert len(checked) >= 12


def test_read_routes_are_open(live, doc):
    for path, item in doc["paths"].items():
        op = item.get("get")
        if op is None or op.get("security") or "{" in path or path.endswith((".mjpg", "/stream")):
            continue
        r = live.get(path)
        if path.startswith(("/api/v1/recordings", "/api/v1/wizards/camera")):  # other parts' routes
            # open, and no crash (a wizard with no frame yet answers its documented 503)
            assert r.status_code not in (401, 500), f"GET {path}: {r.status_code}"
            assert str(r.status_code) in op["responses"], f"GET {path}: undocumented {r.status_code}"
        else:
            assert r.status_code in (200, 503), f"GET {path}: {r.status_code}"


def test_docs_page_renders_from_local_assets(live):
    r = live.get("/docs")
    assert r.status_code == 200 and "/static/js/docs.js" in r.text
    assert "https://" not in r.text and "cdn" not in r.text.lower()
    assert live.get("/static/js/docs.js").status_code == 200
