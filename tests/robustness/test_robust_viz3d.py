"""Issue 15, case 9: an anonymous websocket client on the 3D view's port changes only its own view."""

from __future__ import annotations

import threading
import time

import msgspec
import pytest
import zstandard
from robust_server import LOOPBACK

pytestmark = pytest.mark.slow


class ViserClient:
    """A bare websocket client speaking viser's wire format (what any script on the LAN can do)."""

    def __init__(self, port: int):
        import viser
        from websockets.sync.client import connect

        self.ws = connect(f"ws://{LOOPBACK}:{port}", subprotocols=[f"viser-v{viser.__version__}"],
                          max_size=64 * 1024 * 1024, open_timeout=20)
        self.messages: list[tuple[float, dict]] = []
        self._lock = threading.Lock()
        self._dctx = zstandard.ZstdDecompressor()
        self.error: Exception | None = None
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()
        # viser counts a client as connected (and builds its controls) at its first camera message
        self._send({"type": "ViewerCameraMessage", "wxyz": (1.0, 0.0, 0.0, 0.0), "position": (0.0, 0.0, 3.0),
                    "fov": 1.0, "near": 0.01, "far": 100.0, "image_height": 480, "image_width": 640,
                    "look_at": (0.0, 0.0, 0.0), "up_direction": (0.0, 0.0, 1.0)})

    def _read(self) -> None:
        try:
            for raw in self.ws:
                size = int.from_bytes(raw[0:8], "little")
                clen = int.from_bytes(raw[8:16], "little")
                inner = msgspec.msgpack.decode(self._dctx.decompress(raw[16:16 + clen], max_output_size=size))
                now = time.monotonic()
                with self._lock:
                    self.messages.extend((now, m) for m in inner["messages"])
        except Exception as exc:  # noqa: BLE001 - the connection closed
            self.error = exc
            return

    def since(self, t0: float) -> list[dict]:
        with self._lock:
            return [m for t, m in self.messages if t >= t0]

    def gui_uuid(self, label: str, kind: str, timeout: float = 20.0) -> str:
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end:
            for m in self.since(0.0):
                if m.get("type") == kind and m.get("props", {}).get("label") == label:
                    return m["uuid"]
            time.sleep(0.1)
        raise AssertionError(f"no {kind} {label!r} received")

    def _send(self, message: dict) -> None:
        self.ws.send(msgspec.msgpack.encode(message))

    def send_update(self, uuid: str, **updates) -> None:
        self._send({"type": "GuiUpdateMessage", "uuid": uuid, "updates": updates})

    def close(self) -> None:
        self.ws.close()


def _viser_port(srv) -> int:
    info = srv.get("/api/v1/info").json()
    port = info.get("viser_port") or info.get("viz3d", {}).get("port")
    assert port, f"no viser port in /api/v1/info: {info}"
    return int(port)


def _hidden(messages: list[dict], name: str) -> bool:
    return any(m.get("type") == "SetSceneNodeVisibilityMessage" and m.get("name") == name
               and m.get("visible") is False for m in messages)


def test_a_websocket_client_cannot_change_another_viewer(server):
    port = _viser_port(server)
    a, b = ViserClient(port), ViserClient(port)
    try:
        cam_a = a.gui_uuid("Camera frustum", "GuiCheckboxMessage")
        cam_b = b.gui_uuid("Camera frustum", "GuiCheckboxMessage")
        fused_a = a.gui_uuid("Fused trajectory", "GuiCheckboxMessage")
        fused_b = b.gui_uuid("Fused trajectory", "GuiCheckboxMessage")
        clear_a = a.gui_uuid("Clear trajectories", "GuiButtonMessage")
        clear_b = b.gui_uuid("Clear trajectories", "GuiButtonMessage")
        assert len({cam_a, cam_b}) == 2 and len({clear_a, clear_b}) == 2  # per-viewer controls
        # both views are live (the camera moves) before A acts
        t_end = time.monotonic() + 30.0
        while time.monotonic() < t_end:
            t_live = time.monotonic() - 1.0
            # the camera (its parent frame, at the IMU) moves (a pose exists: the ground truth alone
            # is not enough, or the frustum is still hidden for want of a pose and A's "off" changes
            # nothing)
            if all(any(m.get("type") == "SetPositionMessage" and m.get("name") == "/rig"
                       for m in c.since(t_live)) for c in (a, b)):
                break
            time.sleep(0.2)
        else:
            raise AssertionError("no live 3D updates within 30 s")
        t0 = time.monotonic()
        # A: its own controls, then B's ids (a client that learnt them): turn off, clear
        a.send_update(cam_a, value=False)
        a.send_update(fused_a, value=False)
        a.send_update(clear_a, value=True)
        for u in (cam_b, fused_b):
            a.send_update(u, value=False)
        a.send_update(clear_b, value=True)
        time.sleep(3.0)
        got_a, got_b = a.since(t0), b.since(t0)
    finally:
        a.close()
        b.close()
    print(f"\n3D view: A sent 6 control updates; A then got {len(got_a)} messages, B {len(got_b)}; "
          f"A's camera hidden: {_hidden(got_a, '/rig/camera')}, B's: {_hidden(got_b, '/rig/camera')}")
    assert _hidden(got_a, "/rig/camera")  # A's own view changed...
    assert not _hidden(got_b, "/rig/camera")  # ...B's did not
    assert not _hidden(got_b, "/traj/fused")
    assert not any(m.get("type") == "RemoveSceneNodeMessage" and str(m.get("name", "")).startswith("/traj")
                   for m in got_b)
    assert not any(m.get("type") == "GuiUpdateMessage" and m.get("uuid") in (cam_b, fused_b) for m in got_b)
    # and B still gets its live updates
    assert any(m.get("type") in ("SetPositionMessage", "SetOrientationMessage", "SceneNodeUpdateMessage")
               or "position" in m for m in got_b), sorted({m.get("type") for m in got_b})
