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
