"""Schemathesis fuzzes the whole API from its OpenAPI document against a live server: no 5xx."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tests.app.live_server import TOKEN

ST = Path(sys.executable).with_name("st")


@pytest.mark.slow  # > 10 s on a loaded 2-core host; make test runs it
@pytest.mark.timeout(180)
def test_fuzz_finds_no_server_error(live, tmp_path):
    exe = str(ST) if ST.exists() else shutil.which("st")
    if exe is None:
        pytest.skip("schemathesis (st) is not installed")
    # Bounded: 10 cases an operation, coverage + fuzzing phases, fixed seed. The two endless
    # streams are left out (their parameters are checked in test_server_endpoints).
    cmd = [exe, "run", live.url + "/api/v1/openapi.json", "--checks", "not_a_server_error",
           "-n", "10", "--seed", "1", "--phases", "coverage,fuzzing",
           "--exclude-path-regex", "(stream|mjpg)$",
           "--generation-database", "none", "--request-timeout", "10", "-w", "2", "--no-color",
           "--suppress-health-check", "all", "-H", f"Authorization: Bearer {TOKEN}"]
    p = subprocess.run(cmd, capture_output=True, text=True, cwd=tmp_path, timeout=170)
    tail = p.stdout[-4000:] + p.stderr[-2000:]
    assert p.returncode == 0, tail
    assert " passed" in p.stdout and "failed" not in p.stdout.split("SUMMARY")[-1], tail
    # the server survived it and still answers
    assert live.get("/api/v1/status").status_code == 200
