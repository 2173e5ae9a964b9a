"""Tracks as outputs: the recorder's /estimate/tag_pose, `export --tum --track fused|tags|imu`,
`replay --out-tum-tags`."""

from __future__ import annotations

import json

import numpy as np
import pytest

from app.cli import main
from drivers.recording import format as rf
from drivers.recording.reader import Recording


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    out = tmp_path_factory.mktemp("rec") / "bench.mcap"
    assert main(["record", "--source", "sim:bench", "--duration", "2", "--out", str(out)]) == 0
    return out


def _last_json(capsys) -> dict:
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def test_recorder_writes_the_tag_pose_of_each_frame_with_a_fix(recorded):
    rec = Recording(recorded)
    try:
        n_frames, n_tag = rec.count(rf.TOPIC_IMAGE), rec.count(rf.TOPIC_TAG_POSE)
        assert n_frames > 40 and 0.9 * n_frames <= n_tag <= n_frames
        frame_times = {m.log_time for m in rec.messages([rf.TOPIC_IMAGE])}
        assert {m.log_time for m in rec.messages([rf.TOPIC_TAG_POSE])} <= frame_times
    finally:
        rec.close()


def test_export_each_track(recorded, tmp_path, capsys):
    assert main(["export", str(recorded), "--tum", str(tmp_path / "tags.tum"), "--track", "tags"]) == 0
    res = _last_json(capsys)["tum"]["estimate"]
    assert res["source"] == rf.TOPIC_TAG_POSE
    tags = np.loadtxt(tmp_path / "tags.tum")
    gt = np.loadtxt(tmp_path / "tags.ground_truth.tum")
    assert len(tags) == res["poses"]
    # the tag-only track agrees with the truth at its times to a few mm
    idx = np.searchsorted(gt[:, 0], tags[:, 0])
    assert np.allclose(gt[idx, 0], tags[:, 0], atol=1e-6)
    assert np.median(np.linalg.norm(gt[idx, 1:4] - tags[:, 1:4], axis=1)) < 0.005

    assert main(["export", str(recorded), "--tum", str(tmp_path / "fused.tum")]) == 0
    assert _last_json(capsys)["tum"]["estimate"]["source"] == rf.TOPIC_ESTIMATE

    assert main(["export", str(recorded), "--tum", str(tmp_path / "imu.tum"), "--track", "imu"]) == 0
    res = _last_json(capsys)["tum"]["estimate"]
    imu = np.loadtxt(tmp_path / "imu.tum")
    assert res["source"] == "replay" and len(imu) == res["poses"] > 0.8 * len(tags)
    # IMU alone drifts from the first fix: close at first, off by more later (it is not the fused track)
    first = np.linalg.norm(imu[0, 1:4] - gt[np.searchsorted(gt[:, 0], imu[0, 0]), 1:4])
    assert first < 0.01


def test_replay_writes_the_tag_only_track(recorded, tmp_path, capsys):
    assert main(["replay", str(recorded), "--out-tum-tags", str(tmp_path / "t.tum"),
                 "--out-tum", str(tmp_path / "f.tum")]) == 0
    summary = _last_json(capsys)
    tags = np.loadtxt(tmp_path / "t.tum")
    assert len(tags) == summary["frames_with_pose"]
    assert len(np.loadtxt(tmp_path / "f.tum")) == summary["frames_with_estimate"]
