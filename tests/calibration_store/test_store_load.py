"""Loading calibration.json / tagmap.json: bad files are refused by name and left byte-identical."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from calibration_store.schema import Calibration, TagMap
from calibration_store.store import (
    CalibrationStore,
    TagMapStore,
    default_config_dir,
    load_calibration,
)


def good_text() -> str:
    return json.dumps(Calibration().stamped().to_dict(), indent=2)


def mutated(fn) -> bytes:
    d = Calibration().stamped().to_dict()
    fn(d)
    return json.dumps(d).encode()


BAD_FILES = {
    "truncated": (good_text()[: len(good_text()) // 2].encode(), "(json)", "truncated"),
    "empty": (b"", "(document)", "empty"),
    "whitespace": (b"  \n", "(document)", "empty"),
    "garbage": (b"{\"schema\": seapose}", "(json)", "invalid JSON at line 1"),
    "not utf-8": (b"\xff\xfe{}", "(document)", "UTF-8"),
    "unknown version": (mutated(lambda d: d.update(schema="seapose.calibration/2")), "schema",
                        "unknown version 'seapose.calibration/2'"),
    "no schema": (mutated(lambda d: d.pop("schema")), "schema", "missing"),
    "K wrong type": (mutated(lambda d: d["camera"].update(K="identity")), "camera.K", "3x3"),
    "fx string": (mutated(lambda d: d["camera"]["K"][0].__setitem__(0, "620")), "camera.K[0][0]",
                  "finite number"),
    "levels not int": (mutated(lambda d: d["imu"]["levels"].update(gyro=2.5)), "imu.levels.gyro", "0..3"),
    "offsets short": (mutated(lambda d: d["imu"].update(bno055_offsets=[1] * 21)), "imu.bno055_offsets",
                      "22 ints"),
    "NaN": (good_text().replace('"time_offset_s": 0.0', '"time_offset_s": NaN').encode(),
            "extrinsics.time_offset_s", "finite"),
    "a number": (b"42", "(document)", "JSON object"),
    "legacy too short": (json.dumps(list(range(21))).encode(), "(legacy list)", "22 ints"),
    "legacy out of range": (json.dumps([0] * 21 + [256]).encode(), "(legacy list)[21]", "0..255"),
}


@pytest.mark.parametrize("name", list(BAD_FILES))
def test_bad_file_refused_named_and_untouched(tmp_path, name):
    data, field, words = BAD_FILES[name]
    path = tmp_path / "calibration.json"
    path.write_bytes(data)
    mtime = os.stat(path).st_mtime_ns
    res = CalibrationStore(path).load()
    assert not res.ok
    assert res.exists and res.is_default
    assert res.error_field == field
    assert field in res.error and words in res.error
    assert "calibration.json refused" in res.error and "untouched" in res.error
    assert res.calibration.to_dict() == Calibration().to_dict()  # the defaults
    assert path.read_bytes() == data  # byte-identical
    assert os.stat(path).st_mtime_ns == mtime
    assert sorted(os.listdir(tmp_path)) == ["calibration.json"]  # nothing written beside it


def test_missing_file_gives_defaults_ok(tmp_path):
    res = CalibrationStore(tmp_path / "nope" / "calibration.json").load()
    assert res.ok and not res.exists and res.is_default and res.error is None
    assert res.calibration.to_dict() == Calibration().to_dict()
    assert not (tmp_path / "nope").exists()


def test_unreadable_path_is_refused_not_raised(tmp_path):
    (tmp_path / "calibration.json").mkdir()
    res = CalibrationStore(tmp_path / "calibration.json").load()
    assert not res.ok and res.error_field == "(file)" and "cannot read" in res.error


def test_good_file_loads(tmp_path):
    path = tmp_path / "calibration.json"
    cal = Calibration().stamped()
    path.write_text(json.dumps(cal.to_dict()))
    res = CalibrationStore(path).load()
    assert res.ok and res.exists and not res.is_default and not res.legacy
    assert res.calibration.saved_at == cal.saved_at
    np.testing.assert_allclose(res.calibration.camera.K, cal.camera.K)


def test_legacy_adafruit_list_loads_and_next_save_upgrades(tmp_path):
    path = tmp_path / "calibration.json"
    offsets = [250, 255, 3, 0, 20, 0, 13, 1, 190, 255, 60, 0, 255, 255, 0, 0, 1, 0, 232, 3, 100, 3]
    legacy_bytes = json.dumps(offsets).encode()  # what Adafruit's webgl_demo writes
    path.write_bytes(legacy_bytes)
    s = CalibrationStore(path)
    res = s.load()
    assert res.ok and res.legacy
    assert res.calibration.imu.bno055_offsets == bytes(offsets)
    assert res.calibration.camera.to_dict() == Calibration().camera.to_dict()
    s.save(res.calibration)
    assert json.loads(path.read_text())["schema"] == "seapose.calibration/1"
    assert s.load().calibration.imu.bno055_offsets == bytes(offsets)
    (entry,) = s.history()
    assert entry.path.read_bytes() == legacy_bytes  # the legacy file is kept as it was


def test_tagmap_store(tmp_path):
    path = tmp_path / "tagmap.json"
    s = TagMapStore(path)
    assert s.load().tagmap.to_dict() == TagMap().to_dict()
    doc = {"schema": "seapose.tagmap/1", "family": "tag36h11",
           "tags": [{"id": i, "size": 0.124, "position": [0.5 * i, 0.0, 0.0],
                     "orientation_wxyz": [1.0, 0.0, 0.0, 0.0]} for i in range(3)]}
    tm = TagMap.from_dict(doc)
    s.save(tm)
    assert s.load().tagmap.to_dict() == tm.to_dict()
    bad = json.dumps(dict(doc, family="tag99h9")).encode()  # not an AprilTag 3 family
    path.write_bytes(bad)
    res = s.load()
    assert not res.ok and res.error_field == "family" and "tag99h9" in res.error
    assert res.tagmap.to_dict() == TagMap().to_dict() and path.read_bytes() == bad
    with pytest.raises(TypeError):
        res.calibration  # noqa: B018 - the property refuses the wrong kind


def test_default_paths_follow_env(tmp_path):
    assert default_config_dir({"SEAPOSE_CONFIG_DIR": str(tmp_path / "a"), "XDG_CONFIG_HOME": "/x"}) \
        == tmp_path / "a"
    assert default_config_dir({"XDG_CONFIG_HOME": str(tmp_path), "HOME": "/h"}) == tmp_path / "seapose"
    assert default_config_dir({"XDG_CONFIG_HOME": "relative", "HOME": "/h"}) == \
        default_config_dir({"HOME": "/h"})
    assert str(default_config_dir({"HOME": "/h"})) == "/h/.config/seapose"
    assert CalibrationStore(env={"SEAPOSE_CONFIG_DIR": str(tmp_path)}).path == tmp_path / "calibration.json"
    assert TagMapStore(env={"SEAPOSE_CONFIG_DIR": str(tmp_path)}).path == tmp_path / "tagmap.json"


def test_default_store_uses_environment(monkeypatch, tmp_path):
    monkeypatch.setenv("SEAPOSE_CONFIG_DIR", str(tmp_path))
    CalibrationStore().save(Calibration())
    assert (tmp_path / "calibration.json").exists()
    assert load_calibration().ok


def test_missing_parts_are_reported(tmp_path):
    path = tmp_path / "calibration.json"
    s = CalibrationStore(path)
    assert s.load().missing == ("camera", "imu", "imu.bno055_offsets", "extrinsics")  # no file
    path.write_text(json.dumps({"schema": "seapose.calibration/1", "camera": Calibration().camera.to_dict()}))
    assert s.load().missing == ("imu", "imu.bno055_offsets", "extrinsics")
    path.write_text(json.dumps(list(range(22))))
    assert s.load().missing == ("camera", "extrinsics")
    s.save(Calibration())
    assert s.load().missing == ("imu.bno055_offsets",)
    path.write_text("{")
    assert s.load().missing == ("camera", "imu", "imu.bno055_offsets", "extrinsics")
    t = TagMapStore(tmp_path / "tagmap.json")
    assert t.load().missing == ("tags",)
