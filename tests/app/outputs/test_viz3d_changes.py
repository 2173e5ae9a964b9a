"""The 3D view sends a viewer only what changed since its last update, and nothing (not even an
``atomic()`` block, which wakes viser's loop) when nothing did."""

from __future__ import annotations

from contextlib import contextmanager
from types import SimpleNamespace

import numpy as np

from app.outputs.viz3d import COLORS, Viz3D, _Viewer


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


def _viewer(log: list) -> _Viewer:
    v = _Viewer.__new__(_Viewer)  # without a viser client: the handles are recorders
    v.client = _Client()
    v.own_tracks = None
    v.drawn_version = {k: -1 for k in COLORS}
    v.h_tracks = {}
    v.cleared = False
    v.sent = {}
    v.h_cam, v.h_imu, v.h_truth_cam = _Handle(log), _Handle(log), _Handle(log)
    v.cb = {k: SimpleNamespace(value=True) for k in ("fused", "tag", "truth", "camera", "imu")}
    return v


def _pq(x: float):
    return np.array([x, 0.0, 1.0]), np.array([1.0, 0.0, 0.0, 0.0])


def test_only_changes_are_sent():
    viz = Viz3D()
    log: list = []
    v = _viewer(log)
    poses = {"fused": _pq(0.5), "tag": None, "truth": _pq(0.52)}
    viz._draw_viewer(v, poses, poses["fused"], _pq(0.4), False)
    assert v.client.blocks == 1 and {"visible", "position", "wxyz"} <= set(log)
    log.clear()
    viz._draw_viewer(v, poses, poses["fused"], _pq(0.4), False)  # nothing moved
    assert v.client.blocks == 1 and log == []
    moved = {**poses, "fused": _pq(0.6)}
    viz._draw_viewer(v, moved, moved["fused"], _pq(0.5), False)
    assert v.client.blocks == 2 and "visible" not in log and log.count("position") == 2  # camera + IMU
    log.clear()
    v.cb["camera"].value = False  # the viewer's checkbox: only the visibility goes
    viz._draw_viewer(v, moved, moved["fused"], _pq(0.5), False)
    assert v.client.blocks == 3 and log == ["visible"] and v.h_cam.visible is False
