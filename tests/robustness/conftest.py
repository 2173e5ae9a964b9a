"""Fixtures of the robustness suite: one real server (token, 3D view) shared by the modules that need
no special configuration, on loopback."""

from __future__ import annotations

import pytest
from robust_server import free_port, start_server


@pytest.fixture(scope="session")
def server(tmp_path_factory):
    srv = start_server(tmp_path_factory.mktemp("robust"), args=("--viser-port", str(free_port())))
    yield srv
    srv.stop()
