"""The calibration.json and tagmap.json data model (DESIGN.md "Files"): the one source of their shape.

``Calibration.from_dict`` / ``TagMap.from_dict`` refuse bad input with a
``SchemaError`` that names the field (``camera.K[0][0]: must be > 0``); ``to_dict``
gives back exactly the documented JSON. Loading also accepts Adafruit's legacy
BNO055 file, a bare list of 22 ints. ``calibration_store.json_schema`` writes the
same shapes as JSON Schema (the API's OpenAPI components) from the constants here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime

import numpy as np

from core.errors import SeaposeError
from core.geometry import Pose, quat_normalize
from core.tag_families import DEFAULT_FAMILY, FAMILY_NAMES, TagFamily, TagFamilyError, get_family

CALIBRATION_SCHEMA = "seapose.calibration/1"
TAGMAP_SCHEMA = "seapose.tagmap/1"
FLIPS = ("none", "vertical", "horizontal", "both")
DIST_MODELS = ("plumb_bob",)
N_OFFSETS = 22  # BNO055 registers 0x55..0x6A (datasheet 4.3.x, ACC_OFFSET_X_LSB..MAG_RADIUS_MSB)
LEVEL_KEYS = ("sys", "gyro", "accel", "mag")
LEVEL_MAX = 3  # calibration levels are 0..3 (datasheet 4.3.54 CALIB_STAT)
AXIS_CONFIG_MAX, AXIS_SIGN_MAX = 0x3F, 0x07  # AXIS_MAP_CONFIG / AXIS_MAP_SIGN (datasheet 3.4)
DEFAULT_AXIS_CONFIG, DEFAULT_AXIS_SIGN = 0x24, 0x00  # datasheet 3.4 default P1
DIST_LENGTHS = (4, 5, 8)  # OpenCV's plumb_bob coefficient counts
MAX_TIME_OFFSET_S = 1.0  # |extrinsics.time_offset_s|
QUAT_NORM_BOUNDS = (0.9, 1.1)  # a stored quaternion further from unit length is refused, not normalised
TAG_EDIT_FIELDS = ("id", "size", "position", "orientation_wxyz")  # what the API's tag add/edit takes

# The thesis's calibrated HQ camera at 640x480 (eq. 4.1) with a realistic wide-angle
# barrel distortion (its distortion coefficients were not published).
DEFAULT_K = ((620.48, 0.0, 310.75), (0.0, 619.31, 235.32), (0.0, 0.0, 1.0))
DEFAULT_DIST = (-0.28, 0.09, 0.0005, -0.0003, -0.012)


class SchemaError(SeaposeError, ValueError):
    """A calibration or tag-map document is malformed; ``field`` names where."""

    def __init__(self, field_name: str, problem: str):
        super().__init__(f"{field_name}: {problem}")
        self.field = field_name
        self.problem = problem


def _num(d, key: str, where: str, *, positive: bool = False) -> float:
    if key not in d:
        raise SchemaError(f"{where}.{key}" if where else key, "missing")
    v = d[key]
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise SchemaError(f"{where}.{key}" if where else key, f"must be a finite number, got {v!r}")
    if positive and v <= 0:
        raise SchemaError(f"{where}.{key}" if where else key, f"must be > 0, got {v!r}")
    return float(v)


def _vector(v, n: int, where: str) -> list[float]:
    if not isinstance(v, list | tuple) or len(v) != n:
        raise SchemaError(where, f"must be a list of {n} numbers, got {v!r}")
    out = []
    for i, x in enumerate(v):
        if isinstance(x, bool) or not isinstance(x, int | float) or not math.isfinite(x):
            raise SchemaError(f"{where}[{i}]", f"must be a finite number, got {x!r}")
        out.append(float(x))
    return out


def _quat(v, where: str) -> np.ndarray:
    q = np.array(_vector(v, 4, where))
    n = math.hypot(*q.tolist())  # no overflow warning on absurd input: it is refused below
    if not QUAT_NORM_BOUNDS[0] < n < QUAT_NORM_BOUNDS[1]:
        raise SchemaError(where, f"must be a unit quaternion [w, x, y, z], norm is {n:.4g}")
    return quat_normalize(q)


def _pose(d, where: str) -> Pose:
    if not isinstance(d, dict):
        raise SchemaError(where, "must be an object with position and orientation_wxyz")
    if "position" not in d:
        raise SchemaError(f"{where}.position", "missing")
    if "orientation_wxyz" not in d:
        raise SchemaError(f"{where}.orientation_wxyz", "missing")
    t = np.array(_vector(d["position"], 3, f"{where}.position"))
    q = _quat(d["orientation_wxyz"], f"{where}.orientation_wxyz")
    return Pose.from_quat(q, t)


@dataclass(frozen=True)
class CameraCalibration:
    """Intrinsics (OpenCV plumb_bob) of the frames the pipeline sees (after flip)."""

    image_size: tuple[int, int] = (640, 480)
    K: np.ndarray = field(default_factory=lambda: np.array(DEFAULT_K))
    dist: np.ndarray = field(default_factory=lambda: np.array(DEFAULT_DIST))
    model: str = "plumb_bob"
    rms_px: float | None = None
    flip: str = "none"
    extra: dict = field(default_factory=dict)  # other keys kept as they were ("...")

    def to_dict(self) -> dict:
        d = dict(self.extra)
        d.update({
            "image_size": [int(self.image_size[0]), int(self.image_size[1])],
            "K": [[float(v) for v in row] for row in self.K],
            "dist": [float(v) for v in self.dist],
            "model": self.model,
            "rms_px": None if self.rms_px is None else float(self.rms_px),
            "flip": self.flip,
        })
        return d

    @staticmethod
    def from_dict(d, where: str = "camera") -> CameraCalibration:
        if not isinstance(d, dict):
            raise SchemaError(where, "must be an object")
        size = d.get("image_size", [640, 480])
        if (not isinstance(size, list | tuple) or len(size) != 2
                or not all(isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in size)):
            raise SchemaError(f"{where}.image_size", f"must be [width, height] > 0, got {size!r}")
        K = d.get("K")
        if K is None:
            raise SchemaError(f"{where}.K", "missing")
        if not isinstance(K, list | tuple) or len(K) != 3:
            raise SchemaError(f"{where}.K", "must be a 3x3 matrix [[fx,0,cx],[0,fy,cy],[0,0,1]]")
        Km = np.array([_vector(row, 3, f"{where}.K[{i}]") for i, row in enumerate(K)])
        for (i, j), name in (((0, 0), "fx"), ((1, 1), "fy")):
            if Km[i, j] <= 0:
                raise SchemaError(f"{where}.K[{i}][{j}]", f"{name} must be > 0, got {Km[i, j]}")
        if not np.allclose(Km[2], [0, 0, 1]) or Km[1, 0] != 0:
            raise SchemaError(f"{where}.K[2]", "last row must be [0, 0, 1] and K[1][0] must be 0")
        dist = d.get("dist", [0.0] * 5)
        if not isinstance(dist, list | tuple) or len(dist) not in DIST_LENGTHS:
            raise SchemaError(f"{where}.dist", f"must be 4, 5 or 8 coefficients, got {dist!r}")
        distv = np.array(_vector(dist, len(dist), f"{where}.dist"))
        model = d.get("model", "plumb_bob")
        if model not in DIST_MODELS:
            raise SchemaError(f"{where}.model", f"must be one of {DIST_MODELS}, got {model!r}")
        rms = d.get("rms_px")
        if rms is not None:
            rms = _num(d, "rms_px", where)
            if rms < 0:
                raise SchemaError(f"{where}.rms_px", "must be >= 0")
        flip = d.get("flip", "none")
        if flip not in FLIPS:
            raise SchemaError(f"{where}.flip", f"must be one of {FLIPS}, got {flip!r}")
        known = {"image_size", "K", "dist", "model", "rms_px", "flip"}
        extra = {k: v for k, v in d.items() if k not in known}
        return CameraCalibration((int(size[0]), int(size[1])), Km, distv, model, rms, flip, extra)

    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    @property
    def cx(self) -> float:
        return float(self.K[0, 2])

    @property
    def cy(self) -> float:
        return float(self.K[1, 2])


@dataclass(frozen=True)
class ImuCalibration:
    """BNO055 offsets (0x55..0x6A), axis remap (0x41, 0x42) and the levels when saved."""

    bno055_offsets: bytes | None = None
    axis_config: int = DEFAULT_AXIS_CONFIG
    axis_sign: int = DEFAULT_AXIS_SIGN
    levels: dict = field(default_factory=lambda: dict.fromkeys(LEVEL_KEYS, 0))

    def to_dict(self) -> dict:
        return {
            "bno055_offsets": None if self.bno055_offsets is None else list(self.bno055_offsets),
            "axis_map": {"config": int(self.axis_config), "sign": int(self.axis_sign)},
            "levels": {k: int(self.levels.get(k, 0)) for k in LEVEL_KEYS},
        }

    @staticmethod
    def from_dict(d, where: str = "imu") -> ImuCalibration:
        if not isinstance(d, dict):
            raise SchemaError(where, "must be an object")
        offs = d.get("bno055_offsets")
        if offs is not None:
            offs = parse_offsets(offs, f"{where}.bno055_offsets")
        am = d.get("axis_map", {"config": DEFAULT_AXIS_CONFIG, "sign": DEFAULT_AXIS_SIGN})
        if not isinstance(am, dict):
            raise SchemaError(f"{where}.axis_map", "must be an object {config, sign}")
        cfg, sign = am.get("config", DEFAULT_AXIS_CONFIG), am.get("sign", DEFAULT_AXIS_SIGN)
        problem = axis_map_problem(cfg, sign)
        if problem is not None:
            raise SchemaError(f"{where}.axis_map.{problem[0]}", problem[1])
        lv = d.get("levels", {})
        if not isinstance(lv, dict):
            raise SchemaError(f"{where}.levels", "must be an object {sys, gyro, accel, mag}")
        levels = {}
        for k in LEVEL_KEYS:
            v = lv.get(k, 0)
            if not isinstance(v, int) or isinstance(v, bool) or not 0 <= v <= LEVEL_MAX:
                raise SchemaError(f"{where}.levels.{k}", f"must be an int 0..{LEVEL_MAX}, got {v!r}")
            levels[k] = v
        return ImuCalibration(offs, cfg, sign, levels)


def axis_map_problem(config, sign) -> tuple[str, str] | None:
    """(field, why) when ``config``/``sign`` are not a BNO055 AXIS_MAP_CONFIG/SIGN pair the chip takes
    (datasheet 3.4: X, Y and Z each placed on a distinct axis), else None. The one rule the
    calibration file, the driver and the emulator all apply."""
    if not isinstance(config, int) or isinstance(config, bool) or not 0 <= config <= AXIS_CONFIG_MAX:
        return "config", f"must be an int 0..{AXIS_CONFIG_MAX}, got {config!r}"
    if not isinstance(sign, int) or isinstance(sign, bool) or not 0 <= sign <= AXIS_SIGN_MAX:
        return "sign", f"must be an int 0..{AXIS_SIGN_MAX}, got {sign!r}"
    if sorted((config >> s) & 0x3 for s in (0, 2, 4)) != [0, 1, 2]:
        return "config", f"0x{config:02X} does not map X, Y, Z to distinct axes"
    return None


def parse_offsets(v, where: str) -> bytes:
    """22 ints 0..255 -> bytes, or a SchemaError naming the bad element."""
    if not isinstance(v, list | tuple) or len(v) != N_OFFSETS:
        n = len(v) if isinstance(v, list | tuple) else type(v).__name__
        raise SchemaError(where, f"must be a list of {N_OFFSETS} ints 0..255, got {n}")
    for i, x in enumerate(v):
        if not isinstance(x, int) or isinstance(x, bool) or not 0 <= x <= 255:
            raise SchemaError(f"{where}[{i}]", f"must be an int 0..255, got {x!r}")
    return bytes(v)


@dataclass(frozen=True)
class Extrinsics:
    """Camera-IMU mounting: ``T_imu_cam`` and the camera's clock offset (t_imu = t_cam + offset)."""

    T_imu_cam: Pose = field(default_factory=lambda: DEFAULT_T_IMU_CAM)
    time_offset_s: float = 0.0

    def to_dict(self) -> dict:
        return {"T_imu_cam": self.T_imu_cam.to_dict(), "time_offset_s": float(self.time_offset_s)}

    @staticmethod
    def from_dict(d, where: str = "extrinsics") -> Extrinsics:
        if not isinstance(d, dict):
            raise SchemaError(where, "must be an object")
        T = _pose(d["T_imu_cam"], f"{where}.T_imu_cam") if "T_imu_cam" in d else DEFAULT_T_IMU_CAM
        off = _num(d, "time_offset_s", where) if "time_offset_s" in d else 0.0
        if abs(off) > MAX_TIME_OFFSET_S:
            raise SchemaError(f"{where}.time_offset_s",
                              f"must be within +-{MAX_TIME_OFFSET_S:g} s, got {off}")
        return Extrinsics(T, off)


