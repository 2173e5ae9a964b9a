"""`seapose bench --only stress`: its plumbing on a short run, and its pieces on their own."""

from __future__ import annotations

import json
from types import SimpleNamespace

import pytest

from app.commands import bench
from app.stress import StressOptions, cpu_burners, imu_stream_stats, injected_holes, run_stress

SCORE_FIELDS = ("frames", "frames_with_estimate", "tags_in_view_fraction", "position_rmse_m",
                "position_max_m", "nees_position_mean", "nees_position_median", "beyond_3sigma_fraction",
                "max_error_while_tracking_m", "states", "reinit_count", "reinit_reasons", "outages",
                "frames_before_imu")


def test_imu_stream_stats_counts_gaps_and_rate():
    t = [i * 10_000_000 for i in range(100)] + [1_200_000_000 + i * 10_000_000 for i in range(50)]
    s = imu_stream_stats(t)
    assert s["samples"] == 150 and s["gaps"] == 1
    assert s["longest_gap_ms"] == pytest.approx(210.0)
    assert s["largest_gaps"] == [{"at_s": 0.99, "ms": 210.0}]
    assert s["non_increasing"] == 0
    assert imu_stream_stats([5])["rate_hz"] is None


def test_cpu_burners_spin_and_stop():
    with cpu_burners(1) as procs:
        assert len(procs) == 1 and procs[0].poll() is None
    assert procs[0].poll() is not None


def test_bad_stress_arguments_are_a_reported_error(capsys):
    args = SimpleNamespace(only="stress", load=False, json=True, quick=False, seed=0, replay_seconds=1.0,
                           stress_seconds=0.0, stress_burners=2, stress_stamping="chip",
                           stress_reader="process")
    assert bench.run(args) == 1
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert "stress-seconds" in out["stress"]["error"]


@pytest.mark.slow
def test_short_stress_run_reports_every_field():
    out = run_stress(StressOptions(duration_s=4.0, burners=1, gaps_s=(0.05,)))
    json.dumps(out)
    for part in ("live", "replay", "replay_same_holes"):
        for k in SCORE_FIELDS:
            assert k in out[part], (part, k)
        # on a busy host the chip may still be booting for all of a short live run
        assert out[part]["frames"] + out[part]["frames_before_imu"] > 0
    live = out["live"]
    assert "completed" in live and "wall_s" in live
    assert live["imu"]["samples"] >= 0
    for k in ("rate_hz", "gaps", "longest_gap_ms", "stamping_error", "source"):
        assert k in live["imu"]
    for k in ("n", "abs_error_ms", "repeated", "missed", "gap_error_ms_max"):
        assert k in live["imu"]["stamping_error"]
    assert live["imu"]["stamping_error"]["unmatched"] == 0
    assert live["imu"]["source"]["stamping"] == "chip"
    assert "live_to_replay_rmse" in out and out["target"]["live_to_replay_rmse_max"] == 1.5
    assert out["replay"]["imu"]["rate_hz"] == pytest.approx(100.0, rel=0.01)
    # the reference carries the holes the injected stall left in the live stream, nothing else
    holes = live["injected_holes_ns"]
    assert len(holes) <= 1 and "live_to_clean_replay_rmse" in out
    dropped = out["replay"]["imu"]["samples"] - out["replay_same_holes"]["imu"]["samples"]
    # an open interval of L holds L / h - 1 to L / h + 1 samples of a 10 ms grid: its ends are the
    # live stream's chip-stamped times, off the recording's grid by its stamping error
    assert abs(dropped - sum((b - a) / 1e7 for a, b in holes)) <= len(holes)


def test_injected_holes_are_the_intervals_the_stalls_left():
    t = [i * 10_000_000 for i in range(100)]
    t = t[:30] + t[50:80] + t[92:]  # a 200 ms hole after sample 29, a 120 ms one after 79
    # stalls began with 29 and 59 samples received (the wire still held a sample or two)
    holes = injected_holes(t, [(29, 0.2), (59, 0.12)])
    assert holes == [(290_000_000, 500_000_000), (790_000_000, 920_000_000)]
    assert injected_holes(t, [(95, 0.3)]) == []  # no hole after it: none reported
    assert injected_holes([], [(0, 0.1)]) == []
