"""`seapose client` against a real server (waitress) running over a replayed recording."""

from __future__ import annotations

import json
import socket
import threading
import time
from pathlib import Path

import pytest

from app.cli import main

TOKEN = "test-token-0123456789abcdef"


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _source_recording(path: Path) -> None:
    """A 3 s simulated dive (tags in view, so the filter publishes poses)."""
    from app.commands.simulate import record_sim
    from drivers.sim.rig import SimRig

    # light on CPU: the server replays it live
    record_sim(SimRig("tank", seed=0, duration_s=3.0, fps=10.0), path, image_format="png", min_free_bytes=0)


@pytest.fixture(scope="module")
def server(tmp_path_factory, make_app):
    from app.compose import build_runtime
    from app.config import Config
    from app.server import create_wsgi_server
    from drivers.recording.replay import ReplayRig

    root = tmp_path_factory.mktemp("client")
    src = root / "source.mcap"
    _source_recording(src)
    data = root / "data"
    data.mkdir()
    rt = build_runtime(Config(), ReplayRig(src, speed=1.0, loop=True))
    rt.start()
    app = make_app(rt, config_dir=root / "cfg", data_dir=data, token=TOKEN, TESTING=False)
    port = _port()
    srv = create_wsgi_server(app, "127.0.0.1", port)
    th = threading.Thread(target=srv.run, daemon=True)
    th.start()
    url = f"http://127.0.0.1:{port}"
    yield url, root, data
    srv.close()
    rt.stop()


def _run(capsys, *argv, token: str | None = None, monkeypatch=None) -> tuple[int, list]:
    args = ["client", "--url", argv[0]]
    if token is not None:
        args += ["--token", token]
    code = main(args + list(argv[1:]))
    out = capsys.readouterr().out
    return code, [json.loads(line) for line in out.splitlines() if line.strip()]


def test_status_and_pose(server, capsys):
    url, _, _ = server
    code, out = _run(capsys, url, "status")
    assert code == 0 and out[0]["source"]["kind"] == "replay"
    code, out = _run(capsys, url, "pose")
    assert code == 0 and out[0]["frame"] == "world"


def test_record_start_stop_list_download(server, capsys, tmp_path, monkeypatch):
    from drivers.recording.replay import ReplayRig

    url, _, data = server
    assert _run(capsys, url, "record", "start", "--name", "dive1")[0] == 4  # no token
    assert _run(capsys, url, "record", "start", "--name", "dive1", token="wrong-token-xxxxxxxx")[0] == 4
    monkeypatch.setenv("SEAPOSE_TOKEN", TOKEN)
    code, out = _run(capsys, url, "record", "start", "--name", "dive1")
    assert code == 0 and out[0]["state"] == "recording" and out[0]["name"] == "dive1.mcap"
    assert _run(capsys, url, "record", "start", "--name", "dive2")[0] == 1  # one at a time: 409
    time.sleep(1.5)
    code, out = _run(capsys, url, "record", "list")
    assert code == 0 and [r["name"] for r in out[0]["recordings"]] == ["dive1.mcap"]
    assert out[0]["recordings"][0]["recording"] is True
    code, out = _run(capsys, url, "record", "stop")
    assert code == 0 and out[0]["state"] == "stopped" and out[0]["messages"]["/imu"] > 50
    assert _run(capsys, url, "record", "stop")[0] == 1  # nothing running: 409
    code, out = _run(capsys, url, "record", "list")
    item = out[0]["recordings"][0]
    assert item["complete"] and item["channels"]["/imu"] > 50 and item["duration_s"] > 0.5
    dest = tmp_path / "got.mcap"
    code, out = _run(capsys, url, "record", "download", "dive1.mcap", "--out", str(dest))
    assert code == 0 and out[0]["bytes"] == (data / "dive1.mcap").stat().st_size == dest.stat().st_size
    rig = ReplayRig(dest)
    assert rig.recording.count("/imu") > 50 and rig.recording.count("/camera/image") > 10
    src_tags = ReplayRig(Path(server[1]) / "source.mcap").tagmap.tags
    assert [(t.id, t.size) for t in rig.tagmap.tags] == [(t.id, t.size) for t in src_tags]
    assert _run(capsys, url, "record", "download", "nope.mcap", "--out", str(tmp_path / "n"))[0] == 1
    assert not (tmp_path / "n").exists()


