"""A real ``seapose serve --source sim`` in a child process on loopback, and raw-socket helpers for attacks.

The server runs in its own process so that the attacking clients of a test (hundreds of
sockets, threads) measure the server's defences, not a fight for this process's GIL.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import requests

ROOT = Path(__file__).resolve().parents[2]
LOOPBACK = "127.0.0.1"
# A second loopback address (all of 127/8 is local on Linux): attackers connect from it, so the
# per-client caps they hit are theirs and not those of the well-behaved client on 127.0.0.1.
ATTACKER = "127.0.0.2"


def free_port() -> int:
    with socket.socket() as s:
        s.bind((LOOPBACK, 0))
        return s.getsockname()[1]


@dataclass
class ServerProc:
    """One running server: its URL, token, folders and process."""

    url: str
    port: int
    token: str | None
    config_dir: Path
    recordings_dir: Path
    proc: subprocess.Popen
    log_path: Path
    tmp_dir: Path
    headers: dict = field(default_factory=dict)

    def get(self, path: str, **kw) -> requests.Response:
        kw.setdefault("timeout", 10)
        return requests.get(self.url + path, **kw)

    def request(self, method: str, path: str, *, auth: bool = True, **kw) -> requests.Response:
        kw.setdefault("timeout", 10)
        headers = dict(kw.pop("headers", {}) or {})
        if auth and self.token:
            headers.setdefault("Authorization", f"Bearer {self.token}")
        return requests.request(method, self.url + path, headers=headers, **kw)

    def log_text(self) -> str:
        try:
            return self.log_path.read_text(errors="replace")
        except OSError:
            return ""

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)


def start_server(base: Path, *, auth: bool = True, config: str = "", args: tuple[str, ...] = (),
                 min_free_mb: int = 1, startup_s: float = 60.0) -> ServerProc:
    """Start ``seapose serve --source sim`` on a free loopback port with its own config folder.

    ``config`` is extra TOML appended to the generated ``config.toml``.
    """
    config_dir = base / "config"
    rec_dir = base / "recordings"
    config_dir.mkdir(parents=True, exist_ok=True)
    rec_dir.mkdir(parents=True, exist_ok=True)
    port = free_port()
    (config_dir / "config.toml").write_text(
        f'[recording]\ndir = "{rec_dir}"\nmin_free_mb = {min_free_mb}\n\n' + config, encoding="utf-8")
    env = {k: v for k, v in os.environ.items() if not k.startswith("SEAPOSE_")}
    tmp_dir = base / "tmp"  # the server's temporary folder, so a test can see what it spools
    tmp_dir.mkdir(exist_ok=True)
    env.update({"SEAPOSE_CONFIG_DIR": str(config_dir), "PYTHONPATH": str(ROOT), "PYTHONUNBUFFERED": "1",
                "TMPDIR": str(tmp_dir)})
    cmd = [sys.executable, "-m", "app", "serve", "--source", "sim", "--host", LOOPBACK, "--port", str(port),
           "--viser-port", "0", *(() if auth else ("--no-auth",)), *args]
    log_path = base / "server.log"
    log_fh = open(log_path, "wb")  # noqa: SIM115 - the child writes to it until it ends
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=log_fh, stderr=subprocess.STDOUT)
    log_fh.close()
    srv = ServerProc(f"http://{LOOPBACK}:{port}", port, None, config_dir, rec_dir, proc, log_path, tmp_dir)
    t_end = time.monotonic() + startup_s
    while time.monotonic() < t_end:
        if proc.poll() is not None:
            raise RuntimeError(f"server exited with {proc.returncode}:\n{srv.log_text()[-3000:]}")
        try:
            if requests.get(srv.url + "/api/v1/pose", timeout=1).status_code == 200:
                break
        except requests.RequestException:
            pass
        time.sleep(0.2)
    else:
        srv.stop()
        raise RuntimeError(f"server not up within {startup_s} s:\n{srv.log_text()[-3000:]}")
    if auth:
        srv.token = (config_dir / "api_token").read_text(encoding="utf-8").strip()
    return srv


def connect(port: int, source: str = ATTACKER, timeout: float = 5.0) -> socket.socket:
    """A TCP connection to the server's port from ``source`` (a loopback address)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.settimeout(timeout)
    s.bind((source, 0))
    s.connect((LOOPBACK, port))
    return s


def closed_by_server(s: socket.socket) -> bool:
    """True if the server has closed ``s`` (EOF or reset; any answer it sent first is read and
    dropped), without blocking."""
    s.setblocking(False)
    try:
        while True:
            data = s.recv(65536)
            if not data:
                return True
    except BlockingIOError:
        return False
    except OSError:
        return True
    finally:
        s.setblocking(True)


def dir_bytes(path: Path) -> int:
    """Bytes of every file under ``path``."""
    total = 0
    for root, _dirs, files in os.walk(path):
        for f in files:
            try:
                total += os.lstat(os.path.join(root, f)).st_size
            except OSError:
                pass
    return total


def percentile(values: list[float], q: float) -> float:
    v = sorted(values)
    if not v:
        return float("nan")
    i = min(len(v) - 1, max(0, int(round(q / 100.0 * (len(v) - 1)))))
    return v[i]
