"""core.tag_families: the table, the library's code tables drawn upright, read back by the detector."""

from __future__ import annotations

import apriltag
import cv2
import numpy as np
import pytest

from calibration_store.schema import SchemaError, TagMap
from core.tag_families import BLACK, FAMILIES, FAMILY_NAMES, TagFamilyError, get_family

EXPECTED = {"tag36h11", "tag25h9", "tag16h5", "tagStandard41h12", "tagStandard52h13", "tagCircle21h7",
            "tagCircle49h12", "tagCustom48h12"}


def test_every_apriltag3_family_is_in_the_table():
    assert set(FAMILY_NAMES) == EXPECTED
    assert FAMILIES["tag36h11"].n_codes == 587 and FAMILIES["tag16h5"].n_codes == 30


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_drawn_tags_decode_with_the_corners_on_the_tag_edge(name):
    fam = get_family(name)
    det = apriltag.apriltag(name)
    px = 12
    for tid in (0, 1, fam.max_id // 3, fam.max_id):
        img = np.kron(np.where(fam.cells(tid) == BLACK, 0, 255).astype(np.uint8), np.ones((px, px), np.uint8))
        pad = 2 * px
        img = np.pad(img, pad, constant_values=255)
        found = det.detect(img)
        assert [d["id"] for d in found] == [tid]
        lo = pad + (fam.total_width - fam.width_at_border) // 2 * px
        hi = lo + fam.width_at_border * px
        # library corners lb, rb, rt, lt (pixel-corner convention): the upright tag, y down
        want = np.array([[lo, hi], [hi, hi], [hi, lo], [lo, lo]], float)
        np.testing.assert_allclose(found[0]["lb-rb-rt-lt"], want, atol=1e-6)


def test_tag36h11_is_opencvs_pattern_turned_back_by_180_degrees():
    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
    for tid in (0, 7, 586):
        aruco = cv2.aruco.generateImageMarker(dictionary, tid, 8, borderBits=1) == 0
        assert (FAMILIES["tag36h11"].cells(tid)[1:-1, 1:-1] == BLACK).tolist() == np.rot90(aruco, 2).tolist()


def test_ids_and_names_are_checked():
    with pytest.raises(TagFamilyError, match="0..29"):
        get_family("tag16h5").check_id(30)
    with pytest.raises(TagFamilyError, match="tagCircle21h7"):
        get_family("tag99h1")
    with pytest.raises(TagFamilyError):
        get_family("tag25h9").check_id(True)


def _map(family: str, tid: int) -> dict:
    return {"schema": "seapose.tagmap/1", "family": family,
            "tags": [{"id": tid, "size": 0.1555, "position": [0, 0, 0], "orientation_wxyz": [1, 0, 0, 0]}]}


def test_tag_map_ids_follow_the_family():
    assert TagMap.from_dict(_map("tag16h5", 29)).tag_family.name == "tag16h5"
    assert TagMap.from_dict(_map("tagCircle49h12", 65534)).tags[0].id == 65534
    with pytest.raises(SchemaError, match=r"tags\[0\]\.id: must be a tag16h5 id 0..29"):
        TagMap.from_dict(_map("tag16h5", 30))
    with pytest.raises(SchemaError, match="family"):
        TagMap.from_dict(_map("tag36h10", 0))
