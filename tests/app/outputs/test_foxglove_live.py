"""The Foxglove live output, read by a plain ``websockets`` client speaking foxglove.websocket.v1:
the recordings' channels advertised with their schemas, decodable pose and image messages,
images only once a client subscribed, and the health line."""

from __future__ import annotations

import base64
import json
import struct
import time

import numpy as np
import pytest

from app.compose import foxglove_output
from app.config import load_config
from app.outputs.base import OutputContext
from core.geometry import Pose, exp_so3
from core.samples import Frame
from drivers.recording import format as rf
from fusion.pipeline import FrameResult

pytest.importorskip("foxglove")
ws_client = pytest.importorskip("websockets.sync.client")

SUBPROTOCOL = "foxglove.sdk.v1"  # foxglove-sdk 0.30 speaks this successor of foxglove.websocket.v1


def _result(t_ns: int, T: Pose) -> FrameResult:
    return FrameResult(t_ns=t_ns, seq=0, detections=[], tag_pose=None, update=None, fused_T_world_cam=T,
                       imu_only_T_world_cam=None, truth=None, detect_ms=0.0, pose_ms=0.0, update_ms=0.0,
                       fused_state="tracking", fused_cov_position=np.eye(3) * 1e-4)


def _wait(cond, timeout: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.02)
    return cond()


class Client:
    """foxglove.websocket.v1 over a plain websocket: advertisements, subscriptions, message data."""

    def __init__(self, port: int):
        self.ws = ws_client.connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL], open_timeout=10)
        self.channels: dict[str, dict] = {}
        self.subs: dict[int, str] = {}
        self.data: dict[str, list[tuple[int, bytes]]] = {}

    def pump(self, until, timeout: float = 10.0) -> None:
        deadline = time.monotonic() + timeout
        while not until() and time.monotonic() < deadline:
            try:
                msg = self.ws.recv(timeout=0.1)
            except TimeoutError:
                continue
            if isinstance(msg, str):
                doc = json.loads(msg)
                if doc.get("op") == "advertise":
                    self.channels.update({c["topic"]: c for c in doc["channels"]})
            elif msg[0] == 0x01:  # message data: opcode, u32 subscription id, u64 log time, payload
                sub, t_ns = struct.unpack_from("<IQ", msg, 1)
                self.data.setdefault(self.subs[sub], []).append((t_ns, bytes(msg[13:])))

    def subscribe(self, *topics: str) -> None:
        subs = []
        for topic in topics:
            sid = len(self.subs) + 1
            self.subs[sid] = topic
            subs.append({"id": sid, "channelId": self.channels[topic]["id"]})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def close(self) -> None:
        self.ws.close()


