"""The runtime builds a frame's JSON views (tag pose, detections, truth) when they are read, once."""

from __future__ import annotations

import numpy as np

from app.runtime import Runtime
from core.samples import Frame
from drivers.sim.rig import SimRig


def test_frame_views_are_built_on_read_once_and_match_the_frame():
    rig = SimRig("tank", seed=1, duration_s=1.0, realtime=False)
    rt = Runtime(rig)
    try:
        assert rt.snapshot()["detections"] == [] and rt.detections_event() is None
        last = None
        for ev in rig.events():
            rt._handle(ev)  # noqa: SLF001 - the pipeline thread's step, without the thread
            if isinstance(ev, Frame):
                last = ev
                assert rt._frame_view is None  # noqa: SLF001 - nothing built for nobody
        result = rt._frame_raw[2]  # noqa: SLF001
        event = rt.detections_event()
        assert event is rt.detections_event()  # built once, the same dict for every reader
        snap = rt.snapshot()
        assert snap["detections"] is event["detections"] and snap["pose"] is event["tag_pose"]
        assert [d["id"] for d in snap["detections"]] == [d.id for d in result.detections]
        assert snap["frame"]["seq"] == last.seq and snap["truth"]["t_ns"] == last.t_ns
        assert result.tag_pose is not None
        np.testing.assert_allclose(snap["pose"]["position"], result.tag_pose.T_world_cam.t)
        err = rt.truth_error
        assert err["t_ns"] == last.t_ns and err is rt.status()["truth_error"]
        assert err["tag_position_error_m"] == float(np.linalg.norm(result.tag_pose.T_world_cam.t
                                                                    - last.T_world_cam_true.t))
        assert err["fused_position_error_m"] < 0.05
    finally:
        rt.stop()
