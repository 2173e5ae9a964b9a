"""`seapose bench --only serve`'s bookkeeping: CPU per thread name, per frame, and the 3D-view hello."""

from __future__ import annotations

import threading

import msgspec
import pytest

from app.servebench import _by_name, _result, _thread_cpu, viser_hello


def test_thread_cpu_is_per_thread_and_grows_with_work():
    before = _thread_cpu()
    me = threading.get_native_id()
    x = 0
    for i in range(200_000):
        x += i * i
    after = _thread_cpu()
    assert me in before and me in after and after[me] >= before[me]
    assert x > 0


def test_pool_threads_count_as_one_name_and_threads_python_did_not_start_are_native():
    before = {1: 1.0, 2: 0.5, 3: 0.0, 4: 2.0}
    after = {1: 1.5, 2: 0.75, 3: 0.25, 4: 2.0, 5: 0.1}
    names = {1: "seapose-pipeline", 2: "waitress-0", 3: "waitress-12", 4: "idle"}
    got = _by_name(before, after, names)
    assert got == pytest.approx({"seapose-pipeline": 0.5, "waitress": 0.5, "native": 0.1})


def test_result_divides_cpu_by_frames_and_wall_time():
    r = _result(cpu_s=0.6, wall_s=2.0, frames=60, imu=200, cpu_by_name={"a": 0.45, "b": 0.15, "c": 0.001})
    assert r["cpu_ms_per_frame"] == pytest.approx(10.0)
    assert r["frame_hz"] == 30.0 and r["imu_hz"] == 100.0 and r["cpu_core_share"] == 0.3
    assert r["threads"] == {"a": 0.75, "b": 0.25}  # shares below 0.5 % are left out
    assert _result(0.1, 1.0, 0, 0, {})["cpu_ms_per_frame"] is None  # no frame: no figure, no error


def test_viser_hello_is_a_camera_message():
    msg = msgspec.msgpack.decode(viser_hello())
    assert msg["type"] == "ViewerCameraMessage" and msg["image_width"] == 640
