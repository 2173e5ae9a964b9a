"""`seapose record` (sim) -> `seapose replay`: the same trajectory, identical between replays; cut files."""

from __future__ import annotations

import json

import numpy as np
import pytest

from app.cli import main

DURATION = "3"


def _last_json(capsys) -> dict:
    out = capsys.readouterr().out.strip().splitlines()
    return json.loads(out[-1])


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    d = tmp_path_factory.mktemp("roundtrip")
    path, tum = d / "live.mcap", d / "live.tum"
    code = main(["record", "--source", "sim", "--duration", DURATION, "--seed", "3", "--out", str(path),
                 "--out-tum", str(tum)])
    assert code == 0
    return path, tum


def test_replay_reproduces_the_live_run_and_itself(live, tmp_path, capsys):
    path, live_tum = live
    capsys.readouterr()
    runs = []
    for k in range(2):
        tum = tmp_path / f"replay{k}.tum"
        assert main(["replay", str(path), "--out-tum", str(tum)]) == 0
        runs.append((tum.read_bytes(), _last_json(capsys)))
    (a, sa), (b, sb) = runs
    assert a == b  # two replays: byte-identical trajectories
    for key in ("frames", "imu_samples", "detections", "frames_with_pose"):
        assert sa[key] == sb[key]
    assert sa.get("accuracy") == sb.get("accuracy")
    live_est, rep = np.loadtxt(live_tum), np.loadtxt(tmp_path / "replay0.tum")
    assert len(live_est) > 40 and live_est.shape == rep.shape
    assert np.array_equal(live_est, rep)
    assert sa["frames_with_pose"] > 0 and "accuracy" in sa


def test_estimate_channel_matches_the_live_filter(live, tmp_path, capsys):
    path, _ = live
    assert main(["export", str(path), "--tum", str(tmp_path / "x.tum")]) == 0
    res = _last_json(capsys)
    assert res["tum"]["estimate"]["poses"] > 100 and res["tum"]["ground_truth"]["poses"] > 200


@pytest.mark.parametrize("frac", [0.5, 0.75, 0.9])
def test_cut_recordings_replay_with_a_warning_and_no_traceback(live, tmp_path, capsys, frac):
    path, _ = live
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * frac)])
    assert main(["replay", str(cut)]) == 0
    captured = capsys.readouterr()
    summary = json.loads(captured.out.strip().splitlines()[-1])
    assert summary["truncated"] and summary["warnings"]
    assert "Traceback" not in captured.err
    assert 0 < summary["frames"]


def test_simulate_writes_ground_truth(tmp_path, capsys):
    out = tmp_path / "sim.mcap"
    assert main(["simulate", "--scenario", "tank", "--duration", "2", "--seed", "1", "--out", str(out)]) == 0
    st = _last_json(capsys)
    assert st["messages"]["/ground_truth/pose"] >= st["messages"]["/camera/image"] > 0
    assert main(["simulate", "--duration", "3", "--out", str(out)]) == 2  # exists, no --force
    assert main(["replay", str(out)]) == 0
    assert "accuracy" in _last_json(capsys)


def test_live_record_uses_the_configured_tag_map_and_ports(tmp_path, monkeypatch, capsys):
    """`record --source live` opens the rig as `serve` does: with the tag map file and the [imu] and
    [camera] settings. Here there is no camera, so it stops there, with a message, not a traceback."""
    from drivers.sim.rig import SimRig

    cfg_dir = tmp_path / "cfg"
    cfg_dir.mkdir()
    monkeypatch.setenv("SEAPOSE_CONFIG_DIR", str(cfg_dir))
    monkeypatch.setenv("SEAPOSE_CAMERA_DEVICE", str(tmp_path / "no-such-camera"))
    out = tmp_path / "live.mcap"
    assert main(["record", "--source", "live", "--duration", "1", "--out", str(out)]) == 1
    assert "needs a tag map" in capsys.readouterr().err
    (cfg_dir / "tagmap.json").write_text(json.dumps(SimRig("tank", realtime=False).tagmap.to_dict()))
    assert main(["record", "--source", "live", "--duration", "1", "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert "cannot open source 'live'" in err and "tag map" not in err and "no-such-camera" in err
    assert not out.exists()
