"""The 3D view sends a viewer only what changed since its last update, and nothing (not even an
``atomic()`` block, which wakes viser's loop) when nothing did."""

from __future__ import annotations

from contextlib import contextmanager
from types import SimpleNamespace

import numpy as np

from app.outputs.viz3d import COLORS, Viz3D, _pose_key, _Viewer


class _Handle:
    """Records every property set on it, as a viser scene handle would send each one."""

    def __init__(self, log: list):
        object.__setattr__(self, "_log", log)

    def __setattr__(self, name, value):
        self._log.append(name)
        object.__setattr__(self, name, value)


class _Client:
    def __init__(self):
        self.blocks = 0

    @contextmanager
    def atomic(self):
        self.blocks += 1
        yield


class _Scene:
    """Counts the line-segment nodes made (each one a new node in viser, dearer than an update)."""

    def __init__(self, log: list):
        self.log = log
        self.made = 0

    def add_line_segments(self, name, points, colors, **kwargs):
        self.made += 1
        h = _Handle(self.log)
        object.__setattr__(h, "points", points)
        return h


def _viewer(log: list) -> _Viewer:
    v = _Viewer.__new__(_Viewer)  # without a viser client: the handles are recorders
    v.client = _Client()
    v.client.scene = _Scene(log)
    v.own_tracks = None
    v.drawn_version = {k: -1 for k in COLORS}
    v.h_tracks = {}
    v.cleared = False
    v.sent = {}
    v.h_rig, v.h_cam, v.h_imu, v.h_truth_cam = _Handle(log), _Handle(log), _Handle(log), _Handle(log)
    v.cb = {k: SimpleNamespace(value=True) for k in ("fused", "tag", "truth", "camera", "imu")}
    return v


def _pq(x: float):
    return np.array([x, 0.0, 1.0]), np.array([1.0, 0.0, 0.0, 0.0])


def _scene(rig, truth, cam_rel=None):
    cam_rel = cam_rel or _pq(0.05)
    keys = {"rig_pose": _pose_key(rig), "truth_pose": _pose_key(truth), "cam_rel": _pose_key(cam_rel)}
    return {"rig": rig, "truth": truth, "cam_rel": cam_rel, "keys": keys}


def test_only_changes_are_sent():
    viz = Viz3D()
    log: list = []
    v = _viewer(log)
    viz._draw_viewer(v, _scene(_pq(0.4), _pq(0.52)), False)
    assert v.client.blocks == 1 and {"visible", "position", "wxyz"} <= set(log)
    log.clear()
    viz._draw_viewer(v, _scene(_pq(0.4), _pq(0.52)), False)  # nothing moved
    assert v.client.blocks == 1 and log == []
    viz._draw_viewer(v, _scene(_pq(0.5), _pq(0.52)), False)
    # the camera and the IMU axes move with their one parent frame: one position, one orientation
    assert v.client.blocks == 2 and log == ["position", "wxyz"]
    log.clear()
    v.cb["camera"].value = False  # the viewer's checkbox: only the visibility goes
    viz._draw_viewer(v, _scene(_pq(0.5), _pq(0.52)), False)
    assert v.client.blocks == 3 and log == ["visible"] and v.h_cam.visible is False
    log.clear()
    viz._draw_viewer(v, _scene(_pq(0.5), _pq(0.52), cam_rel=_pq(0.07)), False)  # a new extrinsic
    assert log == ["position", "wxyz"] and np.allclose(v.h_cam.position, [0.07, 0.0, 1.0])


def test_a_trajectory_is_one_node_updated_in_place_and_built_once_for_all_viewers():
    viz = Viz3D()
    for x in (0.0, 0.1, 0.2):
        viz.tracks["fused"].add(np.array([x, 0.0, 1.0]))
    log_a, log_b = [], []
    a, b = _viewer(log_a), _viewer(log_b)
    viz._draw_viewer(a, _scene(_pq(0.2), None), True)
    viz._draw_viewer(b, _scene(_pq(0.2), None), True)
    assert a.client.scene.made == b.client.scene.made == 1  # the fused track: the others are empty
    # both viewers were handed the same array: the segments are built once per track version
    assert a.h_tracks["fused"].points is b.h_tracks["fused"].points
    viz.tracks["fused"].add(np.array([0.3, 0.0, 1.0]))
    log_a.clear()
    viz._draw_viewer(a, _scene(_pq(0.3), None), True)
    assert a.client.scene.made == 1  # no new node: its points and colours are updated
    assert log_a.count("points") == 1 and log_a.count("colors") == 1
    assert a.h_tracks["fused"].points.shape == (3, 2, 3) and a.h_tracks["fused"].colors.shape == (3, 2, 3)
    assert (a.h_tracks["fused"].colors == COLORS["fused"]).all()
    log_a.clear()
    viz._draw_viewer(a, _scene(_pq(0.3), None), True)  # the track did not change: nothing
    assert log_a == []
