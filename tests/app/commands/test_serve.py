"""`seapose serve` as a user runs it: a real process, token made once (0600, logged with the URL), SIGTERM."""

from __future__ import annotations

import os
import re
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import requests

from calibration_store.schema import Calibration, TagMap
from core.samples import CalibLevels, Frame, ImuSample
from drivers.recording.writer import Recorder
from tests.app.live_server import free_port

ROOT = Path(__file__).resolve().parents[3]


@pytest.fixture
def recording(tmp_path) -> Path:
    """A 20 s recording (100 Hz IMU, 5 fps small grey frames) to serve with --source replay."""
    path = tmp_path / "rec.mcap"
    rec = Recorder(path, Calibration(), TagMap(), blocking=True, min_free_bytes=0)
    rng = np.random.default_rng(1)
    for i in range(2000):
        t = 1_000_000_000 + i * 10_000_000
        rec.write_imu(ImuSample(t_ns=t, accel=np.array([0, 0, 9.81]) + rng.normal(0, 0.01, 3),
                                gyro=np.zeros(3), calib=CalibLevels(1, 3, 2, 0)))
        if i % 20 == 0:
            img = rng.integers(0, 255, (480, 640), dtype=np.uint8)
            rec.write_frame(Frame(t_ns=t, image=img, seq=i // 20))
    rec.close()
    return path


def _start(recording: Path, port: int, env: dict, *extra: str) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "app", "serve", "--source", f"replay:{recording}", "--host", "127.0.0.1",
           "--port", str(port), "--viser-port", "0", *extra]
    return subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_up(url: str, proc: subprocess.Popen, timeout: float = 30) -> None:
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if proc.poll() is not None:
            raise AssertionError(f"serve exited {proc.returncode}: {proc.stderr.read()[-2000:]}")
        try:
            if requests.get(url + "/api/v1/info", timeout=1).status_code == 200:
                return
        except requests.RequestException:
            time.sleep(0.2)
    raise AssertionError("serve did not come up")


def _stop(proc: subprocess.Popen) -> tuple[int, str]:
    proc.send_signal(signal.SIGTERM)
    try:
        _out, err = proc.communicate(timeout=20)
    except subprocess.TimeoutExpired:
        proc.kill()
        _out, err = proc.communicate()
        raise AssertionError(f"serve did not stop on SIGTERM: {err[-2000:]}") from None
    return proc.returncode, err


@pytest.mark.slow  # > 10 s on a loaded 2-core host; make test runs it
@pytest.mark.timeout(120)
def test_serve_makes_token_once_and_stops_on_sigterm(recording, tmp_path, _isolated_config_dir):
    env = dict(os.environ)
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    proc = _start(recording, port, env)
    try:
        _wait_up(url, proc)
        imu = requests.get(url + "/api/v1/imu", timeout=5).json()["sample"]
        assert imu is None or imu["calib"]["gyro"] == 3
        assert requests.post(url + "/api/v1/auth/check", timeout=5).status_code == 401
    finally:
        rc, err = _stop(proc)
    assert rc == 0, err[-2000:]
    token_file = _isolated_config_dir / "api_token"
    assert stat.S_IMODE(token_file.stat().st_mode) == 0o600
    token = token_file.read_text().strip()
    m = re.search(r"open (http://\S+)#token=(\S+)", err)
    assert m and m.group(2) == token and m.group(1) == f"{url}/"
    # second start: the same token, not printed again
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    proc = _start(recording, port, env)
    try:
        _wait_up(url, proc)
        r = requests.post(url + "/api/v1/auth/check", headers={"Authorization": f"Bearer {token}"}, timeout=5)
        assert r.status_code == 200
    finally:
        rc, err = _stop(proc)
    assert rc == 0 and token not in err


@pytest.mark.timeout(60)
def test_serve_no_auth_and_bad_source(recording, tmp_path):
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    proc = _start(recording, port, dict(os.environ), "--no-auth")
    try:
        _wait_up(url, proc)
        assert requests.get(url + "/api/v1/info", timeout=5).json()["auth"] is False
        assert requests.post(url + "/api/v1/auth/check", timeout=5).status_code == 200
        st = requests.get(url + "/api/v1/status", timeout=5).json()
        assert any("authentication is off" in w for w in st["warnings"])
    finally:
        rc, err = _stop(proc)
    assert rc == 0, err[-2000:]
    p = subprocess.run([sys.executable, "-m", "app", "serve", "--source", "nonsense"], cwd=ROOT,
                       capture_output=True, text=True, timeout=30)
    assert p.returncode == 2 and "nonsense" in p.stderr and "Traceback" not in p.stderr
