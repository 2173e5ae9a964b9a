"""On the simulated rig (real time), /api/v1/pose has a tag pose within 2 cm of the ground truth."""

from __future__ import annotations

import time

import numpy as np
import pytest

from drivers.sim.rig import SimRig
from tests.app.live_server import start_live_server


def _sim_rig():
    return SimRig("bench", seed=0, realtime=True)


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    srv = start_live_server(tmp_path_factory.mktemp("cfg"), rig=_sim_rig())
    yield srv
    srv.close()


def test_pose_uses_tags_and_matches_truth(live):
    good = []
    t_end = time.monotonic() + 20
    while time.monotonic() < t_end and len(good) < 10:
        p = live.get("/api/v1/pose").json()
        tag, truth = p["tag"], p["truth"]
        if tag and truth and tag["n_tags"] >= 1 and abs(tag["t_ns"] - truth["t_ns"]) == 0:
            good.append(np.linalg.norm(np.subtract(tag["position"], truth["position"])))
        time.sleep(0.1)
    assert len(good) >= 10, "no tag pose with ground truth in 20 s"
    assert np.median(good) < 0.02, good
    err = live.get("/api/v1/status").json()["truth_error"]
    assert err and err["tag_position_error_m"] < 0.05


def test_pose_changes_over_time(live):
    p1 = live.wait_for(lambda: live.get("/api/v1/pose").json()["truth"], 10, "truth")
    time.sleep(1.0)
    p2 = live.get("/api/v1/pose").json()["truth"]
    assert p2["t_ns"] > p1["t_ns"] and p2["position"] != p1["position"]
