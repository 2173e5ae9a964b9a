"""ReplayRig reads any recording that follows DESIGN.md's table, not only our writer's files."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.writer import CompressionType, Writer

from calibration_store.schema import Calibration
from core.samples import Frame, ImuSample
from drivers.recording import format as rf
from drivers.recording.replay import ReplayRig
from tests.drivers import replay_fixtures as fx


def _foreign(path: Path, *, chunked: bool, publish: bool, reverse_file_order: bool,
             camera_K=None, bad_imu_channel: bool = False):
    """A file written with the bare mcap Writer: other channel ids, an unknown channel, any order."""
    evs = fx.events(1.0, seed=3)
    w = Writer(str(path), compression=CompressionType.ZSTD, use_chunking=chunked, chunk_size=4096)
    w.start(profile="", library="someone-else")
    foo = w.register_channel("/foo/bar", "json", 0)  # unknown: ignored
    img_schema = w.register_schema("foxglove.CompressedImage", "protobuf",
                                   rf.CHANNELS[rf.TOPIC_IMAGE].schema_data())
    cam = w.register_schema("foxglove.CameraCalibration", "protobuf",
                            rf.CHANNELS[rf.TOPIC_CAMERA_CALIBRATION].schema_data())
    img = w.register_channel("/camera/image", "protobuf", img_schema)
    imu = w.register_channel("/imu", "cdr" if bad_imu_channel else "json", 0)  # no schema at all
    camc = w.register_channel("/camera/calibration", "protobuf", cam)
    docs = w.register_channel("/calibration", "json", 0)
    tags = w.register_channel("/tagmap", "json", 0)
    msgs = []
    arrival = 0
    for e in evs:
        arrival = max(arrival, e.t_ns)
        if isinstance(e, Frame):
            msgs.append((img, e.t_ns, arrival, rf.encode_image(e.t_ns, rf.encode_pixels(e.image, "png"))))
        else:
            msgs.append((imu, e.t_ns, arrival, json.dumps(e.to_record()).encode()))
        msgs.append((foo, e.t_ns, arrival, b'{"x": 1}'))
    if reverse_file_order:
        msgs.reverse()
    for cid, t, a, data in msgs:
        w.add_message(cid, log_time=t, publish_time=a if publish else 0, data=data)
    # calibration written last, intrinsics with every tenth frame: readers accept both
    cal = Calibration()
    if camera_K is not None:
        from dataclasses import replace

        cal_cam = replace(cal.camera, K=np.array(camera_K))
    else:
        cal_cam = cal.camera
    for t in range(0, 10**9, 10**8):
        w.add_message(camc, log_time=t, publish_time=t if publish else 0,
                      data=rf.encode_camera_calibration(t, cal_cam))
    w.add_message(docs, log_time=0, publish_time=0, data=json.dumps(cal.to_dict()).encode())
    w.add_message(tags, log_time=0, publish_time=0, data=json.dumps(fx.tagmap().to_dict()).encode())
    w.finish()
    return evs


@pytest.mark.parametrize("chunked", [True, False])
def test_arrival_order_from_publish_time_whatever_the_file_order(tmp_path, chunked):
    p = tmp_path / "f.mcap"
    evs = _foreign(p, chunked=chunked, publish=True, reverse_file_order=False)
    got = list(ReplayRig(p).events())
    assert [(type(e), e.t_ns) for e in got] == [(type(e), e.t_ns) for e in evs]


def test_reversed_file_without_publish_time_plays_in_sensor_time(tmp_path):
    p = tmp_path / "r.mcap"
    evs = _foreign(p, chunked=True, publish=False, reverse_file_order=True)
    got = list(ReplayRig(p).events())
    assert [e.t_ns for e in got] == sorted(e.t_ns for e in evs)
    assert sum(isinstance(e, Frame) for e in got) == sum(isinstance(e, Frame) for e in evs)
    frames = [e for e in got if isinstance(e, Frame)]
    assert [f.seq for f in frames] == list(range(len(frames)))  # no MCAP sequence: counted


def test_intrinsics_come_from_camera_calibration(tmp_path):
    p = tmp_path / "k.mcap"
    K = [[500.0, 0.0, 320.0], [0.0, 501.0, 240.0], [0.0, 0.0, 1.0]]
    _foreign(p, chunked=True, publish=True, reverse_file_order=False, camera_K=K)
    rig = ReplayRig(p)
    assert np.array_equal(rig.calibration.camera.K, np.array(K))
    assert not rig.has_ground_truth and rig.ground_truth(0) is None


def test_a_known_topic_with_the_wrong_encoding_is_ignored_with_a_warning(tmp_path):
    p = tmp_path / "b.mcap"
    _foreign(p, chunked=True, publish=True, reverse_file_order=False, bad_imu_channel=True)
    rig = ReplayRig(p)
    assert any("/imu" in w and "cdr" in w for w in rig.warnings)
    got = list(rig.events())
    assert got and all(isinstance(e, Frame) for e in got)


def test_missing_channels_are_named(tmp_path):
    p = tmp_path / "m.mcap"
    w = Writer(str(p))
    w.start()
    c = w.register_channel("/imu", "json", 0)
    w.add_message(c, log_time=1, publish_time=1, data=json.dumps(ImuSample(1, np.zeros(3), np.zeros(3))
                                                                 .to_record()).encode())
    w.finish()
    with pytest.raises(rf.RecordingError, match=r"no /calibration message; no /tagmap message.*/imu"):
        ReplayRig(p)


def test_speed_seek_loop_and_close(tmp_path):
    p = tmp_path / "s.mcap"
    evs = fx.events(1.0)
    fx.write(p, evs)
    # real time x10: a 1 s recording takes about 0.1 s
    t0 = time.monotonic()
    n = sum(1 for _ in ReplayRig(p, speed=10.0).events())
    assert n == len(evs) and time.monotonic() - t0 >= 0.09
    # seek: the next event is the first arriving at or after t
    rig = ReplayRig(p)
    it = rig.events()
    next(it)
    rig.seek(500_000_000)
    e = next(it)
    assert e.t_ns >= 500_000_000 - fx.LATENCY_NS
    rest = list(it)
    assert len(rest) < len(evs) // 2 + 20
    # loop: times keep increasing from pass to pass
    rig = ReplayRig(p, loop=True)
    it = rig.events()
    got = [next(it) for _ in range(2 * len(evs) + 5)]
    imu_t = [e.t_ns for e in got if isinstance(e, ImuSample)]
    assert all(b > a for a, b in zip(imu_t, imu_t[1:], strict=False))
    assert rig.status()["loops"] == 2
    assert rig.ground_truth(got[-1].t_ns) is not None
    # close from another thread ends a paced replay
    rig = ReplayRig(p, speed=0.01)
    out = []
    th = threading.Thread(target=lambda: out.extend(rig.events()))
    th.start()
    time.sleep(0.1)
    rig.close()
    th.join(2.0)
    assert not th.is_alive() and len(out) < 5