# Default mount: camera looking along the IMU's +x with image "down" along -z
# (a forward camera on a level housing): cam z = imu x, cam x = -imu y, cam y = -imu z.
DEFAULT_T_IMU_CAM = Pose(
    np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]), np.array([0.0, 0.0, 0.0])
)


@dataclass(frozen=True)
class Calibration:
    """The whole rig's calibration.json."""

    camera: CameraCalibration = field(default_factory=CameraCalibration)
    imu: ImuCalibration = field(default_factory=ImuCalibration)
    extrinsics: Extrinsics = field(default_factory=Extrinsics)
    saved_at: str | None = None

    def to_dict(self) -> dict:
        return {
            "schema": CALIBRATION_SCHEMA,
            "saved_at": self.saved_at,
            "imu": self.imu.to_dict(),
            "camera": self.camera.to_dict(),
            "extrinsics": self.extrinsics.to_dict(),
        }

    def stamped(self) -> Calibration:
        """A copy with ``saved_at`` set to now (UTC, ISO 8601)."""
        return replace(self, saved_at=datetime.now(UTC).isoformat(timespec="seconds"))

    @staticmethod
    def from_dict(d) -> Calibration:
        """Parse a calibration document; a bare list of 22 ints is Adafruit's legacy file."""
        if isinstance(d, list):
            return Calibration(imu=ImuCalibration(bno055_offsets=parse_offsets(d, "(legacy list)")))
        if not isinstance(d, dict):
            raise SchemaError("(document)", "must be a JSON object or Adafruit's list of 22 ints")
        schema = d.get("schema")
        if schema is None:
            raise SchemaError("schema", f"missing (expected {CALIBRATION_SCHEMA!r})")
        if schema != CALIBRATION_SCHEMA:
            raise SchemaError("schema", f"unknown version {schema!r} (expected {CALIBRATION_SCHEMA!r})")
        saved = d.get("saved_at")
        if saved is not None and not isinstance(saved, str):
            raise SchemaError("saved_at", "must be an ISO 8601 string")
        return Calibration(
            camera=CameraCalibration.from_dict(d["camera"]) if "camera" in d else CameraCalibration(),
            imu=ImuCalibration.from_dict(d["imu"]) if "imu" in d else ImuCalibration(),
            extrinsics=Extrinsics.from_dict(d["extrinsics"]) if "extrinsics" in d else Extrinsics(),
            saved_at=saved,
        )


