"""The planar renderer: geometry checked by the AprilTag detector, conventions, anti-aliasing, water."""

from __future__ import annotations

import numpy as np
import pytest

from calibration_store.schema import CameraCalibration, Tag, TagMap
from core.geometry import Pose, rpy_to_rotmat
from drivers.sim.render import TexturedPlane, camera_model, render_planes
from drivers.sim.scenarios import R_WORLD_WALLTAG, get_scenario
from drivers.sim.water import WaterOptions
from drivers.sim.world import project_points, tag_bitmap, tag_planes, visible_tags
from fusion.detect import TagDetector

# camera at y = -d looking at the wall y = 0 (+y), image down = world -z
R_WORLD_CAM_WALL = R_WORLD_WALLTAG @ np.diag([1.0, -1.0, -1.0])


def _corner_errors(scenario, times, detector, margin_px=4.0):
    errs, seen, found = [], 0, 0
    for t in times:
        T = scenario.trajectory.state(t).T_world_cam
        img = render_planes(scenario.camera, T, scenario.planes(), background=scenario.background)
        dets = {d.id: d for d in detector.detect(img)}
        for tid in visible_tags(scenario.camera, T, scenario.tagmap, margin_px=margin_px):
            seen += 1
            if tid not in dets:
                continue
            found += 1
            uv, _ = project_points(scenario.camera, T, scenario.tagmap.by_id()[tid].corners_world())
            errs.append(np.linalg.norm(dets[tid].corners_px - uv, axis=1))
    return np.concatenate(errs), seen, found


@pytest.mark.parametrize("name", ["tank", "bench"])
def test_detected_corners_land_on_the_projected_tag_corners(name):
    sc = get_scenario(name, seed=0)
    times = np.linspace(0.0, 30.0 if name == "tank" else 50.0, 12)
    errs, seen, found = _corner_errors(sc, times, TagDetector())
    assert seen >= 30 and found == seen
    # the wide-angle distortion bends the tag edges, which the detector fits with lines:
    # most of the remaining error is that, not the renderer (see the undistorted test below)
    # (without distortion the same frames give max 0.09 px). The bench's tags are closer and
    # bigger, so their edges bend more.
    assert np.median(errs) < 0.15
    assert np.percentile(errs, 95) < 0.3
    assert errs.max() < (0.3 if name == "tank" else 0.45)


def test_corners_exact_without_distortion():
    cam = CameraCalibration(dist=np.zeros(5))
    rng = np.random.default_rng(1)
    det = TagDetector()
    errs = []
    for k in range(12):
        tag = Tag(k, 0.124, Pose(R_WORLD_WALLTAG @ rpy_to_rotmat(*rng.uniform(-0.4, 0.4, 3)),
                                 np.array([rng.uniform(-0.3, 0.3), 0.0, rng.uniform(-0.2, 0.2)])))
        T = Pose(R_WORLD_CAM_WALL, np.array([0.0, -rng.uniform(0.6, 1.5), 0.0]))
        dets = det.detect(render_planes(cam, T, tag_planes(TagMap(tags=(tag,)))))
        assert [d.id for d in dets] == [k]  # the right id: the bitmap is upright, not turned
        uv, ok = project_points(cam, T, tag.corners_world())
        assert ok.all()
        errs.append(np.linalg.norm(dets[0].corners_px - uv, axis=1))
    assert np.max(errs) < 0.12


def test_tag_bitmap_has_white_border_and_black_square():
    b = tag_bitmap(0)
    assert b.shape == (10, 10)
    assert (b[0] == 255).all() and (b[-1] == 255).all() and (b[:, 0] == 255).all()
    assert (b[1, 1:-1] == 0).all() and (b[1:-1, 1] == 0).all() and (b[-2, 1:-1] == 0).all()
    with pytest.raises(ValueError):
        tag_bitmap(587)


