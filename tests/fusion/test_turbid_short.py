"""End to end in turbid water on a datasheet BNO055: the fused pose is right, and honest about it.

The run the independent evaluation's turbid failure came from (metres off, reporting
centimetres) is replayed here in small: the pipeline's detector must find the faint far tags,
and the filter's covariance must cover what a BNO055 with scale and cross-axis errors does.
Deterministic (seeded simulator, one thread): no timing in it.
"""

import numpy as np
import pytest

from drivers.sim.rig import SimRig
from fusion.pipeline import PipelineOptions, run_headless


@pytest.mark.slow
def test_turbid_run_is_accurate_and_consistent():
    rig = SimRig("turbid", seed=2, duration_s=14.0, realtime=False)
    res = run_headless(rig, options=PipelineOptions(dead_reckoning=True))
    a = res.summary["accuracy"]
    whole, held = a["whole_run"]["fused"], a["whole_run"]["tag_only"]
    assert whole["coverage"] > 0.9
    assert whole["position_rmse_m"] < 0.05 and whole["orientation_rmse_deg"] < 1.0
    assert whole["position_rmse_m"] < 0.25 * held["position_rmse_m"]
    nees = a["nees_position"]
    assert 0.5 < nees["mean"] < 6.0, nees
    assert nees["beyond_3sigma_fraction"] < 0.05, nees
    st = a["states"]
    assert st["frames"].get("tracking", 0) > 0.8 * a["n_frames"]
    assert st["tracking_max_error_m"] < 0.10
    frames_with_tags = np.mean([f.tag_pose is not None for f in res.frames])
    assert frames_with_tags > 0.75  # the old detector (decimate 3, margin >= 20) saw a quarter
