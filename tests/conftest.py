"""Shared fixtures: paths, the shared reference data, free ports, a seeded simulated rig, and
documents mutated field by field against their schema (the web app's are in tests/app/conftest.py)."""

from __future__ import annotations

import copy
import os
import socket
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"


@pytest.fixture(autouse=True)
def _isolated_config_dir(tmp_path_factory, monkeypatch):
    """No test reads or writes the user's real ~/.config/seapose."""
    d = tmp_path_factory.mktemp("seapose-config")
    monkeypatch.setenv("SEAPOSE_CONFIG_DIR", str(d))
    monkeypatch.setenv("XDG_CONFIG_HOME", str(d.parent / (d.name + "-xdg")))
    yield d


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """``../shared/data`` from the repo root (or ``$SEAPOSE_SHARED_DATA``, e.g. from a second work
    tree); missing, the test fails and says what to fetch."""
    d = Path(os.environ.get("SEAPOSE_SHARED_DATA") or SHARED / "data")
    if not d.is_dir():
        pytest.fail(f"the shared reference data is missing: expected {d} (../shared/data from the repo "
                    "root, holding apriltag-reference/ and opencv-chessboard-9x6/; or set "
                    "SEAPOSE_SHARED_DATA)", pytrace=False)
    return d


@pytest.fixture(scope="session")
def shared_files(shared_data):
    """``shared_files(folder, pattern, n)``: the ``n`` sorted files of a reference set, or a failure
    that names the folder (a partial copy is as wrong as none)."""

    def get(folder: str, pattern: str, n: int) -> list[Path]:
        files = sorted((shared_data / folder).glob(pattern))
        if len(files) != n:
            pytest.fail(f"{shared_data / folder}: expected {n} files {pattern}, found {len(files)}",
                        pytrace=False)
        return files

    return get


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def port() -> int:
    return free_port()


@pytest.fixture
def sim_rig():
    """A factory for seeded, as-fast-as-possible simulated rigs, closed after the test."""
    from drivers.sim.rig import SimRig

    rigs = []

    def make(scenario: str = "tank", **kw):
        kw.setdefault("seed", 0)
        kw.setdefault("realtime", False)
        rig = SimRig(scenario, **kw)
        rigs.append(rig)
        return rig

    yield make
    for r in rigs:
        r.close()


# Values put in place of every field of a document in turn: wrong types, range edges, odd shapes.
REPLACEMENTS = (None, True, "x", -1, 0, 1, 3, 4, 7, 8, 36, 2.5, 640.0, -0.5, 1e9, -1e9, 255, 256,
                [], {}, [0, 0, 1], [1, 0, 0, 0], [0.5, 0.5, 0.5, 0.5], [2, 0, 0, 0], [1, 2, 3],
                [1, 2, 3, 4, 5])
_DELETE = object()


def tree(obj, prefix=()):
    """Every (path, value) under a JSON value, containers included."""
    yield prefix, obj
    items = obj.items() if isinstance(obj, dict) else enumerate(obj) if isinstance(obj, list) else ()
    for k, v in items:
        yield from tree(v, prefix + (k,))


def _set(doc, path, value):
    out = copy.deepcopy(doc)
    node = out
    for k in path[:-1]:
        node = node[k]
    if value is _DELETE:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return out


class SchemaCases:
    """A document's JSON Schema (``calibration_store.json_schema``) and its variants."""

    tree = staticmethod(tree)

    def validator(self, name: str):
        import jsonschema_rs

        from calibration_store.json_schema import json_schemas

        root = {"$schema": "https://json-schema.org/draft/2020-12/schema",
                "components": {"schemas": json_schemas()}, "$ref": f"#/components/schemas/{name}"}
        return jsonschema_rs.Draft202012Validator(root)

    def variants(self, doc):
        """(path, replacement, document): ``doc`` with each field replaced by each of REPLACEMENTS,
        deleted, or given an unknown key."""
        for path, value in list(tree(doc)):
            if not path:
                continue
            for r in REPLACEMENTS:
                yield path, r, _set(doc, path, r)
            if isinstance(path[-1], str):
                yield path, "(deleted)", _set(doc, path, _DELETE)
            if isinstance(value, dict):
                yield path, "(extra key)", _set(doc, path, dict(value, unknown_key=1))

    def refused(self, name: str, doc, *, per_field: bool = False) -> list[tuple[str, object]]:
        """(where, document) of every variant of ``doc`` the schema ``name`` refuses (``per_field``:
        the first of each field's, plus each extra key)."""
        v = self.validator(name)
        out, fields = [], set()
        for p, r, d in self.variants(doc):
            if v.is_valid(d) or (per_field and (p, r == "(extra key)") in fields):
                continue
            fields.add((p, r == "(extra key)"))
            out.append((f"{'.'.join(map(str, p))} = {r!r}", d))
        return out


@pytest.fixture(scope="session")
def schema_cases() -> SchemaCases:
    return SchemaCases()
