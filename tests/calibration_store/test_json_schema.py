"""The JSON Schema of calibration.json and tagmap.json agrees with ``from_dict``: what the schema
refuses, ``from_dict`` refuses; what ``from_dict`` alone refuses is one of the rules JSON Schema
cannot say (a quaternion's norm, a repeated id, an integral float where an int is due)."""

from __future__ import annotations

import json

import pytest

from calibration_store.json_schema import json_schemas, tag_id_schema
from calibration_store.schema import TAG_EDIT_FIELDS, Calibration, SchemaError, TagMap
from core.tag_families import FAMILIES

SEMANTIC = ("unit quaternion", "duplicate id")  # problems from_dict names, beyond JSON Schema


def full_calibration() -> dict:
    d = Calibration().to_dict()
    d["imu"]["bno055_offsets"] = list(range(22))
    d["camera"]["rms_px"] = 0.3
    d["saved_at"] = "2026-01-01T00:00:00+00:00"
    return d


def full_tagmap(family: str = "tag36h11") -> dict:
    tag = {"id": 3, "size": 0.1, "position": [1.0, 2.0, 0.5], "orientation_wxyz": [1.0, 0.0, 0.0, 0.0],
           "sigma_position_m": [0.01, 0.01, 0.02], "sigma_orientation_rad": [0.001, 0.002, 0.003]}
    return {"schema": "seapose.tagmap/1", "family": family, "tags": [tag, dict(tag, id=4)]}


def _py_verdict(parse, doc) -> SchemaError | None:
    try:
        parse(doc)
    except SchemaError as exc:
        return exc
    return None


def _integral_float(cases, value) -> bool:
    return any(isinstance(v, float) and v.is_integer() for _, v in cases.tree(value))


@pytest.mark.parametrize(("name", "parse", "good"), [
    ("Calibration", Calibration.from_dict, full_calibration()),
    ("TagMap", TagMap.from_dict, full_tagmap()),
    ("TagMap", TagMap.from_dict, full_tagmap("tag16h5")),
], ids=["calibration", "tagmap", "tagmap-16h5"])
def test_schema_and_from_dict_agree_on_every_variant(schema_cases, name, parse, good):
    v = schema_cases.validator(name)
    assert v.is_valid(good) and _py_verdict(parse, good) is None
    n_refused = 0
    for path, r, doc in schema_cases.variants(good):
        err = _py_verdict(parse, doc)
        where = f"{'.'.join(map(str, path))} = {r!r}"
        if not v.is_valid(doc):
            assert err is not None, f"the schema refuses {where}, from_dict takes it"
            n_refused += 1
        elif err is not None:
            assert any(s in err.problem for s in SEMANTIC) or _integral_float(schema_cases, r), \
                f"from_dict refuses {where} ({err}), the schema takes it"
    assert n_refused > 100  # the corpus does reach the schema's rules


def test_legacy_offsets_list_agrees(schema_cases):
    v = schema_cases.validator("Bno055Offsets")
    for doc in (list(range(22)), list(range(21)), list(range(23)), [256] * 22, [-1] * 22, [True] * 22):
        assert v.is_valid(doc) == (_py_verdict(Calibration.from_dict, doc) is None), doc


def test_tag_edit_schema_is_what_the_map_edit_takes(schema_cases):
    v = schema_cases.validator("TagEdit")
    tm = TagMap.from_dict(full_tagmap())
    body = {"id": 3, "size": 0.2, "position": [0, 0, 1], "orientation_wxyz": [1, 0, 0, 0]}
    assert set(json_schemas()["TagEdit"]["properties"]) == set(TAG_EDIT_FIELDS)
    assert v.is_valid(body) and tm.edited_tag(body, 3).size == 0.2
    assert tm.edited_tag({"size": 0.3}, 4).T_world_tag.to_dict() == tm.by_id()[4].T_world_tag.to_dict()
    for where, bad in schema_cases.refused("TagEdit", body):
        with pytest.raises(SchemaError):
            tm.edited_tag(bad, 3)
            pytest.fail(f"edited_tag takes {where}")


def test_family_ranges_come_from_the_table(schema_cases):
    v = schema_cases.validator("TagMap")
    for fam in FAMILIES.values():
        doc = full_tagmap(fam.name)
        doc["tags"][0]["id"] = fam.max_id
        assert v.is_valid(doc) and TagMap.from_dict(doc)
        doc["tags"][0]["id"] = fam.max_id + 1
        assert not v.is_valid(doc)
        with pytest.raises(SchemaError, match=fam.id_range):
            TagMap.from_dict(doc)
        assert tag_id_schema(fam)["maximum"] == fam.max_id
    assert tag_id_schema()["maximum"] == max(f.max_id for f in FAMILIES.values())


def test_documents_round_trip_through_the_schema(schema_cases):
    """to_dict of a parsed document is valid against the schema (what the server hands out)."""
    assert schema_cases.validator("Calibration").is_valid(Calibration.from_dict(full_calibration()).to_dict())
    assert schema_cases.validator("TagMap").is_valid(TagMap.from_dict(full_tagmap()).to_dict())
    json.dumps(json_schemas())  # plain JSON, publishable as it is
