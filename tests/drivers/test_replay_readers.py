"""Other readers open our recordings: the mcap package's reader and Rerun's MCAP reader see every channel."""

from __future__ import annotations

import pytest

from calibration_store.schema import Calibration
from core.geometry import Pose
from core.samples import Frame
from drivers.recording import format as rf
from drivers.recording.writer import Recorder
from tests.drivers import replay_fixtures as fx


@pytest.fixture(scope="module")
def full(tmp_path_factory):
    """A recording with every channel of DESIGN.md's table."""
    path = tmp_path_factory.mktemp("readers") / "all.mcap"
    rec = Recorder(path, Calibration(), fx.tagmap(), image_format="jpeg", blocking=True, min_free_bytes=0)
    for e in fx.events(1.0):
        if isinstance(e, Frame):
            rec.write_frame(e)
            rec.write_ground_truth(e.t_ns, e.T_world_cam_true)
            rec.write_tag_pose(e.t_ns, e.T_world_cam_true)
        else:
            rec.write_imu(e)
            rec.write_estimate(e.t_ns, Pose.identity())
    rec.close()
    return path


def test_mcap_reader_sees_and_decodes_every_channel(full):
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    with open(full, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        topics = {ch.topic for ch in reader.get_summary().channels.values()}
        assert topics == set(rf.CHANNELS)
        seen = set()
        for _schema, channel, message, decoded in reader.iter_decoded_messages(
                topics=[rf.TOPIC_IMAGE, rf.TOPIC_GROUND_TRUTH, rf.TOPIC_CAMERA_CALIBRATION]):
            seen.add(channel.topic)
            if channel.topic == rf.TOPIC_IMAGE:
                assert decoded.format == "jpeg" and decoded.frame_id == "cam"
                assert decoded.timestamp.ToNanoseconds() == message.log_time
        assert len(seen) == 3


def test_rerun_mcap_reader_sees_every_channel(full):
    import rerun.chunk as rc

    reader = rc.McapReader(full)
    info = reader.info()
    counts = {c.topic: c.message_count for c in info.channels}
    assert set(counts) == set(rf.CHANNELS)
    evs = fx.events(1.0)
    assert counts[rf.TOPIC_IMU] == 100
    assert counts[rf.TOPIC_IMAGE] == sum(isinstance(e, Frame) for e in evs)
    chunks = reader.stream().to_chunks()
    assert len(chunks) > 0


def test_rerun_recovers_a_cut_short_recording(full, tmp_path):
    import rerun.chunk as rc

    cut = tmp_path / "cut.mcap"
    cut.write_bytes(full.read_bytes()[: full.stat().st_size * 3 // 4])
    info = rc.McapReader(cut, recover=True).info()
    assert info.summary_source == "reconstructed"
    assert {c.topic for c in info.channels} >= {rf.TOPIC_IMU, rf.TOPIC_CALIBRATION, rf.TOPIC_TAGMAP}
