"""Issue 15, cases 1, 2 and 7 against a real server: big bodies, slowloris, clients that never read."""

from __future__ import annotations

import os
import socket
import threading
import time
from pathlib import Path

import pytest
import requests
from robust_server import ATTACKER, LOOPBACK, closed_by_server, connect, percentile, start_server

pytestmark = pytest.mark.slow

# A low global cap, so that 300 slow clients from ten addresses reach it and the eviction has to
# work (the per-client cap stays at its default, 48), and a 5 s write timeout (default 10 s) to
# keep the stream test short.
CONFIG = "[server]\nmax_connections = 120\nwrite_timeout_s = 5.0\n"


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    srv = start_server(tmp_path_factory.mktemp("robust-conn"), config=CONFIG)
    yield srv
    srv.stop()


def _spooled_bytes(pid: int, tmp_dir: Path) -> int:
    """Bytes of the files (deleted ones too: waitress spools to unlinked temp files) the server
    holds open in its temporary folder."""
    total = 0
    fd_dir = Path(f"/proc/{pid}/fd")
    try:
        fds = os.listdir(fd_dir)
    except OSError:
        return 0
    for fd in fds:
        try:
            target = os.readlink(fd_dir / fd)
            if target.startswith(str(tmp_dir)):
                total += os.stat(fd_dir / fd).st_size
        except OSError:
            continue
    return total


def _pose_latencies(server, stop: threading.Event, out: list[float], errors: list[str]) -> None:
    with requests.Session() as s:
        while not stop.is_set():
            t0 = time.monotonic()
            try:
                r = s.get(server.url + "/api/v1/pose", timeout=10)
                if r.status_code != 200:
                    errors.append(f"status {r.status_code}")
            except requests.RequestException as exc:
                errors.append(type(exc).__name__)
            out.append(time.monotonic() - t0)
            stop.wait(0.05)