def test_a_foxglove_client_receives_decodable_pose_and_image_messages(port):
    from calibration_store.schema import Calibration, TagMap

    tagmap = TagMap.from_dict({"schema": "seapose.tagmap/1", "family": "tag36h11", "tags": [
        {"id": k, "size": 0.124, "position": [k * 0.5, 0.0, 0.0], "orientation_wxyz": [1, 0, 0, 0]}
        for k in range(3)]})
    cfg = load_config(env={}, overrides={"server.host": "127.0.0.1"})
    out = foxglove_output(cfg, port=port)
    assert out.port == port
    out.start(OutputContext(Calibration(), tagmap, lambda: None))
    client = Client(port)
    try:
        client.pump(lambda: {rf.TOPIC_ESTIMATE, rf.TOPIC_IMAGE, rf.TOPIC_IMU} <= set(client.channels))
        ch = client.channels[rf.TOPIC_IMAGE]
        assert (ch["encoding"], ch["schemaName"]) == ("protobuf", "foxglove.CompressedImage")
        assert base64.b64decode(ch["schema"]) == rf.CHANNELS[rf.TOPIC_IMAGE].schema_data()
        assert set(rf.CHANNELS) <= set(client.channels)  # the recordings' channels, all of them

        rng = np.random.default_rng(0)
        image = rng.integers(0, 255, (48, 64), dtype=np.uint8)
        T = Pose(exp_so3(np.array([0.1, -0.2, 0.3])), np.array([0.5, -1.0, -2.0]))
        out.on_frame(Frame(1_000_000_000, image, seq=1), _result(1_000_000_000, T))  # nobody subscribed
        assert _wait(lambda: out.health()["counts"].get(rf.TOPIC_ESTIMATE, 0) == 1)
        assert rf.TOPIC_IMAGE not in out.health()["counts"]  # not even compressed

        client.subscribe(rf.TOPIC_ESTIMATE, rf.TOPIC_IMAGE, rf.TOPIC_TAGMAP)
        assert _wait(lambda: out.subscribed(rf.TOPIC_IMAGE) and out.subscribed(rf.TOPIC_ESTIMATE))
        for k in range(2, 5):
            out.on_frame(Frame(k * 1_000_000_000, image, seq=k), _result(k * 1_000_000_000, T))
        client.pump(lambda: len(client.data.get(rf.TOPIC_IMAGE, [])) >= 3
                    and len(client.data.get(rf.TOPIC_ESTIMATE, [])) >= 3 and client.data.get(rf.TOPIC_TAGMAP))
        health = out.health()
    finally:
        client.close()
        out.close()

    t_ns, payload = client.data[rf.TOPIC_ESTIMATE][0]
    t_pose, pose, frame_id = rf.decode_pose(payload)
    assert t_ns == t_pose == 2_000_000_000 and frame_id == "world"
    assert np.allclose(pose.t, T.t) and np.allclose(pose.R, T.R, atol=1e-9)
    t_img, data = rf.decode_image(client.data[rf.TOPIC_IMAGE][0][1])
    assert t_img == 2_000_000_000 and rf.image_format(data) == "jpeg"
    assert rf.decode_pixels(data).shape == image.shape
    doc = json.loads(client.data[rf.TOPIC_TAGMAP][0][1])
    assert doc["schema"] == "seapose.tagmap/1" and [t["id"] for t in doc["tags"]] == [0, 1, 2]
    assert health["counts"][rf.TOPIC_IMAGE] == 3 and health["errors"] == 0
    assert health["clients"] == 1 and health["subscriptions"] == 3 and health["port"] == port
    assert health["rate_hz"] > 0


def test_a_port_in_use_is_refused_clearly_when_asked_and_shown_in_health_otherwise(port):
    cfg = load_config(env={}, overrides={"server.host": "127.0.0.1"})
    first = foxglove_output(cfg, port=port)
    try:
        with pytest.raises(OSError, match=str(port)):
            foxglove_output(cfg, port=port, strict=True)
        second = foxglove_output(cfg, port=port)  # kept, failing: its health line says why
        from calibration_store.schema import Calibration, TagMap

        second.start(OutputContext(Calibration(), TagMap(), lambda: None))
        assert _wait(lambda: second.health()["state"] == "error")
        h = second.health()
        second.close()
        assert h["errors"] == 1 and str(port) in h["last_error"]
    finally:
        first.close()
    assert foxglove_output(load_config(env={})) is None  # off unless enabled


def test_the_server_runtime_shows_both_outputs_health_lines(sim_rig, port):
    """The runtime of ``seapose serve`` feeds both; ``/api/v1/status``'s ``outputs`` has their lines."""
    import socket as socket_mod

    from app.compose import build_runtime, mavlink_output
    from app.config import Config

    rx = socket_mod.socket(socket_mod.AF_INET, socket_mod.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    try:
        cfg = load_config(env={}, overrides={"server.host": "127.0.0.1",
                                             "outputs.mavlink.url": f"udpout:127.0.0.1:{rx.getsockname()[1]}",
                                             "outputs.foxglove.enabled": True, "outputs.foxglove.port": port})
        rt = build_runtime(Config(), sim_rig(duration_s=1.0))
        rt.add_output(mavlink_output(cfg))
        rt.add_output(foxglove_output(cfg))
        rt.start()
        assert _wait(lambda: rt.status()["state"] == "ended", timeout=120)
        lines = rt.status()["outputs"]
        rt.stop()
    finally:
        rx.close()
    mav, fox = lines["mavlink"], lines["foxglove"]
    assert mav["state"] == "running" and mav["errors"] == 0 and mav["counts"]["sent"] >= 20
    assert "rate_hz" in mav and mav["counts"]["heartbeat"] >= 1
    assert fox["state"] == "running" and fox["errors"] == 0 and fox["port"] == port
    assert fox["counts"][rf.TOPIC_ESTIMATE] >= 20 and rf.TOPIC_IMAGE not in fox["counts"]  # no client
