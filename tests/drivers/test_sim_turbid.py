"""Turbid water and a datasheet BNO055 in the simulator: colour attenuation, faded tags, scale errors."""

import numpy as np
import pytest

from drivers.sim.imu_model import ImuModel, ImuNoiseParams
from drivers.sim.rig import SimRig
from drivers.sim.scenarios import get_scenario
from drivers.sim.water import LUMA, TURBID, WaterOptions, apply_water
from drivers.sim.world import BLACK, WHITE


def test_colour_attenuation_is_the_luma_weighted_sum():
    w = WaterOptions(attenuation_rgb_per_m=(1.1, 0.5, 0.7))
    r = np.array([[0.0, 2.0]], np.float32)
    expect = sum(k * np.exp(-c * 2.0) for k, c in zip(LUMA, (1.1, 0.5, 0.7), strict=True))
    assert w.transmission(r)[0, 0] == pytest.approx(1.0)
    assert w.transmission(r)[0, 1] == pytest.approx(expect, rel=1e-5)
    with pytest.raises(ValueError):
        WaterOptions(attenuation_rgb_per_m=(1.0, 0.5))
    with pytest.raises(ValueError):
        WaterOptions(exposure_gain=0.0)


def test_short_exposure_scales_the_signal_before_the_noise():
    img = np.full((8, 8), 200.0, np.float32)
    rng = np.zeros((8, 8), np.float32)
    out = apply_water(img, rng, WaterOptions(attenuation_per_m=0.0, blur_sigma_px=0.0, noise_sigma=0.0,
                                            exposure_gain=0.7), None)
    assert np.allclose(out, 140.0)


def test_turbid_tags_are_faded_to_their_contrast():
    sc = get_scenario("turbid", 0)
    tags = sc.planes()[len(sc.backdrop):]
    assert len(tags) == len(sc.tagmap.tags) == len(sc.tag_contrast)
    for plane, c in zip(tags, sc.tag_contrast, strict=True):
        lo, hi = int(plane.texture.min()), int(plane.texture.max())
        assert hi == WHITE and lo > BLACK
        assert (hi - lo) / hi == pytest.approx(c, abs=0.01)
        assert 0.4 <= c <= 0.85
    assert sc.water is TURBID and sc.imu_noise == ImuNoiseParams.datasheet()


def test_turbid_frames_are_dim_noisy_and_still_hold_tags():
    rig = SimRig("turbid_wall", seed=0, duration_s=0.2, realtime=False)
    T = rig.scenario.trajectory.state(12.0).T_world_cam
    img = rig.render(T, np.random.default_rng(0)).astype(float)
    clear = SimRig("turbid_wall", seed=0, duration_s=0.2, realtime=False, water=False).render(T).astype(float)
    assert img.std() < 0.6 * clear.std()  # contrast lost to attenuation and backscatter
    rig.close()


def test_datasheet_imu_has_scale_and_cross_axis_errors():
    sc = get_scenario("tank", 0)
    exact = ImuNoiseParams.zero()
    scaled = ImuNoiseParams(**{**exact.__dict__, "accel_scale_sigma": 0.01, "gyro_scale_sigma": 0.01,
                               "cross_axis_sigma": 0.01})
    m0 = ImuModel(sc.trajectory, noise=exact, seed=4)
    m1 = ImuModel(sc.trajectory, noise=scaled, seed=4)
    t_ns = m0.t0_ns + 2_000_000_000
    a0, a1 = m0.sample(t_ns).accel, m1.sample(t_ns).accel
    assert np.allclose(a1, m1.M_accel @ a0, atol=1e-9)
    assert 0.005 < np.abs(m1.M_accel - np.eye(3)).max() < 0.05
    assert m0.M_accel is None and m0.M_gyro is None
