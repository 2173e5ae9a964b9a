"""Atomic save: a saver SIGKILLed at random instants never leaves a torn calibration.json."""

from __future__ import annotations

import logging
import os
import random
import signal
import time
from dataclasses import replace

import pytest

from calibration_store import document_store as store_mod
from calibration_store.schema import Calibration, CameraCalibration
from calibration_store.store import CalibrationStore

log = logging.getLogger(__name__)

PAYLOAD = 4000  # ints in the file: ~60 kB, so a kill often lands inside a write


def calibration_with_seq(seq: int) -> Calibration:
    """A valid calibration whose every part carries ``seq`` (a torn mix would show)."""
    cam = CameraCalibration(rms_px=seq / 1000.0, extra={"seq": seq, "payload": [seq] * PAYLOAD})
    return Calibration(camera=cam)


def seq_of(cal: Calibration) -> int:
    extra = cal.camera.extra
    seq = extra["seq"]
    assert extra["payload"] == [seq] * PAYLOAD, "payload mixes two saves"
    assert cal.camera.rms_px == pytest.approx(seq / 1000.0)
    return seq


def _saver(path, first_seq: int) -> None:
    """Child process: save forever, seq counting up, until killed."""
    try:
        s = CalibrationStore(path, max_history=3)
        seq = first_seq
        while True:
            s.save(calibration_with_seq(seq))
            seq += 1
    finally:
        os._exit(0)


def test_kill_200_times_never_tears(tmp_path):
    path = tmp_path / "calibration.json"
    s = CalibrationStore(path, max_history=3)
    t_save = time.perf_counter()
    for _ in range(3):
        s.save(calibration_with_seq(0))
    t_save = (time.perf_counter() - t_save) / 3
    # kill instants spread over ~4 save cycles whatever the machine's speed (~7 ms a save here)
    max_delay = min(0.2, max(0.01, 4 * t_save))
    rng = random.Random(20261213)
    last_seq, next_first, changed, mid_write = 0, 1, 0, 0
    t0 = time.monotonic()
    kills = 0
    # 200 kills at least; on a busy machine (a forked child starts slowly) go on, with longer
    # delays, until enough kills landed after and inside saves for the test to mean something
    while kills < 200 or ((changed < 20 or mid_write < 5) and kills < 800):
        kills += 1
        if kills % 50 == 0 and changed < kills // 10:
            max_delay = min(0.5, max_delay * 1.5)
        pid = os.fork()
        if pid == 0:  # pragma: no cover - child
            _saver(path, next_first)
        time.sleep(rng.uniform(0.0, max_delay))
        os.kill(pid, signal.SIGKILL)
        _, status = os.waitpid(pid, 0)
        assert os.WIFSIGNALED(status) and os.WTERMSIG(status) == signal.SIGKILL

        stale = [n for d in (tmp_path, tmp_path / "history") if d.exists()
                 for n in os.listdir(d) if n.endswith(".tmp")]
        mid_write += bool(stale)
        assert len(stale) <= 2, stale  # each save clears what an earlier killed save left

        res = s.load()
        assert res.ok, res.error
        seq = seq_of(res.calibration)
        assert last_seq <= seq < next_first + 100_000  # the old or a newer complete file
        changed += seq != last_seq
        last_seq = seq
        next_first = seq + 1_000  # the next child's saves are recognisably newer
        for entry in s.history():
            assert entry.valid, entry.summary
    elapsed = time.monotonic() - t0
    log.info("%d kills: %d saw a newer file, %d landed inside a save, %.1f s (save %.1f ms)", kills,
             changed, mid_write, elapsed, 1e3 * t_save)
    assert changed >= 20, "the children hardly ever completed a save: the test would prove nothing"
    assert mid_write >= 5, "hardly any kill landed inside a save: the test would prove nothing"


def test_failed_rename_leaves_old_file_and_no_temp(tmp_path, monkeypatch):
    path = tmp_path / "calibration.json"
    s = CalibrationStore(path)
    s.save(calibration_with_seq(1))
    before = path.read_bytes()

    def boom(src, dst):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(store_mod.os, "replace", boom)
    with pytest.raises(OSError, match="No space"):
        s.save(calibration_with_seq(2))
    monkeypatch.undo()
    assert path.read_bytes() == before
    assert not [n for n in os.listdir(tmp_path) if n.endswith(".tmp")]
    assert seq_of(s.load().calibration) == 1


def test_failed_fsync_leaves_old_file(tmp_path, monkeypatch):
    path = tmp_path / "calibration.json"
    s = CalibrationStore(path)
    s.save(calibration_with_seq(1))
    before = path.read_bytes()
    real_fsync = os.fsync
    calls = {"n": 0}

    def flaky_fsync(fd):
        calls["n"] += 1
        if calls["n"] == 2:  # the new calibration.json's temp file (1 is the history copy)
            raise OSError(5, "Input/output error")
        return real_fsync(fd)

    monkeypatch.setattr(store_mod.os, "fsync", flaky_fsync)
    with pytest.raises(OSError, match="Input/output"):
        s.save(calibration_with_seq(2))
    monkeypatch.undo()
    assert path.read_bytes() == before


def test_invalid_calibration_is_refused_before_touching_disk(tmp_path):
    path = tmp_path / "calibration.json"
    s = CalibrationStore(path)
    s.save(calibration_with_seq(1))
    before = path.read_bytes()
    bad = replace(calibration_with_seq(2), camera=replace(CameraCalibration(), flip="sideways"))
    with pytest.raises(ValueError, match="camera.flip"):
        s.save(bad)
    with pytest.raises(TypeError, match="Calibration"):
        s.save({"schema": "seapose.calibration/1"})  # type: ignore[arg-type]
    assert path.read_bytes() == before
    assert s.history() == []


def test_saved_file_mode_is_kept(tmp_path):
    path = tmp_path / "calibration.json"
    s = CalibrationStore(path)
    s.save(Calibration())
    assert path.stat().st_mode & 0o777 == 0o644
    path.chmod(0o600)
    s.save(Calibration())
    assert path.stat().st_mode & 0o777 == 0o600
