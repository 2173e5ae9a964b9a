"""Shared fixtures: paths, the shared reference data, free ports, a seeded simulated rig, and the
Flask tutorial's ``app`` and ``client``."""

from __future__ import annotations

import os
import socket
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"
TEST_TOKEN = "test-token-0123456789abcdef"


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


@pytest.fixture
def app(tmp_path):
    """A fresh web app with no source (data endpoints answer 503), token auth on (``TEST_TOKEN``)."""
    from app.server import create_app

    return create_app(overrides={"TESTING": True, "AUTH": True, "API_TOKEN": TEST_TOKEN,
                                 "CONFIG_DIR": str(tmp_path), "DATA_DIR": str(tmp_path),
                                 "RECORDINGS_DIR": str(tmp_path / "recordings")})


@pytest.fixture
def client(app):
    return app.test_client()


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
