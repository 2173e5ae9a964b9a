"""A short version (8 s) of the load test: 10 SSE + 3 MJPEG clients + 20 REST req/s; no client error."""

from __future__ import annotations

import pytest

from app.loadtest import run_benchmark
from tests.app.live_server import make_rig


@pytest.mark.slow  # > 10 s on a loaded 2-core host; make test runs it
@pytest.mark.timeout(120)
def test_short_load_no_client_error_and_pipeline_keeps_its_rate():
    res = run_benchmark(8.0, baseline_s=4.0, sse=10, mjpeg=3, rest_rps=20.0, rig=make_rig())
    c = res["clients"]
    assert c["n_errors"] == 0, c["errors"]
    assert all(n >= 20 for n in c["sse_events"]), c["sse_events"]
    assert all(n >= 5 for n in c["mjpeg_frames"]), c["mjpeg_frames"]
    assert c["rest"]["count"] >= 0.8 * 20 * 8 and c["rest"]["errors"] == 0
    assert c["rest"]["p95_ms"] < 500, c["rest"]
    base, load = res["baseline"], res["under_load"]
    # The IMU side must keep up (100 Hz source); on 2 shared cores frames may slow a little.
    assert load["imu_hz"] >= 0.9 * base["imu_hz"], res
    assert res["server_streams"]["refused"] == {"sse": 0, "mjpeg": 0}
