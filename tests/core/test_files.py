"""The one atomic writer: whole new content, the old mode kept, no temp file left, folder fsync-ed."""

from __future__ import annotations

import os

import pytest

import core.files as files


def test_replaces_whole_file_and_keeps_its_mode(tmp_path):
    p = tmp_path / "sub" / "f.json"
    files.atomic_write_bytes(p, b"one", mode=0o600)
    assert p.read_bytes() == b"one" and p.stat().st_mode & 0o777 == 0o600
    p.chmod(0o640)
    files.atomic_write_bytes(p, b"two")
    assert p.read_bytes() == b"two" and p.stat().st_mode & 0o777 == 0o640
    assert os.listdir(p.parent) == ["f.json"]


def test_the_folder_is_fsynced_after_the_rename(tmp_path, monkeypatch):
    synced = []
    monkeypatch.setattr(files, "fsync_dir", lambda d: synced.append(d))
    files.atomic_write_bytes(tmp_path / "f", b"x")
    assert synced == [tmp_path]


def test_a_failed_write_leaves_the_old_file_and_no_temp(tmp_path, monkeypatch):
    p = tmp_path / "f"
    p.write_bytes(b"old")

    def boom(*_a):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(files.os, "replace", boom)
    with pytest.raises(OSError):
        files.atomic_write_bytes(p, b"new")
    assert p.read_bytes() == b"old" and os.listdir(tmp_path) == ["f"]
