"""The 3D view's survey review: prior and surveyed tags side by side, 1-sigma ellipsoids from the
position covariance, moved tags coloured; drawn into a real viser scene."""

from __future__ import annotations

import numpy as np

from app.outputs.viz3d import SURVEY_COLORS, SURVEY_SIGMA_DRAW_SCALE, Viz3D, survey_primitives
from core.geometry import Pose, exp_so3, quat_to_rotmat


def _items():
    R = exp_so3(np.array([0.3, -0.2, 0.5]))
    C = R @ np.diag([4e-6, 1e-6, 9e-6]) @ R.T  # 2, 1, 3 mm along rotated axes
    prior = Pose(np.eye(3), np.array([1.0, 0.0, 0.0]))
    surveyed = Pose(exp_so3(np.array([0.0, 0.0, 0.02])), np.array([1.03, 0.01, 0.0]))
    origin = Pose(np.eye(3), np.zeros(3))
    return C, [
        {"id": 3, "size": 0.124, "prior": prior, "surveyed": surveyed, "cov_position": C, "moved": True},
        {"id": 4, "size": 0.124, "prior": origin, "surveyed": origin, "cov_position": np.diag([1e-6] * 3),
         "moved": False},
        # refused: no surveyed pose; a new tag: no prior
        {"id": 9, "size": 0.124, "prior": prior, "surveyed": None, "cov_position": None, "moved": False},
        {"id": 30, "size": 0.124, "prior": None, "surveyed": surveyed, "cov_position": C, "moved": False},
    ]


def test_primitives_are_the_sigma_ellipsoids_and_colour_moved_tags():
    C, items = _items()
    prims = {p["name"]: p for p in survey_primitives(items)}
    e = prims["/survey/sigma/3"]
    R = quat_to_rotmat(np.array(e["wxyz"]))
    s = np.array(e["scale"]) / SURVEY_SIGMA_DRAW_SCALE
    np.testing.assert_allclose(R @ np.diag(s**2) @ R.T, C, atol=1e-12)  # the 1-sigma ellipsoid
    np.testing.assert_allclose(sorted(s), [1e-3, 2e-3, 3e-3], rtol=1e-9)
    assert e["color"] == prims["/survey/surveyed/3"]["color"] == SURVEY_COLORS["moved"]
    assert prims["/survey/surveyed/4"]["color"] == SURVEY_COLORS["surveyed"]
    assert prims["/survey/prior/3"]["color"] == SURVEY_COLORS["prior"]
    np.testing.assert_allclose(prims["/survey/shift/3"]["points"][0], [[1.0, 0, 0], [1.03, 0.01, 0]],
                               atol=1e-6)
    # a refused tag shows its prior only; a new tag its surveyed pose only
    assert "/survey/prior/9" in prims and "/survey/surveyed/9" not in prims
    assert "/survey/surveyed/30" in prims
    assert "/survey/prior/30" not in prims and "/survey/shift/30" not in prims


def test_the_view_draws_and_clears_the_review(port):
    viz = Viz3D(host="127.0.0.1", port=port)
    viz.open()
    try:
        _, items = _items()
        viz.show_survey(items)
        viz._draw_survey()  # what the view's thread does at its next update
        nodes = viz.server.scene._handle_from_node_name
        for name in ("/survey/prior/3", "/survey/surveyed/3", "/survey/sigma/3", "/survey/shift/3",
                     "/survey/surveyed/30"):
            assert name in nodes, name
        viz.clear_survey()
        viz._draw_survey()
        assert not any(n.startswith("/survey") for n in viz.server.scene._handle_from_node_name)
    finally:
        viz.stop()