def test_big_bodies_are_refused_before_they_are_stored(server):
    """Case 1: 20 unauthenticated 100 MB PUTs: 413 at the header, nothing spooled to disk."""
    if not Path(f"/proc/{server.proc.pid}/fd").is_dir():
        pytest.skip("needs /proc to see the server's temporary files")
    size = 100 * 1024 * 1024
    chunk = b"x" * 65536
    results, accepted, spooled = [], [], [0]
    stop = threading.Event()

    def watch():
        while not stop.is_set():
            spooled[0] = max(spooled[0], _spooled_bytes(server.proc.pid, server.tmp_dir))
            stop.wait(0.05)

    def one(i: int):
        s = connect(server.port, timeout=10)
        head = (f"PUT /api/v1/calibration HTTP/1.1\r\nHost: {LOOPBACK}:{server.port}\r\n"
                f"Content-Type: application/json\r\nContent-Length: {size}\r\n\r\n").encode()
        sent = 0
        try:
            s.sendall(head)
            while sent < size:
                sent += s.send(chunk)
        except OSError:
            pass  # the server closed the connection: what we want
        try:
            s.settimeout(5)
            answer = s.recv(4096)
        except OSError:
            answer = b""
        s.close()
        results.append(answer.split(b"\r\n", 1)[0])
        accepted.append(sent)

    w = threading.Thread(target=watch, daemon=True)
    w.start()
    threads = [threading.Thread(target=one, args=(i,), daemon=True) for i in range(20)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    stop.set()
    w.join(5)
    print(f"\n20 x 100 MB bodies: answers {sorted(set(results))}; client pushed at most "
          f"{max(accepted) / 1e6:.1f} MB into one socket before the close; server spooled at most "
          f"{spooled[0]} B")
    assert len(results) == 20
    # every one answered 413 before its body (or was reset with it still unsent)
    assert all(a in (b"HTTP/1.1 413 Request Entity Too Large", b"") for a in results), results
    assert results.count(b"HTTP/1.1 413 Request Entity Too Large") >= 10
    assert spooled[0] == 0
    assert max(accepted) < 20 * 1024 * 1024  # socket buffers at most, never the body
    assert server.get("/api/v1/calibration").status_code == 200

    # chunked: no length up front, cut at the limit (2 MB) instead of 100 MB
    s = connect(server.port, timeout=10)
    s.sendall((f"PUT /api/v1/calibration HTTP/1.1\r\nHost: {LOOPBACK}:{server.port}\r\n"
               "Content-Type: application/json\r\nTransfer-Encoding: chunked\r\n\r\n").encode())
    sent = 0
    try:
        while sent < size:
            s.sendall(b"10000\r\n" + chunk + b"\r\n")
            sent += len(chunk)
    except OSError:
        pass
    s.settimeout(5)
    try:
        answer = s.recv(4096)
    except OSError:
        answer = b""
    s.close()
    status_line = answer.split(b"\r\n", 1)[0]
    print(f"chunked 100 MB: cut after {sent / 1e6:.1f} MB sent, answer {status_line!r}")
    assert sent < 20 * 1024 * 1024
    assert answer == b"" or answer.startswith(b"HTTP/1.1 413")


def _trickle(sockets: list[socket.socket], stop: threading.Event, period_s: float,
             closed_after: dict[int, float], opened: dict[int, float]) -> None:
    """Send one header line on every open socket each ``period_s``; note when the server closes one."""
    n = 0
    while not stop.is_set():
        n += 1
        for s in sockets:
            fd = s.fileno()
            if fd < 0 or fd in closed_after:
                continue
            if closed_by_server(s):
                closed_after[fd] = time.monotonic() - opened[fd]
                continue
            try:
                s.send(f"X-Slow-{n}: {'a' * 10}\r\n".encode())
            except OSError:
                closed_after[fd] = time.monotonic() - opened[fd]
        stop.wait(period_s)


def test_slowloris_does_not_stall_rest(server):
    """Case 2: 300 clients (ten addresses) trickle headers, one line a second; REST stays fast and
    each trickler is cut at the header deadline."""
    sources = [f"127.0.0.{i}" for i in range(2, 12)]
    sockets: list[socket.socket] = []
    opened: dict[int, float] = {}
    refused = 0
    for i in range(300):
        try:
            s = connect(server.port, source=sources[i % len(sources)])
            s.send(b"GET /api/v1/pose HTTP/1.1\r\nHost: 127.0.0.1\r\n")
        except OSError:
            refused += 1
            continue
        sockets.append(s)
        opened[s.fileno()] = time.monotonic()
    stop, stop_rest = threading.Event(), threading.Event()
    closed_after: dict[int, float] = {}
    lat: list[float] = []
    errors: list[str] = []
    trickler = threading.Thread(target=_trickle, args=(sockets, stop, 1.0, closed_after, opened), daemon=True)
    rest = threading.Thread(target=_pose_latencies, args=(server, stop_rest, lat, errors), daemon=True)
    trickler.start()
    rest.start()
    time.sleep(8.0)  # REST is measured while all of them trickle...
    stop_rest.set()
    rest.join(20)
    t_end = time.monotonic() + 30.0  # ...then the trickling goes on until the server has cut them
    while len(closed_after) < len(sockets) and time.monotonic() < t_end:
        time.sleep(0.2)
    stop.set()
    trickler.join(20)
    for s in sockets:
        s.close()
    p95 = percentile(lat, 95)
    cut = sorted(closed_after.values())
    print(f"\nslowloris, 300 clients: REST {len(lat)} calls, p95 {p95 * 1000:.0f} ms, "
          f"max {max(lat) * 1000:.0f} ms, errors {len(errors)}; {len(cut)}/{len(sockets)} trickling sockets "
          f"cut by the server (median after {percentile(cut, 50):.1f} s, last {max(cut, default=0):.1f} s); "
          f"{refused} refused at connect")
    assert not errors, errors[:5]
    assert p95 <= 1.0, f"REST p95 {p95:.2f} s while 300 slow clients trickle"
    # header deadline 5 s (+1 s maintenance pass, +1 s trickle period), the rest is a loaded host
    assert len(cut) == len(sockets), f"only {len(cut)} of {len(sockets)} slow clients were cut"
    assert max(cut) <= 38.0


def test_trickled_headers_are_cut_at_the_deadline(server):
    """Case 2 (deadline): under every cap, a client sending one header line a second is cut once
    its header is 5 s old (``[server] header_timeout_s``), not before."""
    sockets = [connect(server.port, source=f"127.0.0.{20 + i}") for i in range(5)]
    opened = {}
    for s in sockets:
        s.send(b"GET /api/v1/pose HTTP/1.1\r\n")
        opened[s.fileno()] = time.monotonic()
    stop = threading.Event()
    closed_after: dict[int, float] = {}
    t = threading.Thread(target=_trickle, args=(sockets, stop, 1.0, closed_after, opened), daemon=True)
    t.start()
    t_end = time.monotonic() + 20.0
    while len(closed_after) < len(sockets) and time.monotonic() < t_end:
        time.sleep(0.2)
    stop.set()
    t.join(5)
    for s in sockets:
        s.close()
    print(f"\ntrickled headers cut after {sorted(round(v, 1) for v in closed_after.values())} s")
    assert len(closed_after) == len(sockets)
    assert min(closed_after.values()) >= 4.5  # the deadline, not the idle timeout or a cap
    assert max(closed_after.values()) <= 15.0


def test_one_address_cannot_take_every_connection(server):
    """Case 2 (cap): 300 idle connections from one address; the next ones are refused or evict
    that address's own idle ones, and a client elsewhere is served at once."""
    held = []
    for _ in range(300):
        try:
            held.append(connect(server.port, source=ATTACKER))
        except OSError:
            break
    # connections wait in the kernel's accept queue until the server takes them: give it time
    t_end = time.monotonic() + 30.0
    alive = len(held)
    while time.monotonic() < t_end:
        alive = sum(not closed_by_server(s) for s in held)
        if alive <= 48:
            break
        time.sleep(0.5)
    t0 = time.monotonic()
    r = requests.get(server.url + "/api/v1/pose", timeout=10)
    dt = time.monotonic() - t0
    for s in held:
        s.close()
    print(f"\n300 idle connections from one address: {alive} still open (cap 48); /pose from another "
          f"address in {dt * 1000:.0f} ms")
    assert r.status_code == 200
    assert alive <= 48
    assert dt < 5.0


def _open_non_readers(port: int, path: str, sources: list[str]) -> list[socket.socket]:
    out = []
    for src in sources:
        s = connect(port, source=src)
        s.sendall(f"GET {path} HTTP/1.1\r\nHost: {LOOPBACK}:{port}\r\n\r\n".encode())
        out.append(s)  # never read from
    return out


def _wait_stream(url: str, kind: str, deadline_s: float) -> tuple[float, int]:
    """Seconds until a new client gets ``url`` with data (200 and a first event/frame), and the 503s seen."""
    t0 = time.monotonic()
    refusals = 0
    while time.monotonic() - t0 < deadline_s:
        with requests.get(url, stream=True, timeout=10) as r:
            if r.status_code == 200:
                first = next(r.iter_content(4096), b"")
                if (kind == "sse" and b"retry:" in first) or (kind == "mjpeg" and first):
                    return time.monotonic() - t0, refusals
            elif r.status_code == 503:
                refusals += 1
            else:
                raise AssertionError(f"{url}: {r.status_code} {r.text[:200]}")
        time.sleep(0.5)
    return float("inf"), refusals


def test_non_reading_sockets_from_one_machine_leave_streams_free(server):
    """Case 7: 20 sockets from one address ask for the live stream and never read: they get at
    most half the 16 slots, so a new dashboard gets the stream at once."""
    sse = _open_non_readers(server.port, "/api/v1/stream", [ATTACKER] * 20)
    try:
        time.sleep(1.0)
        t_sse, refused = _wait_stream(server.url + "/api/v1/stream?max_s=2", "sse", 30.0)
    finally:
        for s in sse:
            s.close()
    print(f"\n20 non-reading SSE sockets from one address: a new client got the live stream after "
          f"{t_sse:.1f} s ({refused} x 503 before)")
    assert t_sse <= 10.0 and refused == 0


def test_non_reading_video_clients_are_cut_and_free_their_slots(server):
    """Case 7: 12 sockets from six addresses ask for the video and never read (every slot taken):
    each holder is cut once it has acknowledged nothing for the write timeout, and a new client
    gets the video."""
    sources = [f"127.0.0.{30 + i // 2}" for i in range(12)]
    video = _open_non_readers(server.port, "/api/v1/camera.mjpg", sources)
    try:
        time.sleep(1.0)
        t_mjpeg, refused = _wait_stream(server.url + "/api/v1/camera.mjpg?max_s=2", "mjpeg", 90.0)
        t0 = time.monotonic()
        closed = 0
        while time.monotonic() - t0 < 90.0:  # the 6 slot holders are cut (the refused stay idle)
            closed = sum(closed_by_server(s) for s in video)
            if closed >= 6:
                break
            time.sleep(0.5)
        r = requests.get(server.url + "/api/v1/pose", timeout=10)
    finally:
        for s in video:
            s.close()
    print(f"\n12 non-reading MJPEG sockets from 6 addresses: a new client got the video after "
          f"{t_mjpeg:.1f} s ({refused} x 503 before); {closed} of 12 closed by the server")
    assert r.status_code == 200
    assert refused >= 1  # the slots were all taken...
    assert t_mjpeg < 90.0  # ...and were freed by the write timeout
    assert closed >= 6