@dataclass(frozen=True)
class Tag:
    """One tag of the map: ``T_world_tag`` and the black-square edge ``size`` (m).

    ``sigma_position_m`` and ``sigma_orientation_rad`` (optional, a surveyed map's) are the
    1-sigma of the pose along / about the world x, y, z axes.
    """

    id: int
    size: float
    T_world_tag: Pose
    sigma_position_m: tuple[float, float, float] | None = None
    sigma_orientation_rad: tuple[float, float, float] | None = None

    def corners_local(self) -> np.ndarray:
        """(4, 3) TL, TR, BR, BL corners in the tag's own frame (DESIGN.md: x right, y up, z out)."""
        h = self.size / 2.0
        return np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])

    def corners_world(self) -> np.ndarray:
        """(4, 3) TL, TR, BR, BL corners in world."""
        return self.T_world_tag.apply(self.corners_local())

    @staticmethod
    def from_dict(t, where: str = "tag", family: TagFamily | None = None) -> Tag:
        """One entry of a tag map's ``tags``; the id must be one of ``family``'s (default tag36h11)."""
        if not isinstance(t, dict):
            raise SchemaError(where, "must be an object")
        try:
            tid = (family or get_family(DEFAULT_FAMILY)).check_id(t.get("id"))
        except TagFamilyError as exc:
            raise SchemaError(f"{where}.id", str(exc)) from None
        size = _num(t, "size", where, positive=True)
        sig_p = _sigma(t, "sigma_position_m", where)
        sig_r = _sigma(t, "sigma_orientation_rad", where)
        return Tag(tid, size, _pose(t, where), sig_p, sig_r)

    def to_dict(self) -> dict:
        d = {"id": self.id, "size": self.size}
        d.update(self.T_world_tag.to_dict())
        if self.sigma_position_m is not None:
            d["sigma_position_m"] = [float(v) for v in self.sigma_position_m]
        if self.sigma_orientation_rad is not None:
            d["sigma_orientation_rad"] = [float(v) for v in self.sigma_orientation_rad]
        return d