def test_pose_follow_from_the_server(server, capsys):
    url, _, _ = server
    code, out = _run(capsys, url, "pose", "--follow", "--count", "2")
    assert code == 0 and len(out) == 2 and all("fused" in o and "tag" in o for o in out)


def test_calibration_save_and_load(server, capsys, tmp_path):
    url, _, _ = server
    f = tmp_path / "calibration.json"
    code, out = _run(capsys, url, "calibration", "save", str(f))
    assert code == 0
    doc = json.loads(f.read_text())
    assert doc["schema"] == "seapose.calibration/1"
    original = tmp_path / "original.json"
    original.write_text(f.read_text())
    doc["camera"]["K"][0][0] = 777.0
    f.write_text(json.dumps(doc))
    assert _run(capsys, url, "calibration", "load", str(f))[0] == 4  # no token
    code, _ = _run(capsys, url, "calibration", "load", str(f), token=TOKEN)
    assert code == 0
    f2 = tmp_path / "again.json"
    assert _run(capsys, url, "calibration", "save", str(f2))[0] == 0
    assert json.loads(f2.read_text())["camera"]["K"][0][0] == 777.0
    bad = tmp_path / "bad.json"
    bad.write_text('{"schema": "seapose.calibration/1", "camera": {"K": [[0, 0, 1], [0, 1, 1], [0, 0, 1]]}}')
    assert _run(capsys, url, "calibration", "load", str(bad), token=TOKEN)[0] == 1  # 400, names the field
    assert _run(capsys, url, "calibration", "load", str(tmp_path / "missing.json"), token=TOKEN)[0] == 2
    assert _run(capsys, url, "calibration", "load", str(original), token=TOKEN)[0] == 0  # put it back


def test_tagmap_get_and_put(server, capsys, tmp_path):
    url, _, _ = server
    code, out = _run(capsys, url, "tagmap", "get")
    assert code == 0
    tm = out[0]["tagmap"]
    tm["tags"][0]["size"] = 0.2
    f = tmp_path / "tagmap.json"
    f.write_text(json.dumps(tm))
    assert _run(capsys, url, "tagmap", "put", str(f), token=TOKEN)[0] == 0
    assert _run(capsys, url, "tagmap", "get")[1][0]["tagmap"]["tags"][0]["size"] == 0.2


def test_server_down_is_exit_3(capsys):
    code, _ = _run(capsys, f"http://127.0.0.1:{_port()}", "status")
    assert code == 3
    assert main(["client", "--url", "not a url", "status"]) == 2


def test_pose_follow_parses_server_sent_events(capsys):
    import http.server

    class Sse(http.server.BaseHTTPRequestHandler):
        def do_GET(self):  # noqa: N802 - http.server's name
            assert self.path == "/api/v1/stream?events=pose"
            self.send_response(200)
            self.send_header("Content-Type", "text/event-stream")
            self.end_headers()
            self.wfile.write(b"retry: 2000\n\n: keepalive\n\n")
            for k in range(3):
                self.wfile.write(b"event: status\ndata: {\"state\": \"running\"}\n\n")
                self.wfile.write(f"event: pose\nid: {k}\ndata: {{\"k\": {k},\n".encode())
                self.wfile.write(b"data: \"fused\": null}\n\n")
            self.wfile.flush()

        def log_message(self, *a):
            pass

    srv = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Sse)
    th = threading.Thread(target=srv.serve_forever, daemon=True)
    th.start()
    url = f"http://127.0.0.1:{srv.server_address[1]}"
    try:
        code, out = _run(capsys, url, "pose", "--follow", "--count", "2")
        assert code == 0 and out == [{"k": 0, "fused": None}, {"k": 1, "fused": None}]
        code, out = _run(capsys, url, "pose", "--follow")
        assert code == 1 and [o["k"] for o in out] == [0, 1, 2]  # then the server hung up
    finally:
        srv.shutdown()