def test_texture_orientation_convention():
    # texel row 0 at plane +y (top), column 0 at plane -x (left); plane faces the camera
    tex = np.full((40, 40), 40, np.uint8)
    tex[:10, :10] = 250  # the top-left quarter-square
    plane = TexturedPlane(tex, Pose(R_WORLD_WALLTAG, np.zeros(3)), 0.4, 0.4)
    cam = CameraCalibration(dist=np.zeros(5))
    T = Pose(R_WORLD_CAM_WALL, np.array([0.0, -1.0, 0.0]))
    img = render_planes(cam, T, [plane], background=0)
    # plane point (-0.15, +0.15) in the plane frame: world (-0.15, 0, 0.15)
    uv, _ = project_points(cam, T, np.array([[-0.15, 0.0, 0.15], [0.15, 0.0, -0.15]]))
    (u1, v1), (u2, v2) = np.round(uv).astype(int)
    assert img[v1, u1] > 240 and img[v2, u2] < 50


def test_antialiased_edges_and_no_moire():
    cam = CameraCalibration()
    tex = np.zeros((64, 64), np.uint8)
    tex[:, 32:] = 255
    plane = TexturedPlane(tex, Pose(R_WORLD_WALLTAG @ rpy_to_rotmat(0, 0, 0.07), np.zeros(3)), 0.5, 0.5)
    T = Pose(R_WORLD_CAM_WALL, np.array([0.0, -0.8, 0.0]))
    img = render_planes(cam, T, [plane])
    levels = np.unique(img[200:280, 280:360])
    assert len(levels) > 30  # a slanted edge leaves many intermediate grey levels, not a staircase
    # a 1-texel checker far smaller than a pixel averages to grey instead of aliasing
    fine = (np.indices((1024, 1024)).sum(axis=0) % 2 * 255).astype(np.uint8)
    board = TexturedPlane(fine, Pose(R_WORLD_WALLTAG, np.zeros(3)), 1.0, 1.0)
    img = render_planes(cam, Pose(R_WORLD_CAM_WALL, np.array([0.0, -2.0, 0.0])), [board]).astype(float)
    centre = img[180:300, 240:400]
    assert abs(centre.mean() - 127.5) < 3 and centre.std() < 3


def test_plane_behind_and_beside_the_camera():
    cam = CameraCalibration()
    floor = get_scenario("tank").backdrop[0]
    # camera 1 m above the floor, looking at the horizon: the lower half sees floor, the upper open water
    R = rpy_to_rotmat(0, 0, 0) @ np.column_stack([[0, -1, 0], [0, 0, -1], [1, 0, 0]])
    img = render_planes(cam, Pose(R, np.array([1.0, 1.0, 1.0])), [floor], background=7)
    assert (img[:60] == 7).all()
    assert img[400:].std() > 3 and (img[400:] != 7).mean() > 0.99
    # looking away from every plane
    img = render_planes(cam, Pose(R.T, np.array([0.0, 0.0, 1.0])), tag_planes(get_scenario("tank").tagmap),
                        background=33)
    assert (img == 33).all()


