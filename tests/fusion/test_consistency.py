"""The innovation monitor: the pixel-noise scale follows the median per-tag NIS over seconds."""

import numpy as np
import pytest

from fusion.consistency import ConsistencyMonitor, ConsistencyOptions


def _feed(mon: ConsistencyMonitor, rng, true_scale: float, seconds: float, t0: float = 0.0) -> None:
    """Per-tag NIS of 3 tags a frame at 30 fps, as if the real pixel noise were ``true_scale`` times
    the base figure (the filter computes NIS with its current scale)."""
    for i in range(int(seconds * 30)):
        nis = rng.chisquare(8, 3) * (true_scale / mon.scale) ** 2
        mon.add(int((t0 + i / 30) * 1e9), nis)


def test_consistent_innovations_keep_the_configured_noise():
    mon = ConsistencyMonitor()
    _feed(mon, np.random.default_rng(0), 1.0, 20.0)
    assert mon.scale == pytest.approx(1.0, abs=0.08)
    assert mon.status()["nis_ratio"] == pytest.approx(1.0, abs=0.15)


def test_noisier_images_raise_the_scale_and_it_comes_back():
    rng = np.random.default_rng(1)
    mon = ConsistencyMonitor(ConsistencyOptions(window_s=5.0))
    _feed(mon, rng, 2.5, 15.0)
    assert mon.scale == pytest.approx(2.5, rel=0.15)
    assert mon.status()["nis_ratio"] == pytest.approx(1.0, abs=0.3)
    _feed(mon, rng, 1.0, 15.0, t0=15.0)  # the water clears: the old NIS leave the window
    assert mon.scale == pytest.approx(1.0, abs=0.1)


def test_the_scale_is_bounded_and_outliers_do_not_move_it():
    rng = np.random.default_rng(2)
    mon = ConsistencyMonitor(ConsistencyOptions(max_scale=3.0))
    _feed(mon, rng, 20.0, 10.0)
    assert mon.scale == 3.0
    mon = ConsistencyMonitor()
    for i in range(300):  # one tag in ten a gross outlier (a false decode, a moved tag)
        nis = rng.chisquare(8, 3)
        if i % 10 == 0:
            nis[0] = 1e4
        mon.add(i * 33_333_333, nis)
    assert mon.scale < 1.25


def test_too_few_tags_keep_the_scale():
    mon = ConsistencyMonitor(ConsistencyOptions(min_tags=12))
    mon.add(0, np.full(5, 500.0))
    assert mon.scale == 1.0 and mon.status()["tags_in_window"] == 5
    mon.add(1, np.array([np.nan, np.inf]))  # non-finite NIS are not counted
    assert mon.status()["tags_in_window"] == 5


def test_options_validate():
    with pytest.raises(ValueError):
        ConsistencyOptions(window_s=0.0)
    with pytest.raises(ValueError):
        ConsistencyOptions(max_scale=0.5)


def test_the_running_median_is_numpys_over_the_window():
    """The sorted copy gives the median numpy gives, frame after frame: late frames, repeated
    values, a NaN, the window sliding and a reset."""
    rng = np.random.default_rng(3)
    mon = ConsistencyMonitor(ConsistencyOptions(window_s=2.0, min_tags=1))
    for i in range(400):
        t = int(i / 30 * 1e9) - (40_000_000 if i % 7 == 0 else 0)  # some frames come in late
        nis = rng.chisquare(8, int(rng.integers(0, 5))) * (3.0 if 100 <= i < 200 else 1.0)
        if i % 11 == 0 and nis.size:
            nis[0] = nis[-1] if i % 2 else np.nan
        mon.add(t, nis)
        if mon._nis:
            assert mon._median() == float(np.median(mon._nis))
            assert mon._sorted == sorted(mon._nis)
        if i == 300:
            mon.reset()
            assert mon.status()["tags_in_window"] == 0
