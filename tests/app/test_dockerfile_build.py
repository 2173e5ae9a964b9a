"""The Dockerfile, without a container engine: it installs only the project, runs as non-root, and its
entry command and health check work when run directly."""

from __future__ import annotations

import json
import os
import shlex
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import pytest
import requests

from app.cli import build_parser
from app.config import load_config

ROOT = Path(__file__).resolve().parents[2]
DOCKERFILE = ROOT / "Dockerfile"


def _instructions() -> list[tuple[str, str]]:
    """(INSTRUCTION, arguments) with line continuations joined and comments dropped."""
    out, cur = [], ""
    for line in DOCKERFILE.read_text().splitlines():
        s = line.strip()
        if not cur and (not s or s.startswith("#")):
            continue
        cur += " " + s.rstrip("\\").strip() if cur else s.rstrip("\\").strip()
        if not s.endswith("\\"):
            word, _, rest = cur.partition(" ")
            out.append((word.upper(), rest.strip()))
            cur = ""
    return out


def _one(name: str) -> str:
    found = [a for k, a in _instructions() if k == name]
    assert len(found) == 1, f"expected one {name}, got {found}"
    return found[0]


def _exec_form(name: str) -> list[str]:
    return json.loads(_one(name))


def test_base_is_python_311_slim_single_stage():
    froms = [a for k, a in _instructions() if k == "FROM"]
    assert froms == ["python:3.11-slim"]


def test_installs_only_the_project_without_extras():
    runs = [a for k, a in _instructions() if k == "RUN"]
    pip = [r for r in runs if "pip install" in r]
    assert pip == ["pip install -e ."], pip  # the project's own pyproject, no extras, nothing else
    assert not any("apt-get install" in r or "apk add" in r for r in runs)
    assert "pyproject.toml" in _one_copy_sources()


def _one_copy_sources() -> list[str]:
    srcs = []
    for k, a in _instructions():
        if k == "COPY":
            srcs += shlex.split(a)[:-1]
    return srcs


def test_copies_every_package_and_the_dashboard():
    pyproject = tomllib.loads((ROOT / "pyproject.toml").read_text())
    packages = {p.rstrip("*") for p in pyproject["tool"]["setuptools"]["packages"]["find"]["include"]}
    copied = set(_one_copy_sources())
    assert packages | {"static", "pyproject.toml", "README.md"} == copied
    for src in copied:
        assert (ROOT / src).exists(), src


def test_runs_as_a_non_root_user_declared_before_the_command():
    order = [k for k, _ in _instructions()]
    user = _one("USER")
    assert user not in ("root", "0") and order.index("USER") < order.index("CMD")
    assert "--groups dialout,video" in " ".join(a for k, a in _instructions() if k == "RUN")


def test_config_dir_is_a_volume_and_the_env_is_valid_configuration(tmp_path):
    volumes = json.loads(_one("VOLUME"))
    env = dict(p.split("=", 1) for p in shlex.split(_one("ENV")))
    assert env["SEAPOSE_CONFIG_DIR"] in volumes
    assert any(env["SEAPOSE_RECORDING_DIR"].startswith(v) for v in volumes)
    cfg = load_config(env={k: v for k, v in env.items() if k.startswith("SEAPOSE_")})
    assert cfg.paths.config_dir == Path("/config")
    assert cfg.recording.dir == Path("/data/recordings")
    assert cfg.imu.reset_pin is None  # no lgpio wheel for aarch64: the driver resets through SYS_TRIGGER


def test_entry_command_is_serve_live_and_parses():
    argv = _exec_form("ENTRYPOINT") + _exec_form("CMD")
    assert argv[:6] == ["seapose", "serve", "--source", "live", "--host", "0.0.0.0"]
    args = build_parser().parse_args(argv[1:])
    assert args.source == "live" and args.host == "0.0.0.0"
    port = args.port
    assert str(port) in _one("EXPOSE").split()
    assert f"127.0.0.1:{port}/api/v1/status" in _one("HEALTHCHECK")


def _healthcheck_argv(port: int) -> list[str]:
    """The HEALTHCHECK's exec form, with this interpreter and ``port``."""
    hc = _one("HEALTHCHECK")
    form = json.loads(hc[hc.index("CMD") + 3:].strip())
    assert form[0] == "python"
    return [sys.executable, *(a.replace("127.0.0.1:8080", f"127.0.0.1:{port}") for a in form[1:])]


def test_dockerignore_keeps_the_context_small():
    ignored = {ln.strip() for ln in (ROOT / ".dockerignore").read_text().splitlines()
               if ln.strip() and not ln.startswith("#")}
    assert {".git", ".venv", "tests", "*.mcap"} <= ignored


@pytest.mark.timeout(120)
def test_entry_command_and_health_check_run_directly(tmp_path, port):
    """`seapose serve` with the image's options (sim source: no sensors here) answers the health check."""
    seapose = Path(sys.executable).parent / "seapose"
    argv = _exec_form("ENTRYPOINT") + _exec_form("CMD")
    argv = [str(seapose) if a == "seapose" else a for a in argv]
    argv[argv.index("--source") + 1] = "sim"
    argv[argv.index("--host") + 1] = "127.0.0.1"
    argv[argv.index("--port") + 1] = str(port)
    env = dict(os.environ, SEAPOSE_CONFIG_DIR=str(tmp_path / "config"),
               SEAPOSE_RECORDING_DIR=str(tmp_path / "rec"), SEAPOSE_IMU_RESET_PIN="none")
    proc = subprocess.Popen([*argv, "--viser-port", "0"], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 60
        while True:
            assert proc.poll() is None, proc.stdout.read()
            try:
                if requests.get(f"http://127.0.0.1:{port}/api/v1/status", timeout=2).status_code == 200:
                    break
            except requests.ConnectionError:
                pass
            assert time.monotonic() < deadline, "server did not come up"
            time.sleep(0.3)
        hc = subprocess.run(_healthcheck_argv(port), capture_output=True, text=True, timeout=30)
        assert hc.returncode == 0, hc.stderr
    finally:
        proc.terminate()
        try:
            rc = proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            rc = proc.wait()
    assert rc == 0  # SIGTERM (docker stop) is a clean shutdown
    # and the check fails when nothing answers
    assert subprocess.run(_healthcheck_argv(port), capture_output=True, timeout=30).returncode != 0


def test_entry_command_as_is_fails_cleanly_without_a_tag_map(tmp_path):
    """The image's exact command on an empty config volume: a clear error, exit 2, no traceback."""
    seapose = Path(sys.executable).parent / "seapose"
    argv = [str(seapose) if a == "seapose" else a for a in _exec_form("ENTRYPOINT") + _exec_form("CMD")]
    env = dict(os.environ, SEAPOSE_CONFIG_DIR=str(tmp_path / "config"),
               SEAPOSE_RECORDING_DIR=str(tmp_path / "rec"), SEAPOSE_IMU_RESET_PIN="none")
    p = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=60)
    assert p.returncode == 2, p.stderr
    assert "tag map" in p.stderr and "Traceback" not in p.stderr
