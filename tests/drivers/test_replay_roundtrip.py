"""Recorder -> ReplayRig round trip: same events, same order, same pixels; truncation; refusals."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from core.samples import Frame, ImuSample
from drivers.recording.format import RecordingError
from drivers.recording.reader import describe_recording
from drivers.recording.replay import ReplayRig
from tests.drivers import replay_fixtures as fx


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    path = tmp_path_factory.mktemp("rec") / "syn.mcap"
    evs = fx.events(2.0)
    status = fx.write(path, evs)
    assert status["state"] == "stopped" and status["dropped_total"] == 0
    return path, evs


def _same(a, b) -> None:
    assert type(a) is type(b) and a.t_ns == b.t_ns
    if isinstance(a, Frame):
        assert a.seq == b.seq
        assert np.array_equal(a.image, b.image)
        assert np.allclose(a.T_world_cam_true.matrix(), b.T_world_cam_true.matrix(), atol=1e-12)
    else:
        for f in ("accel", "gyro", "mag", "quat_wxyz"):
            assert np.array_equal(getattr(a, f), getattr(b, f))
        assert a.temp_c == b.temp_c


def test_replay_gives_back_every_event_in_arrival_order(recorded):
    path, evs = recorded
    rig = ReplayRig(path)
    got = list(rig.events())
    assert len(got) == len(evs)
    for a, b in zip(got, evs, strict=True):
        _same(a, b)
    assert rig.status()["state"] == "ended" and not rig.recording.truncated
    # a frame arrives after IMU samples newer than its exposure: the order is arrival, not sensor time
    t = [e.t_ns for e in got]
    assert any(b < a for a, b in zip(t, t[1:], strict=False))


def test_two_replays_are_identical(recorded):
    path, _ = recorded
    a = list(ReplayRig(path).events())
    b = list(ReplayRig(path).events())
    for x, y in zip(a, b, strict=True):
        _same(x, y)


def test_calibration_and_tagmap_come_from_the_file(recorded):
    path, _ = recorded
    rig = ReplayRig(path)
    assert rig.tagmap.to_dict() == fx.tagmap().to_dict()
    assert rig.calibration.camera.image_size == (640, 480)
    assert rig.has_ground_truth


def test_ground_truth_is_interpolated_between_samples(recorded):
    path, _ = recorded
    rig = ReplayRig(path)
    t = 2 * fx.IMU_PERIOD_NS  # between two frames (one every 4 samples)
    gt = rig.ground_truth(t)
    want = fx.true_pose(t)
    assert np.linalg.norm(gt.t - want.t) < 1e-3
    assert rig.ground_truth(-10**9) is None


@pytest.mark.parametrize("frac", [0.5, 0.75, 0.9])
def test_cut_short_file_replays_through_its_last_complete_chunk(recorded, tmp_path, frac, caplog):
    path, evs = recorded
    data = path.read_bytes()
    cut = tmp_path / f"cut{int(frac * 100)}.mcap"
    cut.write_bytes(data[: int(len(data) * frac)])
    with caplog.at_level(logging.WARNING):
        rig = ReplayRig(cut)
        got = list(rig.events())
    assert rig.recording.truncated
    assert any("cut short" in w for w in rig.warnings)
    assert any("cut short" in r.getMessage() for r in caplog.records)
    assert 0 < len(got) < len(evs)
    for a, b in zip(got, evs, strict=False):  # a prefix of the full recording
        _same(a, b)


def test_damaged_chunk_is_skipped_with_a_warning(recorded, tmp_path):
    path, evs = recorded
    from mcap.reader import make_reader

    with open(path, "rb") as fh:
        chunks = make_reader(fh).get_summary().chunk_indexes
    ci = chunks[len(chunks) // 2]
    data = bytearray(path.read_bytes())
    mid = ci.chunk_start_offset + ci.chunk_length // 2
    data[mid:mid + 64] = bytes(a ^ 0xFF for a in data[mid:mid + 64])  # flip bits inside a chunk
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    rig = ReplayRig(bad)
    got = list(rig.events())
    assert rig.warnings
    assert 0 < len(got) < len(evs)


def test_not_mcap_is_refused_with_a_reason(tmp_path):
    p = tmp_path / "x.mcap"
    p.write_bytes(b"hello, this is not mcap" * 10)
    with pytest.raises(RecordingError, match="not an MCAP file"):
        ReplayRig(p)


def test_cut_before_the_first_chunk_names_what_is_missing(recorded, tmp_path):
    path, _ = recorded
    p = tmp_path / "head.mcap"
    p.write_bytes(path.read_bytes()[:40])
    with pytest.raises(RecordingError, match=r"no /calibration message.*cut short"):
        ReplayRig(p)


def test_describe_uses_the_summary_or_the_index(recorded, tmp_path):
    path, evs = recorded
    d = describe_recording(path)
    assert d["complete"] and d["error"] is None
    assert d["channels"]["/imu"] == sum(isinstance(e, ImuSample) for e in evs)
    assert d["channels"]["/camera/image"] == sum(isinstance(e, Frame) for e in evs)
    assert 1.9 < d["duration_s"] < 2.1
    cut = tmp_path / "c.mcap"
    cut.write_bytes(path.read_bytes()[: path.stat().st_size * 3 // 4])
    d = describe_recording(cut)
    assert not d["complete"] and 0 < d["channels"]["/imu"] < 200


def test_ground_truth_at_a_sample_time_is_that_sample_and_none_past_the_end(recorded):
    path, _ = recorded
    rig = ReplayRig(path)
    rec = rig.recording
    for i in (0, len(rec.gt_t) // 2, len(rec.gt_t) - 1):
        t = int(rec.gt_t[i])
        assert np.array_equal(rig.ground_truth(t).t, rec.gt_p[i])
        assert rig.ground_truth(np.int64(t)) is not None  # a numpy time is looked up as an int
    assert rig.ground_truth(int(rec.gt_t[-1]) + 1) is None
