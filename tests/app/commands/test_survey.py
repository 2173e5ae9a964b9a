"""`seapose survey` end to end on a small simulated recording (the survey scenario at 2 fps, 50 Hz IMU),
and `seapose replay --tagmap` with a map of one's own."""

from __future__ import annotations

import json

import pytest

from app.cli import main
from calibration_store.schema import TagMap
from drivers.sim.scenarios import SURVEY_REFERENCE_ID, SURVEY_UNMAPPED_IDS
from fusion.survey import pose_errors


@pytest.fixture(scope="module")
def survey_recording(tmp_path_factory):
    from app.commands.simulate import record_sim
    from drivers.sim.rig import SimRig

    path = tmp_path_factory.mktemp("survey") / "sweep.mcap"
    rig = SimRig("survey", seed=0, duration_s=60.0, fps=2.0, imu_hz=50.0)
    record_sim(rig, path)
    return path, rig.scenario.tagmap, rig.tagmap


def _last_json(out: str) -> dict:
    return json.loads(out.strip().splitlines()[-1])


@pytest.mark.slow  # > 10 s on a loaded 2-core host; make test runs it
def test_survey_writes_the_map_and_the_report(survey_recording, tmp_path, capsys):
    path, truth, measured = survey_recording
    out, rep = tmp_path / "tagmap.json", tmp_path / "report"
    assert main(["survey", str(path), "--out", str(out), "--anchor", str(SURVEY_REFERENCE_ID),
                 "--report", str(rep)]) == 0
    summary = _last_json(capsys.readouterr().out)
    assert summary["anchors"] == [SURVEY_REFERENCE_ID]
    assert summary["reprojection_rms_px_after"] < 0.5 < 2.0 < summary["reprojection_rms_px_before"]
    surveyed = TagMap.from_dict(json.loads(out.read_text()))
    ids = {t.id for t in surveyed.tags}
    assert {t.id for t in measured.tags} <= ids  # nothing of the old map is lost
    assert set(SURVEY_UNMAPPED_IDS) & ids  # and tags it lacked are added
    err = pose_errors(surveyed, truth, None, [SURVEY_REFERENCE_ID])
    assert err["position_rms_m"] < 0.005
    with_sigma = [t for t in surveyed.tags if t.sigma_position_m is not None]
    assert len(with_sigma) >= len(surveyed.tags) - 4
    report = json.loads((rep / "survey_report.json").read_text())
    assert report["imu_gravity_frames"] > 0 and report["frames_adjusted"] > 50
    for t in report["tags"]:
        if t["status"] == "surveyed":
            assert t["observations"] > 0 and t["viewing_spread_deg"] > 0
    text = (rep / "survey_report.txt").read_text()
    assert "reprojection RMS" in text and "moved against the map" in text
    assert (rep / "survey_map.png").stat().st_size > 1000 and (rep / "survey_residuals.png").exists()


def test_replay_takes_another_tag_map(tmp_path, capsys):
    """`replay --tagmap` runs on that map (a surveyed one, sigmas and all), not the recording's."""
    from dataclasses import replace

    from app.commands.simulate import record_sim
    from drivers.sim.rig import SimRig

    path = tmp_path / "bench.mcap"
    rig = SimRig("bench", seed=0, duration_s=1.5)
    record_sim(rig, path)
    tm = replace(rig.tagmap, tags=tuple(replace(t, sigma_position_m=(0.001,) * 3,
                                                sigma_orientation_rad=(0.002,) * 3) for t in rig.tagmap.tags))
    mapped = tmp_path / "surveyed.json"
    mapped.write_text(json.dumps(tm.to_dict()))
    assert main(["replay", str(path), "--tagmap", str(mapped)]) == 0
    out = _last_json(capsys.readouterr().out)
    assert out["tagmap"] == str(mapped) and out["frames_with_pose"] > 0.8 * out["frames"]
    empty = tmp_path / "empty.json"
    empty.write_text(json.dumps({"schema": "seapose.tagmap/1", "family": "tag36h11", "tags": []}))
    assert main(["replay", str(path), "--tagmap", str(empty)]) == 0
    assert _last_json(capsys.readouterr().out)["frames_with_pose"] == 0  # no map, no tag pose


def test_survey_refuses_bad_input_and_keeps_files(survey_recording, tmp_path, capsys):
    path, _, _ = survey_recording
    out = tmp_path / "tagmap.json"
    assert main(["survey", str(path), "--out", str(out), "--anchor", "99"]) == 1
    assert "anchor tag 99 is not in the recording's tag map" in capsys.readouterr().err
    assert not out.exists()
    out.write_text("{}")
    assert main(["survey", str(path), "--out", str(out)]) == 2
    assert "exists" in capsys.readouterr().err and out.read_text() == "{}"
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not a recording")
    assert main(["survey", str(junk), "--out", str(tmp_path / "x.json")]) == 2
    assert "not an MCAP file" in capsys.readouterr().err
    bad_map = tmp_path / "bad.json"
    bad_map.write_text('{"schema": "seapose.tagmap/1", "family": "tag36h11", "tags": [{"id": 1}]}')
    assert main(["replay", str(path), "--tagmap", str(bad_map)]) == 2
    assert "tags[0].size: missing" in capsys.readouterr().err
