"""Shared fixtures: paths, free ports, a seeded simulated rig."""

from __future__ import annotations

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


@pytest.fixture
def shared_data() -> Path:
    d = SHARED / "data"
    if not d.is_dir():
        pytest.skip(f"shared data not found at {d}")
    return d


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
