"""The recordings index: each file described once, entries from the recorder at stop, kept on disk."""

from __future__ import annotations

import os
import time

from app.recording_index import INDEX_FILE, RecordingIndex


def _wait(pred, timeout: float = 10.0):
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if pred():
            return True
        time.sleep(0.02)
    return False


def test_each_file_is_described_once_and_changes_again(tmp_path):
    calls = []

    def describe(p):
        calls.append(p.name)
        return {"name": p.name, "bytes": p.stat().st_size, "duration_s": 1.0, "channels": {"/imu": 3},
                "complete": True, "error": None}

    (tmp_path / "a.mcap").write_bytes(b"x" * 10)
    (tmp_path / "notes.txt").write_text("not a recording")
    os.symlink(tmp_path / "elsewhere.mcap", tmp_path / "link.mcap")  # never listed, never read
    idx = RecordingIndex(tmp_path, describe=describe).start()
    try:
        assert _wait(lambda: not idx.scan(None)[0]["pending"])
        for _ in range(50):
            items = idx.scan(None)
        assert [i["name"] for i in items] == ["a.mcap"] and items[0]["duration_s"] == 1.0
        assert calls == ["a.mcap"]
        with open(tmp_path / "a.mcap", "ab") as f:  # the file changed: described again, once
            f.write(b"more")
        assert idx.scan(None)[0]["pending"] is True
        assert _wait(lambda: not idx.scan(None)[0]["pending"])
        for _ in range(20):
            idx.scan(None)
        assert calls == ["a.mcap", "a.mcap"]
    finally:
        idx.stop()
    # a restart reads the kept index, not the file
    assert (tmp_path / INDEX_FILE).is_file()
    idx2 = RecordingIndex(tmp_path, describe=describe).start()
    try:
        assert idx2.scan(None)[0]["pending"] is False and calls == ["a.mcap", "a.mcap"]
    finally:
        idx2.stop()


def test_a_stopped_recording_is_entered_without_reading_it(tmp_path):
    calls = []
    idx = RecordingIndex(tmp_path, describe=lambda p: calls.append(p) or {}, persist=False).start()
    try:
        (tmp_path / "dive.mcap").write_bytes(b"y" * 100)
        assert idx.scan(tmp_path / "dive.mcap") == []  # being recorded: its figures come from the recorder
        idx.put(tmp_path / "dive.mcap", {"duration_s": 2.5, "channels": {"/imu": 250}, "complete": True,
                                         "error": None})
        items = idx.scan(None)
        assert items[0]["pending"] is False and items[0]["bytes"] == 100 and items[0]["duration_s"] == 2.5
        (tmp_path / "dive.mcap").unlink()
        assert idx.scan(None) == []
        assert calls == []
    finally:
        idx.stop()


def test_the_default_describer_runs_in_a_child(tmp_path):
    """Without a ``describe`` the file is read by ``python -m app.recording_index`` (not this process)."""
    (tmp_path / "bad.mcap").write_bytes(b"not an mcap file")
    idx = RecordingIndex(tmp_path, persist=False).start()
    try:
        assert _wait(lambda: not idx.scan(None)[0]["pending"], 60.0)
        item = idx.scan(None)[0]
        assert item["error"] and item["complete"] is False and idx.described == 1
    finally:
        idx.stop()