def _sigma(t: dict, key: str, where: str) -> tuple[float, float, float] | None:
    """An optional per-axis 1-sigma (3 numbers >= 0) of a surveyed tag, or None when absent."""
    if key not in t or t[key] is None:
        return None
    v = _vector(t[key], 3, f"{where}.{key}")
    for i, x in enumerate(v):
        if x < 0:
            raise SchemaError(f"{where}.{key}[{i}]", f"must be >= 0, got {x!r}")
    return (v[0], v[1], v[2])


@dataclass(frozen=True)
class TagMap:
    """tagmap.json: tags of one family at known poses in the world frame."""

    family: str = DEFAULT_FAMILY
    tags: tuple[Tag, ...] = ()

    @property
    def tag_family(self) -> TagFamily:
        """The family's entry of ``core.tag_families.FAMILIES`` (id range, layout)."""
        return get_family(self.family)

    def by_id(self) -> dict[int, Tag]:
        return {t.id: t for t in self.tags}

    def to_dict(self) -> dict:
        return {"schema": TAGMAP_SCHEMA, "family": self.family,
                "tags": [t.to_dict() for t in self.tags]}

    @staticmethod
    def from_dict(d) -> TagMap:
        if not isinstance(d, dict):
            raise SchemaError("(document)", "must be a JSON object")
        schema = d.get("schema")
        if schema != TAGMAP_SCHEMA:
            raise SchemaError("schema", f"must be {TAGMAP_SCHEMA!r}, got {schema!r}")
        fam = d.get("family")
        try:
            family = get_family(fam)
        except TagFamilyError:
            raise SchemaError("family", f"must be one of {', '.join(FAMILY_NAMES)}, got {fam!r}") from None
        tags_in = d.get("tags")
        if not isinstance(tags_in, list):
            raise SchemaError("tags", "must be a list")
        tags, seen = [], set()
        for i, t in enumerate(tags_in):
            where = f"tags[{i}]"
            if isinstance(t, dict) and type(t.get("id")) is int and t["id"] in seen:
                raise SchemaError(f"{where}.id", f"duplicate id {t['id']}")
            tags.append(Tag.from_dict(t, where, family))
            seen.add(tags[-1].id)
        return TagMap(fam, tuple(tags))

    def check_id(self, tag_id: object, where: str = "id") -> int:
        """``tag_id`` if it is an id of this map's family, else a SchemaError naming the family's range."""
        try:
            return self.tag_family.check_id(tag_id)
        except TagFamilyError as exc:
            raise SchemaError(where, str(exc)) from None

    def edited_tag(self, body: dict, tag_id: int) -> Tag:
        """The tag ``tag_id`` after the API's add/edit ``body`` (``TAG_EDIT_FIELDS``, each optional
        when the map already has the tag: the rest is kept; a new pose drops survey sigmas)."""
        base = self.by_id().get(self.check_id(tag_id))
        extra = set(body) - set(TAG_EDIT_FIELDS)
        if extra:
            raise SchemaError(sorted(extra)[0], f"unknown field; allowed: {sorted(TAG_EDIT_FIELDS)}")
        if "id" in body and body["id"] != tag_id:
            raise SchemaError("id", f"must match the tag id in the URL ({tag_id})")
        merged = {} if base is None else {"size": base.size, **base.T_world_tag.to_dict()}
        merged.update({k: body[k] for k in TAG_EDIT_FIELDS[1:] if k in body})
        size = _num(merged, "size", "", positive=True)
        return Tag(tag_id, size, _pose(merged, "tag"))

