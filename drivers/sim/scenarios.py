"""Named simulated scenes: a tag map, a backdrop, a camera trajectory, a duration, a camera and water.

- ``tank``: 35 tags on a pool floor (z = 0, faces up) in a 3 m x 2 m grid; a lawnmower
  survey looking down at 1.2-1.8 m altitude, ~0.3 m/s, that leaves the tag field twice
  (3-6 s each with no tag in view); one loop is the default duration and the
  trajectory repeats exactly after it.
- ``tank_murky``: ``tank`` with water effects on.
- ``turbid``: turbid coastal water (``drivers.sim.water.TURBID``: red/green/blue attenuated by
  1.1/0.5/0.7 per metre, strong backscatter, noise 6/255, a short exposure) over a sparse floor
  field of 14 faded tags (print contrast 40-85 %) seen from 1.7-2.5 m: far tags barely
  readable, long spells with one tag in view, and the same two 3-6 s excursions as ``tank``.
- ``turbid_wall``: a wall inspection in the same water, 1.4-2.6 m from a wall of six faded
  tags, sweeping sideways so that one tag at the field's edge is often all there is.
- ``bench``: four tags on a wall (wall vertical, world z up) and a hand-held camera
  0.7-1.3 m in front of it, wobbling.
- ``survey``, ``survey_true``: tags on a floor and on a wall (see ``_survey``), a 60 s sweep; the
  recording of ``survey`` carries a hand-measured map (tags off by up to 5 cm and 3 deg but the
  reference tag 5, two tags missing), ``survey_true`` the true one.
- ``extrinsics``: a 5 x 4 tag wall and a camera rotated about all three axes (+-25-30 deg)
  and moved +-0.15 m, for camera-IMU extrinsic calibration; 45 s.

``seed`` changes small things only (attitude wobble phases, altitude profile, row
offsets of the survey), so a seed repeats a run exactly and the tag map stays the same.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from calibration_store.schema import CameraCalibration, Tag, TagMap
from core.geometry import Pose, exp_so3, rpy_to_rotmat
from drivers.sim.imu_model import ImuNoiseParams
from drivers.sim.render import TexturedPlane
from drivers.sim.trajectory import (
    R_BODY_CAM_DOWN,
    R_BODY_CAM_FORWARD,
    BodyTrajectory,
    PeriodicSpline,
    SineSum,
    SumPath,
    Trajectory,
    smooth_closed_path,
)
from drivers.sim.water import MURKY, TURBID, WaterOptions
from drivers.sim.world import BLACK, WHITE, tag_planes, textured_rect

log = logging.getLogger(__name__)

TAG_SIZE_M = 0.124
SCENARIOS = ("tank", "tank_murky", "turbid", "turbid_wall", "bench", "extrinsics", "survey", "survey_true")

# World rotation of a tag on a wall at y = 0 facing -y (towards a viewer at y < 0):
# tag x = world x, tag y = world z (up), tag z = world -y.
R_WORLD_WALLTAG = np.column_stack([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


@dataclass(frozen=True, eq=False)
class Scenario:
    """A simulated scene.

    Attributes
    ----------
    name : str
    tagmap : TagMap
    trajectory : Trajectory
        Exact camera motion (``state(t)``, t in s from the start).
    duration_s : float
        Default run length, s.
    camera : CameraCalibration
        Intrinsics the frames are rendered with.
    backdrop : tuple of TexturedPlane
        Floor/walls, drawn before the tags.
    water : WaterOptions
        The water used when water effects are on.
    water_on : bool
        Whether water effects are on by default.
    background : int
        Grey level of open water (rays that hit nothing).
    loop_period_s : float or None
        The trajectory repeats with this period.
    recorded_tagmap : TagMap or None
        The map the rig reports when it is not the true one drawn (a hand-measured one).
    tag_contrast : tuple of float or None
        Print contrast ``(white - black) / white`` of each tag, in map order (faded or fouled
        tags); None: the sharp print of ``drivers.sim.world``.
    imu_noise : ImuNoiseParams or None
        The simulated BNO055's errors (None: ``ImuNoiseParams()``, the errors the EKF models).
    """

    name: str
    tagmap: TagMap
    trajectory: Trajectory
    duration_s: float
    camera: CameraCalibration = field(default_factory=CameraCalibration)
    backdrop: tuple[TexturedPlane, ...] = ()
    water: WaterOptions = field(default_factory=WaterOptions)
    water_on: bool = False
    background: int = 90
    loop_period_s: float | None = None
    tag_contrast: tuple[float, ...] | None = None
    imu_noise: ImuNoiseParams | None = None
    # The map the rig hands out (and a recording carries) when it is not the true one drawn
    # (``tagmap``): a hand-measured map, for surveys. None: the true map.
    recorded_tagmap: TagMap | None = None

    def planes(self) -> list[TexturedPlane]:
        """Everything to draw, in drawing order (cached: the planes keep their texture pyramids)."""
        cached = self.__dict__.get("_planes")
        if cached is None:
            tags = tag_planes(self.tagmap)
            if self.tag_contrast is not None:
                tags = [_faded(p, c) for p, c in zip(tags, self.tag_contrast, strict=True)]
            cached = list(self.backdrop) + tags
            object.__setattr__(self, "_planes", cached)
        return cached


def _faded(plane: TexturedPlane, contrast: float) -> TexturedPlane:
    """``plane`` (a printed tag) with its black raised so that ``(white - black) / white = contrast``."""
    k = WHITE * contrast / (WHITE - BLACK)
    tex = (WHITE - (WHITE - plane.texture.astype(np.float32)) * k).round().astype(np.uint8)
    return TexturedPlane(tex, plane.T_world_plane, plane.width_m, plane.height_m)


def _wobble(rng: np.random.Generator, offset, amps_deg: np.ndarray, freqs_hz: np.ndarray) -> SineSum:
    """Roll/pitch/yaw sines (rad) with seeded phases: amps_deg (n, 3), freqs_hz (n,)."""
    phases = rng.uniform(0, 2 * np.pi, size=amps_deg.shape)
    return SineSum(np.asarray(offset, float), np.deg2rad(amps_deg), np.asarray(freqs_hz, float), phases)


def _tank_tagmap() -> TagMap:
    placement = np.random.default_rng(20261213)  # fixed: the map does not change with the seed
    tags = []
    for i, (y, x) in enumerate((y, x) for y in np.arange(5) * 0.5 for x in np.arange(7) * 0.5):
        yaw = placement.uniform(-np.pi, np.pi)
        tags.append(Tag(i, TAG_SIZE_M, Pose(rpy_to_rotmat(0.0, 0.0, yaw), np.array([x, y, 0.0]))))
    return TagMap(tags=tuple(tags))


def _tank(seed: int, water_on: bool, *, altitude_m: float = 1.5, altitude_amp_m: float = 0.22,
          name: str | None = None, tagmap: TagMap | None = None, water: WaterOptions | None = None,
          tag_contrast: tuple[float, ...] | None = None, imu_noise: ImuNoiseParams | None = None
          ) -> Scenario:
    rng = np.random.default_rng(seed)
    dy = rng.uniform(-0.02, 0.02, size=4)
    rows = np.array([0.0, 0.68, 1.34, 2.0]) + dy
    x_lo, x_hi = -0.3, 3.3
    # Lawnmower over the 3 x 2 m field; two excursions off it (past x_hi on row 3, past x_lo on row 4).
    out_hi, out_lo = 3.9, -0.9
    waypoints = np.array([
        [x_lo, rows[0]], [x_hi, rows[0]],
        [x_hi, rows[1]], [x_lo, rows[1]],
        [x_lo, rows[2]], [out_hi, rows[2]],
        [out_hi, rows[3]], [x_lo, rows[3]],
        [out_lo, rows[3]], [out_lo, rows[3] - 0.4],
        [-0.2, rows[3] - 0.9], [-0.2, rows[0]],
    ])
    times, xy = smooth_closed_path(waypoints, 0.3, corner_sigma_m=0.22, knot_dt_s=0.5)
    period = float(times[-1])
    f0 = 1.0 / period  # every sine below is a harmonic of the loop, so the loop closes exactly
    xyz = np.column_stack([xy, np.zeros(len(xy))])
    # The large, slow parts (altitude, yaw) have fixed phases so that the off-field windows keep
    # their length for every seed; the seed changes the faster wobble.
    altitude = SineSum(
        np.array([0.0, 0.0, altitude_m]),
        np.array([[0.0, 0.0, altitude_amp_m], [0.0, 0.0, rng.uniform(0.04, 0.06)]]),
        np.array([3 * f0, 11 * f0]),
        np.array([[0.0, 0.0, 0.3], [0.0, 0.0, rng.uniform(0, 2 * np.pi)]]),
    )
    position = SumPath((PeriodicSpline(times, xyz), altitude))
    slow_yaw = SineSum(np.zeros(3), np.deg2rad([[0.0, 0.0, 10.0]]), np.array([2 * f0]),
                       np.array([[0.0, 0.0, 1.0]]))
    amps = np.array([[3.0, 2.5, 0.0], [1.5, 2.0, 0.0], [0.6, 0.6, 0.0], [0.0, 0.0, 3.0]])
    freqs = np.array([13, 23, 61, 9]) * f0
    attitude = SumPath((slow_yaw, _wobble(rng, [0.0, 0.0, rng.uniform(-0.03, 0.03)], amps, freqs)))
    traj = BodyTrajectory(position, attitude, R_BODY_CAM_DOWN, period_s=period)
    floor = _tank_floor()
    if water is None:
        water = MURKY if water_on else WaterOptions()
    return Scenario(
        name=name or ("tank_murky" if water_on else "tank"), tagmap=tagmap or _tank_tagmap(),
        trajectory=traj, duration_s=period, backdrop=(floor,), water=water,
        water_on=water_on, background=90, loop_period_s=period, tag_contrast=tag_contrast,
        imu_noise=imu_noise,
    )


# The sparse turbid field: 14 of the tank's 35 grid places (fixed), so that from 2 m up one to
# three tags are in view and often only one, at the image's edge.
_TURBID_FLOOR_IDS = (0, 3, 6, 8, 12, 15, 17, 20, 22, 26, 28, 30, 32, 34)


def _contrasts(n: int, seed: int, lo: float = 0.40, hi: float = 0.85) -> tuple[float, ...]:
    """Fixed per-tag print contrasts between ``lo`` and ``hi`` (the map's, not the run's)."""
    return tuple(float(c) for c in np.random.default_rng(seed).uniform(lo, hi, size=n))


def _turbid(seed: int) -> Scenario:
    full = _tank_tagmap()
    tagmap = TagMap(tags=tuple(t for t in full.tags if t.id in _TURBID_FLOOR_IDS))
    return _tank(seed, True, altitude_m=2.1, altitude_amp_m=0.35, name="turbid", tagmap=tagmap,
                 water=TURBID, tag_contrast=_contrasts(len(tagmap.tags), 20261216),
                 imu_noise=ImuNoiseParams.datasheet())


def _turbid_wall(seed: int) -> Scenario:
    rng = np.random.default_rng(seed)
    tagmap = _wall_tagmap(3, 2, 0.9)
    # Sideways sweeps along the wall, 1.4-2.6 m off it, past its ends (only an edge tag, or none).
    pos = SineSum(
        np.array([0.0, -2.0, 0.0]),
        np.array([[1.6, 0.0, 0.0], [0.0, 0.6, 0.0], [0.0, 0.0, 0.25], [0.02, 0.02, 0.02]]),
        np.array([0.035, 0.05, 0.09, 0.9]),
        rng.uniform(0, 2 * np.pi, size=(4, 3)),
    )
    amps = np.array([[4.0, 0.0, 0.0], [0.0, 6.0, 0.0], [0.0, 0.0, 12.0], [0.5, 0.5, 0.5]])
    attitude = _wobble(rng, [0.0, 0.0, np.pi / 2], amps, np.array([0.11, 0.07, 0.05, 1.3]))
    traj = BodyTrajectory(pos, attitude, R_BODY_CAM_FORWARD)
    return Scenario(name="turbid_wall", tagmap=tagmap, trajectory=traj, duration_s=60.0,
                    backdrop=(_wall(5.0, 2.4),), water=TURBID, water_on=True, background=70,
                    tag_contrast=_contrasts(len(tagmap.tags), 20261217), imu_noise=ImuNoiseParams.datasheet())


@lru_cache(maxsize=1)
def _tank_floor() -> TexturedPlane:
    """The pool floor (shared by every tank scenario, so its texture pyramid is built once)."""
    floor = textured_rect(Pose.identity(), 11.5, 8.0, seed=7, texel_m=0.006, mean=118.0, std=20.0)
    return TexturedPlane(floor.texture, Pose(np.eye(3), np.array([1.5, 1.0, 0.0])), 11.5, 8.0)


def _wall_tagmap(cols: int, rows: int, pitch_m: float, z0: float = 0.0) -> TagMap:
    tags = []
    for r in range(rows):
        for c in range(cols):
            x = (c - (cols - 1) / 2) * pitch_m
            z = z0 + ((rows - 1) / 2 - r) * pitch_m
            tags.append(Tag(r * cols + c, TAG_SIZE_M, Pose(R_WORLD_WALLTAG, np.array([x, 0.0, z]))))
    return TagMap(tags=tuple(tags))


@lru_cache(maxsize=4)
def _wall(width_m: float, height_m: float) -> TexturedPlane:
    wall = textured_rect(Pose.identity(), width_m, height_m, seed=11, texel_m=0.004, mean=140.0, std=18.0)
    # 1 mm behind the tags' plane, so painter's order is also the physical one
    return TexturedPlane(wall.texture, Pose(R_WORLD_WALLTAG, np.array([0.0, 0.001, 0.0])), width_m, height_m)


def _bench(seed: int) -> Scenario:
    rng = np.random.default_rng(seed)
    tagmap = _wall_tagmap(2, 2, 0.30)
    # hand-held: slow drift in range and sideways, plus tremor
    pos = SineSum(
        np.array([0.0, -1.0, 0.0]),
        np.array([[0.08, 0.0, 0.0], [0.0, 0.22, 0.0], [0.0, 0.0, 0.06], [0.01, 0.01, 0.01]]),
        np.array([0.07, 0.05, 0.11, 1.3]),
        rng.uniform(0, 2 * np.pi, size=(4, 3)),
    )
    amps = np.array([[3.0, 0.0, 0.0], [0.0, 3.0, 0.0], [0.0, 0.0, 4.0], [0.4, 0.4, 0.4]])
    attitude = _wobble(rng, [0.0, 0.0, np.pi / 2], amps, np.array([0.13, 0.17, 0.09, 1.7]))
    traj = BodyTrajectory(pos, attitude, R_BODY_CAM_FORWARD)
    return Scenario(name="bench", tagmap=tagmap, trajectory=traj, duration_s=60.0,
                    backdrop=(_wall(3.0, 2.0),), background=70)


def _extrinsics(seed: int) -> Scenario:
    rng = np.random.default_rng(seed)
    tagmap = _wall_tagmap(5, 4, 0.21)
    pos = SineSum(
        np.array([0.0, -1.0, 0.0]),
        np.array([[0.15, 0.0, 0.0], [0.0, 0.12, 0.0], [0.0, 0.0, 0.12], [0.03, 0.03, 0.03]]),
        np.array([0.19, 0.13, 0.27, 0.71]),
        rng.uniform(0, 2 * np.pi, size=(4, 3)),
    )
    amps = np.array([[28.0, 0.0, 0.0], [0.0, 18.0, 0.0], [0.0, 0.0, 18.0], [5.0, 5.0, 5.0]])
    attitude = _wobble(rng, [0.0, 0.0, np.pi / 2], amps, np.array([0.23, 0.31, 0.17, 0.83]))
    traj = BodyTrajectory(pos, attitude, R_BODY_CAM_FORWARD)
    return Scenario(name="extrinsics", tagmap=tagmap, trajectory=traj, duration_s=45.0,
                    backdrop=(_wall(3.0, 2.4),), background=70)


def get_scenario(name: str, seed: int = 0) -> Scenario:
    """The scenario ``name`` (one of ``SCENARIOS``) for ``seed``.

    Raises
    ------
    ValueError
        For an unknown name.
    """
    if name == "tank":
        return _tank(seed, water_on=False)
    if name == "tank_murky":
        return _tank(seed, water_on=True)
    if name == "turbid":
        return _turbid(seed)
    if name == "turbid_wall":
        return _turbid_wall(seed)
    if name == "bench":
        return _bench(seed)
    if name == "extrinsics":
        return _extrinsics(seed)
    if name in SURVEY_SCENARIOS:
        return _survey(seed, name)
    raise ValueError(f"unknown scenario {name!r}: choose one of {', '.join(SCENARIOS)}")


# -- survey scenarios (issue 17): a floor and a wall, and a map as a tape measure leaves it -------

SURVEY_SCENARIOS = ("survey", "survey_true")
SURVEY_WALL_Y_M = 2.2  # the wall's plane, facing -y
SURVEY_UNMAPPED_IDS = (30, 31)  # on the wall, missing from the hand-measured map
SURVEY_REFERENCE_ID = 5  # the floor tag that defines the world: mapped exactly, the survey's anchor
SURVEY_MAX_OFFSET_M = 0.05
SURVEY_MAX_TILT_RAD = np.deg2rad(3.0)


def survey_true_tagmap() -> TagMap:
    """The true tag field: 12 tags on the floor (z = 0, faces up), 10 on the wall at y = 2.2."""
    placement = np.random.default_rng(20261216)
    tags = []
    for i, (y, x) in enumerate((y, x) for y in (0.2, 0.75, 1.3) for x in (0.1, 0.7, 1.3, 1.9)):
        yaw = placement.uniform(-np.pi, np.pi)
        tags.append(Tag(i, TAG_SIZE_M, Pose(rpy_to_rotmat(0.0, 0.0, yaw), np.array([x, y, 0.0]))))
    wall_ids = [20, 21, 22, 23, 24, 25, 26, 27, *SURVEY_UNMAPPED_IDS]
    k = 0
    for z in (0.35, 0.85):
        for x in (0.0, 0.5, 1.0, 1.5, 2.0):
            # a tag on a wall is not always hung square: a few degrees of roll about its normal
            R = R_WORLD_WALLTAG @ rpy_to_rotmat(0.0, 0.0, placement.uniform(-0.1, 0.1))
            tags.append(Tag(wall_ids[k], TAG_SIZE_M, Pose(R, np.array([x, SURVEY_WALL_Y_M, z]))))
            k += 1
    return TagMap(tags=tuple(tags))


def survey_measured_tagmap(true_map: TagMap) -> TagMap:
    """``true_map`` as a tape measure leaves it: each tag off by up to 5 cm and 3 deg (fixed draws)
    but the reference tag, which defines the world, and the ``SURVEY_UNMAPPED_IDS`` tags missing."""
    rng = np.random.default_rng(5)
    tags = []
    for t in true_map.tags:
        if t.id in SURVEY_UNMAPPED_IDS:
            continue
        d = rng.normal(size=3)
        d *= rng.uniform(0.2, 1.0) * SURVEY_MAX_OFFSET_M / np.linalg.norm(d)
        a = rng.normal(size=3)
        a *= rng.uniform(0.2, 1.0) * SURVEY_MAX_TILT_RAD / np.linalg.norm(a)
        T = t.T_world_tag
        if t.id == SURVEY_REFERENCE_ID:
            tags.append(t)
            continue
        tags.append(Tag(t.id, t.size, Pose(T.R @ exp_so3(a), T.t + d)))
    return TagMap(family=true_map.family, tags=tuple(tags))


@lru_cache(maxsize=1)
def _survey_backdrop() -> tuple[TexturedPlane, TexturedPlane]:
    """A 4 x 3.2 m floor ending at the wall, and the 4 x 1.6 m wall (1 mm behind its tags)."""
    floor = textured_rect(Pose.identity(), 4.0, 3.2, seed=17, texel_m=0.006, mean=118.0, std=20.0)
    floor = TexturedPlane(floor.texture, Pose(np.eye(3), np.array([1.0, SURVEY_WALL_Y_M - 1.6, 0.0])),
                          4.0, 3.2)
    wall = textured_rect(Pose.identity(), 4.0, 1.6, seed=19, texel_m=0.004, mean=140.0, std=18.0)
    wall = TexturedPlane(wall.texture, Pose(R_WORLD_WALLTAG, np.array([1.0, SURVEY_WALL_Y_M + 0.001, 0.8])),
                         4.0, 1.6)
    return floor, wall


def _survey(seed: int, name: str) -> Scenario:
    """A diver's 60 s sweep in front of the wall: the camera looks forward and down at 20-60 deg,
    swinging left and right, so that floor and wall tags share frames from many angles."""
    rng = np.random.default_rng(seed)
    f0 = 1.0 / 60.0  # every sine a harmonic of the minute: the sweep repeats after it
    pos = SineSum(
        np.array([1.0, -0.35, 1.0]),
        np.array([[0.8, 0.0, 0.0], [0.0, 0.3, 0.0], [0.0, 0.0, 0.2], [0.01, 0.01, 0.01]]),
        np.array([2, 3, 5, 37]) * f0,
        np.column_stack([[0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]])
        + rng.uniform(0, 0.3, size=(4, 3)),
    )
    amps = np.array([[0.0, 0.0, 28.0], [0.0, 18.0, 0.0], [8.0, 0.0, 0.0], [0.5, 0.5, 0.5]])
    attitude = _wobble(rng, [0.0, np.deg2rad(38.0), np.pi / 2], amps, np.array([3, 7, 11, 53]) * f0)
    traj = BodyTrajectory(pos, attitude, R_BODY_CAM_FORWARD, period_s=60.0)
    true_map = survey_true_tagmap()
    recorded = survey_measured_tagmap(true_map) if name == "survey" else None
    return Scenario(name=name, tagmap=true_map, trajectory=traj, duration_s=60.0,
                    backdrop=_survey_backdrop(), background=70, loop_period_s=60.0,
                    recorded_tagmap=recorded)
