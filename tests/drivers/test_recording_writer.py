"""Recorder: bounded queue with drop counts, small chunks, disk-space guard, clean refusals."""

from __future__ import annotations

import threading
from collections import namedtuple

import numpy as np
import pytest
from mcap.reader import make_reader

from calibration_store.schema import Calibration
from core.samples import ImuSample
from drivers.recording import writer as recorder_mod
from drivers.recording.replay import ReplayRig
from drivers.recording.writer import Recorder, RecorderError
from tests.drivers import replay_fixtures as fx


def _imu(k: int) -> ImuSample:
    return ImuSample(k * fx.IMU_PERIOD_NS, np.zeros(3), np.zeros(3))


def test_a_full_queue_drops_and_counts_instead_of_blocking(tmp_path, monkeypatch):
    gate, taken = threading.Event(), threading.Event()
    real = Recorder._encode

    def slow(self, topic, t_ns, payload):
        taken.set()
        gate.wait(5.0)  # a disk that has stalled
        return real(self, topic, t_ns, payload)

    monkeypatch.setattr(Recorder, "_encode", slow)
    rec = Recorder(tmp_path / "q.mcap", Calibration(), fx.tagmap(), max_queue=3, min_free_bytes=0)
    assert rec.write_imu(_imu(0))
    assert taken.wait(5.0)  # the writer holds item 0
    accepted = [rec.write_imu(_imu(k)) for k in range(1, 11)]
    assert accepted == [True] * 3 + [False] * 7
    st = rec.status()
    assert st["dropped"] == {"/imu": 7} and st["dropped_total"] == 7 and st["queue"] == 3
    gate.set()
    final = rec.close()
    assert final["state"] == "stopped" and final["messages"]["/imu"] == 4
    assert sum(1 for _ in ReplayRig(tmp_path / "q.mcap").events()) == 4


def test_chunks_span_at_most_half_a_second_of_sensor_time(tmp_path):
    path = tmp_path / "c.mcap"
    rec = Recorder(path, Calibration(), fx.tagmap(), blocking=True, min_free_bytes=0)
    for k in range(500):  # 5 s of IMU only: a few kB/s, far below the 1 MB chunk size
        rec.write_imu(_imu(k))
    rec.close()
    with open(path, "rb") as fh:
        chunks = make_reader(fh).get_summary().chunk_indexes
    spans = [(c.message_end_time - c.message_start_time) / 1e9 for c in chunks]
    assert len(chunks) >= 10 and max(spans) <= 0.5 + 1e-9


def test_calibration_and_tagmap_are_written_first_in_a_chunk_of_their_own(tmp_path):
    path = tmp_path / "h.mcap"
    fx.write(path, fx.events(0.5))
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        topics = [ch.topic for _s, ch, _m in reader.iter_messages(log_time_order=False)]
    first = summary.chunk_indexes[0]
    names = {summary.channels[cid].topic for cid in first.message_index_offsets}
    assert names == {"/calibration", "/tagmap", "/camera/calibration"}
    assert topics[:3] == ["/calibration", "/tagmap", "/camera/calibration"]


DU = namedtuple("DU", "total used free")


def test_disk_guard_refuses_to_start_and_stops_cleanly(tmp_path, monkeypatch):
    with pytest.raises(RecorderError, match="free"):
        Recorder(tmp_path / "x.mcap", Calibration(), fx.tagmap(), min_free_bytes=1 << 62)
    assert not (tmp_path / "x.mcap").exists()

    free = [10**12]
    monkeypatch.setattr(recorder_mod.shutil, "disk_usage", lambda _p: DU(0, 0, free[0]))
    path = tmp_path / "d.mcap"
    rec = Recorder(path, Calibration(), fx.tagmap(), min_free_bytes=10**9, blocking=True)
    for k in range(50):
        rec.write_imu(_imu(k))
    free[0] = 10**6  # the disk fills up
    rec._thread.join(5.0)
    assert not rec._thread.is_alive()
    assert not rec.write_imu(_imu(99))
    st = rec.close()
    assert st["state"] == "disk_full" and st["dropped"]["/imu"] >= 1
    rig = ReplayRig(path)  # finished cleanly: complete, with a summary
    assert not rig.recording.truncated and sum(1 for _ in rig.events()) >= 1


def test_existing_file_is_not_overwritten(tmp_path):
    p = tmp_path / "a.mcap"
    p.write_bytes(b"precious dive")
    with pytest.raises(RecorderError, match="exists"):
        Recorder(p, Calibration(), fx.tagmap(), min_free_bytes=0)
    assert p.read_bytes() == b"precious dive"


def test_write_error_lands_in_status_not_in_the_pipeline(tmp_path, monkeypatch):
    rec = Recorder(tmp_path / "e.mcap", Calibration(), fx.tagmap(), min_free_bytes=0)

    def boom(*_a, **_k):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(rec._writer, "add_message", boom)
    rec.write_imu(_imu(0))
    rec._thread.join(5.0)
    st = rec.close()
    assert st["state"] == "error" and "No space left" in st["error"]
    assert not rec.write_imu(_imu(1))


def test_publish_time_is_the_arrival_clock(tmp_path):
    path = tmp_path / "p.mcap"
    evs = fx.events(0.5)
    fx.write(path, evs)
    with open(path, "rb") as fh:
        rows = [(ch.topic, m.log_time, m.publish_time) for _s, ch, m in make_reader(fh).iter_messages(
            log_time_order=False)]
    imgs = [r for r in rows if r[0] == "/camera/image"]
    assert imgs and all(p - t >= fx.LATENCY_NS for _, t, p in imgs)
    pubs = [p for _, _, p in rows]
    assert pubs == sorted(pubs)
