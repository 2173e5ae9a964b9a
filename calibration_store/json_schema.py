"""The calibration.json and tagmap.json shapes of ``calibration_store.schema`` as JSON Schema.

Built from the same constants and tables that ``Calibration.from_dict`` and
``TagMap.from_dict`` check (and ``core.tag_families`` for the ids), so the API's
OpenAPI components cannot drift from the validation: what these schemas refuse,
``from_dict`` refuses (tests/calibration_store/test_json_schema.py holds them to it).
``from_dict`` also refuses what JSON Schema cannot say: a quaternion off unit length,
a repeated tag id, an integral float (``640.0``) where an int is due.
"""

from __future__ import annotations

import logging

from calibration_store.schema import (
    AXIS_CONFIG_MAX,
    AXIS_SIGN_MAX,
    CALIBRATION_SCHEMA,
    DIST_LENGTHS,
    DIST_MODELS,
    FLIPS,
    LEVEL_KEYS,
    LEVEL_MAX,
    MAX_TIME_OFFSET_S,
    N_OFFSETS,
    QUAT_NORM_BOUNDS,
    TAG_EDIT_FIELDS,
    TAGMAP_SCHEMA,
    axis_map_problem,
)
from core.tag_families import FAMILIES, FAMILY_NAMES, TagFamily

log = logging.getLogger(__name__)


def _numbers(n: int, item: dict | None = None, desc: str | None = None) -> dict:
    out = {"type": "array", "items": item or {"type": "number"}, "minItems": n, "maxItems": n}
    return out | ({"description": desc} if desc else {})


def _int_range(lo: int, hi: int) -> dict:
    return {"type": "integer", "minimum": lo, "maximum": hi}


def tag_id_schema(family: TagFamily | None = None) -> dict:
    """An id of ``family``, or (None) of any family: the largest range, each family's in the text."""
    if family is not None:
        return _int_range(0, family.max_id) | {"description": f"a {family.name} id {family.id_range}"}
    ranges = ", ".join(f"{f.name} {f.id_range}" for f in FAMILIES.values())
    return _int_range(0, max(f.max_id for f in FAMILIES.values())) | {
        "description": f"id of the tag map's family: {ranges}"}


def json_schemas() -> dict[str, dict]:
    """JSON Schema (2020-12, as OpenAPI 3.1 takes it) of each document and its parts, by
    component name; ``$ref`` between them point into ``#/components/schemas/``."""
    ref = "#/components/schemas/"
    quat = _numbers(4, desc=f"[w, x, y, z], unit length (norm within {QUAT_NORM_BOUNDS})")
    pose = {"type": "object", "required": ["position", "orientation_wxyz"], "additionalProperties": True,
            "properties": {"position": _numbers(3, desc="m"), "orientation_wxyz": quat}}
    positive = {"type": "number", "exclusiveMinimum": 0}
    zero, number = {"const": 0}, {"type": "number"}
    axis_configs = [c for c in range(AXIS_CONFIG_MAX + 1) if axis_map_problem(c, 0) is None]
    camera = {
        "type": "object", "required": ["K"], "additionalProperties": True,  # other keys are kept
        "description": "intrinsics of the frames the pipeline sees (after the flip)",
        "properties": {
            "image_size": _numbers(2, {"type": "integer", "exclusiveMinimum": 0}, "[width, height] px"),
            "K": {"type": "array", "minItems": 3, "maxItems": 3,
                  "description": "[[fx,0,cx],[0,fy,cy],[0,0,1]] px",
                  "prefixItems": [_numbers(3) | {"prefixItems": [positive, number, number]},
                                  _numbers(3) | {"prefixItems": [zero, positive, number]},
                                  {"const": [0, 0, 1]}]},
            "dist": {"type": "array", "items": number,
                     "anyOf": [{"minItems": n, "maxItems": n} for n in DIST_LENGTHS],
                     "description": "k1, k2, p1, p2[, k3[, k4, k5, k6]]"},
            "model": {"enum": list(DIST_MODELS)},
            "rms_px": {"type": ["number", "null"], "minimum": 0},
            "flip": {"enum": list(FLIPS)}}}
    imu = {"type": "object", "additionalProperties": True, "properties": {
        "bno055_offsets": {"oneOf": [{"type": "null"}, {"$ref": ref + "Bno055Offsets"}]},
        "axis_map": {"type": "object", "additionalProperties": True, "properties": {
            "config": {"enum": axis_configs,
                       "description": "AXIS_MAP_CONFIG (0x41): X, Y, Z on distinct axes"},
            "sign": _int_range(0, AXIS_SIGN_MAX) | {"description": "AXIS_MAP_SIGN (0x42)"}}},
        "levels": {"type": "object", "additionalProperties": True,
                   "properties": {k: _int_range(0, LEVEL_MAX) for k in LEVEL_KEYS}}}}
    extrinsics = {"type": "object", "additionalProperties": True, "properties": {
        "T_imu_cam": {"$ref": ref + "Pose"},
        "time_offset_s": {"type": "number", "minimum": -MAX_TIME_OFFSET_S, "maximum": MAX_TIME_OFFSET_S,
                          "description": "t_imu = t_cam + offset, s"}}}
    calibration = {"type": "object", "required": ["schema"], "additionalProperties": True, "properties": {
        "schema": {"const": CALIBRATION_SCHEMA}, "saved_at": {"type": ["string", "null"]},
        "imu": {"$ref": ref + "ImuCalibration"}, "camera": {"$ref": ref + "CameraCalibration"},
        "extrinsics": {"$ref": ref + "Extrinsics"}}}
    sigma = {"oneOf": [{"type": "null"}, _numbers(3, {"type": "number", "minimum": 0})]}
    tag = {"type": "object", "required": ["id", "size", "position", "orientation_wxyz"],
           "additionalProperties": True, "properties": {
               "id": tag_id_schema(), "size": positive | {"description": "black-square edge, m"},
               "position": _numbers(3, desc="m, world frame"), "orientation_wxyz": quat,
               "sigma_position_m": sigma | {"description": "1-sigma along world x, y, z, m"},
               "sigma_orientation_rad": sigma | {"description": "1-sigma about world x, y, z, rad"}}}
    # the id range follows the map's family: one if/then a family, from core.tag_families
    by_family = [{"if": {"properties": {"family": {"const": f.name}}}, "then": {"properties": {"tags": {
        "items": {"properties": {"id": {"maximum": f.max_id}}}}}}} for f in FAMILIES.values()]
    tagmap = {"type": "object", "required": ["schema", "family", "tags"], "additionalProperties": True,
              "description": "tags of one family at known poses in the world frame; ids unique",
              "properties": {"schema": {"const": TAGMAP_SCHEMA}, "family": {"enum": list(FAMILY_NAMES)},
                             "tags": {"type": "array", "items": {"$ref": ref + "Tag"}}},
              "allOf": by_family}
    tag_edit = {"type": "object", "additionalProperties": False,
                "description": "a tag to add (size and pose required) or the fields of one to change",
                "properties": {k: tag["properties"][k] for k in TAG_EDIT_FIELDS}}
    return {
        "Pose": pose, "CameraCalibration": camera, "ImuCalibration": imu, "Extrinsics": extrinsics,
        "Bno055Offsets": _numbers(N_OFFSETS, _int_range(0, 255), "registers 0x55..0x6A"),
        "Calibration": calibration, "Tag": tag, "TagMap": tagmap, "TagEdit": tag_edit,
    }
