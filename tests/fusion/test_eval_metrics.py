"""fusion.evaluation against hand-computed figures, and fusion.report writes readable PNGs."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from core.geometry import Pose, exp_so3
from fusion.evaluation import evaluate, hold, outage_windows
from fusion.report import write_report


def _line(n):
    return [Pose(np.eye(3), np.array([0.1 * i, 0.0, 1.0])) for i in range(n)]


def test_outage_windows_and_hold():
    t = [i * 100_000_000 for i in range(10)]
    view = np.array([1, 1, 0, 0, 0, 1, 1, 0, 0, 1], bool)
    w = outage_windows(t, view)
    assert [(i, j) for i, j, _ in w] == [(2, 5), (7, 9)]
    assert w[0][2] == pytest.approx(0.4) and w[1][2] == pytest.approx(0.3)
    a, b = Pose.identity(), Pose(np.eye(3), np.ones(3))
    assert hold([None, a, None, b, None]) == [None, a, a, b, b]


def test_metrics_match_hand_computation():
    n = 50
    t = [i * 100_000_000 for i in range(n)]  # 10 Hz, 4.9 s
    truth = _line(n)
    view = np.ones(n, bool)
    view[10:45] = False  # one 3.5 s outage
    dR = exp_so3(np.array([0.0, 0.0, math.radians(1.0)]))
    fused = [Pose(p.R @ dR, p.t + [0.01, 0.0, 0.0]) for p in truth]
    tag = [p if v else None for p, v in zip(truth, view, strict=True)]
    imu = [None] * 5 + [Pose(p.R, p.t + [0.0, 0.02, 0.0]) for p in truth[5:]]
    sigma = [np.array([0.01, 0.01, 0.01])] * n
    m = evaluate(t, fused, sigma, tag, imu, truth, view)
    json.dumps(m)
    f = m["whole_run"]["fused"]
    assert f["position_rmse_m"] == pytest.approx(0.01) and f["orientation_rmse_deg"] == pytest.approx(1.0)
    assert m["whole_run"]["imu_only"]["coverage"] == pytest.approx(0.9)
    # Tag-only held at frame 9 (x = 0.9) through frames 10..44: error 0.1 * (i - 9).
    held_err = 0.1 * (np.arange(10, 45) - 9)
    o = m["outages"]
    assert len(o["windows"]) == 1 and o["windows"][0]["duration_s"] == pytest.approx(3.6)
    assert o["tag_only"]["position_rmse_m"] == pytest.approx(float(np.sqrt(np.mean(held_err**2))))
    assert o["tag_only"]["position_max_m"] == pytest.approx(3.5)
    assert o["windows"][0]["fused_at_reacquisition_m"] == pytest.approx(0.01)
    assert o["windows"][0]["fused_max_1s_after_m"] == pytest.approx(0.01)
    assert o["fused_to_tag_only_rmse"] == pytest.approx(0.01 / o["tag_only"]["position_rmse_m"])
    assert m["tags_in_view"]["tag_only"]["position_rmse_m"] == pytest.approx(0.0)
    assert m["nees_position"]["mean"] == pytest.approx(1.0)  # (0.01 / 0.01)^2 on one axis


def test_outages_outside_the_duration_band_are_not_in_the_outage_figures():
    n = 20
    t = [i * 100_000_000 for i in range(n)]
    truth = _line(n)
    view = np.ones(n, bool)
    view[5:8] = False  # 0.4 s: too short for the 3-6 s band
    tag = [p if v else None for p, v in zip(truth, view, strict=True)]
    m = evaluate(t, truth, None, tag, [None] * n, truth, view)
    assert m["outages"]["fused"]["n_frames"] == 0 and m["outages"]["fused_to_tag_only_rmse"] is None
    assert m["no_tags_in_view"]["fused"]["n_frames"] == 3
    assert m["nees_position"]["n"] == 0


def test_length_mismatch_is_a_clear_error():
    with pytest.raises(ValueError, match="fused has 2 entries"):
        evaluate([0, 1, 2], [None, None], None, [None] * 3, [None] * 3, _line(3))


def test_report_writes_pngs(tmp_path):
    n = 60
    t = [i * 33_000_000 for i in range(n)]
    truth = _line(n)
    view = np.ones(n, bool)
    view[20:40] = False
    rng = np.random.default_rng(0)
    fused = [Pose(p.R, p.t + rng.normal(0, 0.01, 3)) for p in truth]
    ups = [{"accepted": bool(v), "innovation_rms_px": 0.5, "mahalanobis": 3.0, "gate": 7.0} for v in view]
    paths = write_report(tmp_path, t_ns=t, fused=fused, fused_sigma=[np.full(3, 0.01)] * n,
                         tag_only=[p if v else None for p, v in zip(truth, view, strict=True)],
                         imu_only=[None] * n, truth=truth, tags_in_view=view, innovations=ups)
    assert {p.name for p in paths} == {"trajectory_top.png", "trajectory_side.png", "error.png",
                                       "innovations.png"}
    for p in paths:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 5000
