"""calibration.json / tagmap.json validation: every refusal names its field."""

import json

import numpy as np
import pytest

from calibration_store.schema import Calibration, SchemaError, TagMap


def good_cal() -> dict:
    return Calibration().stamped().to_dict()


def test_roundtrip():
    d = good_cal()
    again = Calibration.from_dict(json.loads(json.dumps(d))).to_dict()
    assert again == d


def test_legacy_adafruit_list():
    cal = Calibration.from_dict(list(range(22)))
    assert cal.imu.bno055_offsets == bytes(range(22))
    with pytest.raises(SchemaError, match=r"\(legacy list\)\[3\]"):
        Calibration.from_dict([0, 1, 2, 300] + [0] * 18)


@pytest.mark.parametrize(
    "mutate, field",
    [
        (lambda d: d.update(schema="seapose.calibration/9"), "schema"),
        (lambda d: d.pop("schema"), "schema"),
        (lambda d: d["camera"]["K"][0].__setitem__(0, -1.0), "camera.K[0][0]"),
        (lambda d: d["camera"].update(dist=[0.1, 0.2]), "camera.dist"),
        (lambda d: d["camera"].update(flip="sideways"), "camera.flip"),
        (lambda d: d["imu"].update(bno055_offsets=[0] * 21), "imu.bno055_offsets"),
        (lambda d: d["imu"]["levels"].update(mag=7), "imu.levels.mag"),
        (lambda d: d["imu"].update(axis_map={"config": 0x00, "sign": 0}), "imu.axis_map.config"),  # X=Y=Z
        (lambda d: d["imu"].update(axis_map={"config": 0x24, "sign": 9}), "imu.axis_map.sign"),
        (lambda d: d["extrinsics"]["T_imu_cam"].update(orientation_wxyz=[2, 0, 0, 0]),
         "extrinsics.T_imu_cam.orientation_wxyz"),
        (lambda d: d["extrinsics"]["T_imu_cam"]["position"].__setitem__(1, "x"),
         "extrinsics.T_imu_cam.position[1]"),
    ],
)
def test_refusals_name_the_field(mutate, field):
    d = good_cal()
    mutate(d)
    with pytest.raises(SchemaError) as exc:
        Calibration.from_dict(d)
    assert exc.value.field == field


def test_tagmap():
    d = {"schema": "seapose.tagmap/1", "family": "tag36h11",
         "tags": [{"id": 3, "size": 0.124, "position": [1, 2, 0], "orientation_wxyz": [1, 0, 0, 0]}]}
    tm = TagMap.from_dict(d)
    np.testing.assert_allclose(tm.tags[0].corners_world()[0], [1 - 0.062, 2 + 0.062, 0])
    assert TagMap.from_dict(tm.to_dict()).to_dict() == tm.to_dict()
    d["tags"].append(dict(d["tags"][0]))
    with pytest.raises(SchemaError, match=r"tags\[1\]\.id: duplicate"):
        TagMap.from_dict(d)
    with pytest.raises(SchemaError, match="size"):
        TagMap.from_dict({**d, "tags": [{**d["tags"][0], "size": 0}]})


def _surveyed_map_doc() -> dict:
    return {"schema": "seapose.tagmap/1", "family": "tag36h11", "tags": [
        {"id": 3, "size": 0.124, "position": [1.0, 2.0, 0.0], "orientation_wxyz": [1.0, 0.0, 0.0, 0.0],
         "sigma_position_m": [0.0004, 0.0005, 0.0009], "sigma_orientation_rad": [0.001, 0.0012, 0.0004]},
        {"id": 4, "size": 0.124, "position": [1.5, 2.0, 0.0], "orientation_wxyz": [1.0, 0.0, 0.0, 0.0],
         "surveyed_by": "someone"}]}


def test_tagmap_sigmas_round_trip_and_stay_optional():
    d = _surveyed_map_doc()
    tm = TagMap.from_dict(json.loads(json.dumps(d)))
    t3, t4 = tm.tags
    assert t3.sigma_position_m == (0.0004, 0.0005, 0.0009)
    assert t3.sigma_orientation_rad == (0.001, 0.0012, 0.0004)
    assert t4.sigma_position_m is None and t4.sigma_orientation_rad is None
    again = tm.to_dict()
    assert again["tags"][0]["sigma_position_m"] == d["tags"][0]["sigma_position_m"]
    assert again["tags"][0]["sigma_orientation_rad"] == d["tags"][0]["sigma_orientation_rad"]
    assert "sigma_position_m" not in again["tags"][1]  # a map without sigmas stays as documented
    assert "surveyed_by" not in again["tags"][1]  # unknown keys are ignored, as readers must
    assert TagMap.from_dict(again).to_dict() == again


@pytest.mark.parametrize("key, value, field", [
    ("sigma_position_m", [0.1, 0.1], "tags[0].sigma_position_m"),
    ("sigma_position_m", [0.1, -0.1, 0.1], "tags[0].sigma_position_m[1]"),
    ("sigma_orientation_rad", [0.1, float("nan"), 0.1], "tags[0].sigma_orientation_rad[1]"),
    ("sigma_orientation_rad", "small", "tags[0].sigma_orientation_rad"),
])
def test_tagmap_bad_sigmas_are_refused_naming_the_field(key, value, field):
    d = _surveyed_map_doc()
    d["tags"][0][key] = value
    with pytest.raises(SchemaError) as exc:
        TagMap.from_dict(d)
    assert exc.value.field == field
