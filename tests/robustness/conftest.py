"""Fixtures of the robustness suite: one real server (with a token) per test module, on loopback."""

from __future__ import annotations

import pytest
from robust_server import start_server


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    srv = start_server(tmp_path_factory.mktemp("robust"))
    yield srv
    srv.stop()
