"""The simulator draws any AprilTag family upright: the detector finds the right ids at the true corners."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.sim.rig import SimRig
from drivers.sim.world import project_points
from fusion.detect import DetectorOptions, TagDetector


@pytest.mark.parametrize("family", ["tag16h5", "tag25h9", "tagStandard41h12", "tagCircle21h7",
                                    "tagCustom48h12"])
def test_rendered_family_matches_the_detector(family):
    rig = SimRig("extrinsics", duration_s=0.1, family=family, imu=False)
    assert rig.tagmap.family == family
    det = TagDetector(DetectorOptions(family=family))
    by_id = rig.tagmap.by_id()
    frames = list(rig.events())
    assert frames and all(hasattr(f, "image") for f in frames)  # imu=False: frames only
    errs = []
    for f in frames:
        dets = det.detect(f.gray)
        assert len(dets) >= 8
        for d in dets:
            uv, ok = project_points(rig.calibration.camera, f.T_world_cam_true, by_id[d.id].corners_world())
            assert ok.all()
            errs.append(np.linalg.norm(d.corners_px - uv, axis=1).max())
    # corners within a fraction of a pixel: the bitmaps are upright (a turned one decodes to another
    # id or puts TL elsewhere) and the tag edge is where the family's layout says
    assert np.percentile(errs, 95) < 0.3


def test_family_without_enough_ids_is_refused():
    with pytest.raises(ValueError, match="tag16h5 id 0..29"):
        SimRig("tank", duration_s=0.1, family="tag16h5")