def test_background_image():
    cam = CameraCalibration()
    bg = np.tile(np.arange(640, dtype=np.uint8)[None, :] // 3, (480, 1))
    plane = TexturedPlane(np.full((8, 8), 200, np.uint8), Pose(R_WORLD_WALLTAG, np.zeros(3)), 0.2, 0.2)
    img = render_planes(cam, Pose(R_WORLD_CAM_WALL, np.array([0.0, -1.0, 0.0])), [plane], background=bg)
    assert img[240, 310] == 200
    np.testing.assert_allclose(img[5, 5:600].astype(int), bg[5, 5:600].astype(int), atol=1)
    with pytest.raises(ValueError):
        render_planes(cam, Pose.identity(), [plane], background=np.zeros((10, 10), np.uint8))


def test_water_reduces_contrast_with_range_and_is_seeded():
    cam = CameraCalibration()
    tex = np.zeros((80, 80), np.uint8)
    tex[:, 40:] = 255
    plane = TexturedPlane(tex, Pose(R_WORLD_WALLTAG, np.zeros(3)), 0.3, 0.3)
    water = WaterOptions(attenuation_per_m=0.5, veiling_light=110, blur_sigma_px=0.0, noise_sigma=0.0)

    def contrast(d):
        T = Pose(R_WORLD_CAM_WALL, np.array([0.0, -d, 0.0]))
        img = render_planes(cam, T, [plane], water=water).astype(float)
        left, right = img[235:245, 290:300].mean(), img[235:245, 322:332].mean()
        return right - left

    c1, c3 = contrast(1.0), contrast(3.0)
    assert c1 == pytest.approx(255 * np.exp(-0.5), rel=0.03)  # the texture is 0 | 255
    assert c3 / c1 == pytest.approx(np.exp(-1.0), rel=0.05)
    noisy = WaterOptions(noise_sigma=3.0)
    T = Pose(R_WORLD_CAM_WALL, np.array([0.0, -1.0, 0.0]))
    a = render_planes(cam, T, [plane], water=noisy, rng=np.random.default_rng(5))
    b = render_planes(cam, T, [plane], water=noisy, rng=np.random.default_rng(5))
    c = render_planes(cam, T, [plane], water=noisy, rng=np.random.default_rng(6))
    np.testing.assert_array_equal(a, b)
    assert (a != c).mean() > 0.3


def test_murky_tank_is_still_detectable():
    sc = get_scenario("tank_murky", seed=0)
    assert sc.water_on
    det = TagDetector()
    seen = found = 0
    for t in (3.0, 17.0, 29.0):
        T = sc.trajectory.state(t).T_world_cam
        img = render_planes(sc.camera, T, sc.planes(), background=sc.background, water=sc.water,
                            rng=np.random.default_rng(0))
        ids = {d.id for d in det.detect(img)}
        vis = visible_tags(sc.camera, T, sc.tagmap, margin_px=4)
        seen += len(vis)
        found += len(ids & set(vis))
    assert seen > 5 and found >= 0.9 * seen


def test_camera_model_inverts_the_distortion():
    m = camera_model(CameraCalibration())
    assert m.max_undistort_error_px < 1e-3
    assert m.canvas_size[0] > 640 and m.canvas_size[1] > 480  # barrel: the canvas sees more


def test_bad_planes():
    with pytest.raises(ValueError):
        TexturedPlane(np.zeros((4, 4), np.float32), Pose.identity(), 1.0, 1.0)
    with pytest.raises(ValueError):
        TexturedPlane(np.zeros((4, 4), np.uint8), Pose.identity(), 0.0, 1.0)
    with pytest.raises(ValueError):
        WaterOptions(attenuation_per_m=-1.0)


def test_any_pose_renders_without_error():
    from core.geometry import exp_so3

    cam = CameraCalibration()
    sc = get_scenario("tank")
    rng = np.random.default_rng(0)
    for i in range(60):
        t = rng.uniform([-3, -3, -1], [6, 5, 3])
        if i % 3 == 0:
            t[2] = rng.choice([0.0, 1e-9, -1e-9, 0.02])  # in or just off the floor's plane
        img = render_planes(cam, Pose(exp_so3(rng.normal(size=3) * 2), t), sc.planes(),
                            water=sc.water if i % 2 else None)
        assert img.shape == (480, 640) and img.dtype == np.uint8
    # edge-on and from behind: not drawn
    wall = TexturedPlane(np.full((8, 8), 200, np.uint8), Pose(R_WORLD_WALLTAG, np.zeros(3)), 1.0, 1.0)
    along = np.column_stack([[0, 1, 0], [0, 0, -1], [-1, 0, 0]]).astype(float)  # looks along -x
    assert (render_planes(cam, Pose(along, np.array([2.0, 0, 0])), [wall], background=9) == 9).all()
    behind = Pose(R_WORLD_CAM_WALL @ np.diag([-1.0, 1.0, -1.0]), np.array([0.0, 1.0, 0.0]))
    assert (render_planes(cam, behind, [wall], background=9) == 9).all()
