"""Issue 15, cases 3, 6 and 10 against a real server: parallel starts, a dangling symlink, listing cost."""

from __future__ import annotations

import os
import shutil
import threading
import time
from pathlib import Path

import pytest
import requests
from robust_server import percentile

pytestmark = pytest.mark.slow


def _open_mcaps(pid: int) -> list[str]:
    fd_dir = Path(f"/proc/{pid}/fd")
    out = []
    for fd in os.listdir(fd_dir):
        try:
            target = os.readlink(fd_dir / fd)
        except OSError:
            continue
        if target.endswith(".mcap"):
            out.append(target)
    return out


def _mcaps(folder: Path) -> list[str]:
    return sorted(n for n in os.listdir(folder) if n.endswith(".mcap"))


def test_parallel_starts_make_exactly_one_recorder(server):
    """Case 3: 10 parallel starts (distinct names, then one name twice): one 201, the rest 409,
    one file, one open file in the server; stopping leaves a complete recording."""
    barrier = threading.Barrier(10)
    codes: list[int] = []

    def start(i: int) -> None:
        barrier.wait()
        r = server.request("POST", "/api/v1/recordings", json={"name": f"race{i}"})
        codes.append(r.status_code)

    threads = [threading.Thread(target=start, args=(i,)) for i in range(10)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(30)
    files = _mcaps(server.recordings_dir)
    open_files = _open_mcaps(server.proc.pid) if Path("/proc").is_dir() else None
    time.sleep(1.5)
    stop = server.request("DELETE", "/api/v1/recordings/current")
    print(f"\n10 parallel starts: answers {sorted(codes)}; files {files}; server holds {open_files} open")
    assert sorted(codes) == [201] + [409] * 9
    assert len(files) == 1
    if open_files is not None:
        assert len(open_files) == 1
    assert stop.status_code == 200 and stop.json()["state"] == "stopped"
    if open_files is not None:
        assert _open_mcaps(server.proc.pid) == []

    # the same name twice at once: one records, the other is refused; nothing is truncated
    barrier2 = threading.Barrier(2)
    same: list[int] = []

    def start_same() -> None:
        barrier2.wait()
        same.append(server.request("POST", "/api/v1/recordings", json={"name": "twin"}).status_code)

    pair = [threading.Thread(target=start_same) for _ in range(2)]
    for t in pair:
        t.start()
    for t in pair:
        t.join(30)
    time.sleep(1.0)
    assert server.request("DELETE", "/api/v1/recordings/current").status_code == 200
    assert sorted(same) == [201, 409]
    listing = {i["name"]: i for i in server.get("/api/v1/recordings").json()["recordings"]}
    assert listing["twin.mcap"]["complete"] is True and listing["twin.mcap"]["error"] is None
    assert not any(i["error"] for i in listing.values()), listing


def test_a_dangling_symlink_does_not_redirect_the_write(server, tmp_path):
    """Case 10: ``evil.mcap`` -> a path outside the folder that does not exist: refused, nothing created."""
    outside = tmp_path / "outside" / "target.mcap"
    outside.parent.mkdir()
    link = server.recordings_dir / "evil.mcap"
    link.symlink_to(outside)
    try:
        r = server.request("POST", "/api/v1/recordings", json={"name": "evil"})
        r2 = server.request("POST", "/api/v1/recordings", json={"name": "evil.mcap"})
        listing = server.get("/api/v1/recordings").json()["recordings"]
        print(f"\ndangling symlink: {r.status_code} {r.json()['error']!r}; target exists: {outside.exists()}")
        assert r.status_code == 409 and r2.status_code == 409
        assert not outside.exists() and not os.listdir(outside.parent)
        assert server.get("/api/v1/recordings/current").json()["recording"] is None
        assert "evil.mcap" not in {i["name"] for i in listing}  # a link is not listed (nor read)
        assert server.get("/api/v1/recordings/evil.mcap").status_code == 404
    finally:
        link.unlink()


def _cut_short_copy(src: Path, dst: Path, size: int) -> None:
    """``dst``: ``src``'s records repeated to ``size`` bytes, with no summary or footer, as a
    recording cut short by a power loss (reading it means indexing all of it)."""
    data = src.read_bytes()
    # the file ends in the footer record (opcode, length, summary_start, ...: 29 B) and the magic (8 B)
    footer = data[-8 - 29:-8]
    assert footer[0] == 0x02, "not a finished MCAP file"
    summary_start = int.from_bytes(footer[9:17], "little") or len(data) - 8 - 29
    body_end = summary_start - 13  # the DataEnd record (opcode, length, crc: 1 + 8 + 4 B) before it
    head_len = 8  # magic
    # header record: opcode (1) + length (8) + content
    head_len += 9 + int.from_bytes(data[9:17], "little")
    head, body = data[:head_len], data[head_len:body_end]
    with open(dst, "wb") as out:
        out.write(head)
        written = len(head)
        while written < size:
            out.write(body)
            written += len(body)


def test_listing_cost_is_flat_in_the_number_of_cut_short_files(server, tmp_path):
    """Case 6: listing time with 1 and with 20 cut-short 50 MB recordings (within 2x, or 0.1 s on
    a busy host; they are being described in the background meanwhile: the listing never reads
    one, see tests/app/test_recording_index.py), and /pose while 8 clients list in a loop."""
    assert server.request("POST", "/api/v1/recordings", json={"name": "seed"}).status_code == 201
    time.sleep(2.0)
    assert server.request("DELETE", "/api/v1/recordings/current").status_code == 200
    src = tmp_path / "seed.mcap"
    shutil.move(server.recordings_dir / "seed.mcap", src)
    for n in _mcaps(server.recordings_dir):  # the other tests' files
        (server.recordings_dir / n).unlink()
    big = tmp_path / "cut.mcap"
    _cut_short_copy(src, big, 50 * 1024 * 1024)
    src.unlink()
    # hard links: 20 distinct 50 MB recordings for the server, 50 MB on this machine's disk
    os.link(big, server.recordings_dir / "dive00.mcap")

    def timed_listing() -> float:
        t0 = time.monotonic()
        r = server.get("/api/v1/recordings", timeout=30)
        assert r.status_code == 200
        return time.monotonic() - t0

    # the file is described once, in the background, by a niced child: the listing does not wait
    # for it (on a loaded host that child may get little CPU), it lists the file as pending
    items = server.get("/api/v1/recordings").json()["recordings"]
    assert [i["name"] for i in items] == ["dive00.mcap"] and items[0]["bytes"] >= 50e6
    t1 = percentile([timed_listing() for _ in range(10)], 50)
    for i in range(1, 20):
        os.link(big, server.recordings_dir / f"dive{i:02d}.mcap")
    t20 = percentile([timed_listing() for _ in range(10)], 50)

    stop = threading.Event()
    lat: list[float] = []

    def lister() -> None:
        while not stop.is_set():
            requests.get(server.url + "/api/v1/recordings", timeout=30)

    listers = [threading.Thread(target=lister, daemon=True) for _ in range(8)]
    for t in listers:
        t.start()
    t_end = time.monotonic() + 5.0
    while time.monotonic() < t_end:
        t0 = time.monotonic()
        assert requests.get(server.url + "/api/v1/pose", timeout=30).status_code == 200
        lat.append(time.monotonic() - t0)
        time.sleep(0.05)
    stop.set()
    for t in listers:
        t.join(30)
    p95 = percentile(lat, 95)
    described = sum(not i["pending"] for i in server.get("/api/v1/recordings").json()["recordings"])
    print(f"\n({described} of the 20 described so far) listing, median of 10: {t1 * 1000:.1f} ms with 1 "
          f"cut-short 50 MB file, "
          f"{t20 * 1000:.1f} ms with 20; /pose p95 {p95 * 1000:.0f} ms ({len(lat)} calls) during 8 "
          "parallel listings")
    assert t20 <= max(2.0 * t1, t1 + 0.1)
    assert p95 <= 2.0  # it was 6-9 s when each listing read every file
