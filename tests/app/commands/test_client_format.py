"""``seapose client`` for people: readable sizes, short number lists, a recordings table, one pose line."""

from __future__ import annotations

from app.commands import client_format as cf


def test_sizes_and_numbers_are_readable():
    assert cf.size(512) == "512 B" and cf.size(63_900) == "63.9 KB" and cf.size(2_500_000_000) == "2.5 GB"
    assert cf.number(0.123456789) == "0.1235" and cf.number(None) == "-" and cf.number(True) == "yes"


def test_status_becomes_aligned_lines_with_short_lists():
    doc = {"state": "running", "rates": {"imu_hz": 100.0, "frames_hz": 29.97},
           "calibration": {"offsets": list(range(22))}, "recording": {"bytes": 1_234_567}}
    text = cf.human(doc)
    lines = text.splitlines()
    assert "rates.imu_hz" in text and "100" in text
    assert "... (22 values)" in text  # 22 offset bytes are not one long line
    assert "1.2 MB" in text
    assert len({line.index(line.split()[1]) for line in lines}) == 1  # values in one column
    assert max(len(line) for line in lines) < 100


def test_recordings_table_and_pose_line():
    doc = {"recordings": [{"name": "dive1.mcap", "started_at": "2026-12-16T10:00:00+00:00",
                           "duration_s": 61.5, "bytes": 12_000_000, "complete": True,
                           "channels": {"/imu": 6000}},
                          {"name": "cut.mcap", "duration_s": 3.0, "bytes": 900, "complete": False,
                           "channels": {}}],
           "current": {"state": "recording", "name": "now.mcap", "duration_s": 2.0, "bytes": 5000}}
    text = cf.human(doc, "recordings")
    head, first, second, now = text.splitlines()
    assert head.split()[:2] == ["name", "start"]
    assert "12.0 MB" in first and "complete" in first and "cut short" in second
    assert "recording now: now.mcap" in now and "5.0 KB" in now
    line = cf.pose_line({"fused": {"state": "tracking", "T_world_cam": {"position": [1, 2, -0.5]},
                                   "sigma": {"position_m": [0.003, 0.004, 0.0]}}})
    assert line == "x +1.000  y +2.000  z -0.500 m  [tracking]  1-sigma 0.005 m"
