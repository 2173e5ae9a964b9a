"""Every save keeps the previous file in history/; entries are listed, restorable, pruned."""

from __future__ import annotations

import json
import os
import threading
from dataclasses import replace
from datetime import datetime

import numpy as np
import pytest

from calibration_store import document_store as store_mod
from calibration_store.schema import Calibration, CameraCalibration, ImuCalibration, TagMap
from calibration_store.store import CalibrationStore, StoreError, TagMapStore, UnknownEntryError


def cal_fx(fx: float) -> Calibration:
    K = np.array([[fx, 0.0, 320.0], [0.0, fx, 240.0], [0.0, 0.0, 1.0]])
    return Calibration(camera=CameraCalibration(K=K, rms_px=0.25))


def test_history_lists_previous_versions_newest_first(tmp_path):
    s = CalibrationStore(tmp_path / "calibration.json")
    assert s.history() == []
    for fx in (500.0, 510.0, 520.0):
        s.save(cal_fx(fx))
    entries = s.history()
    assert len(entries) == 2  # the first save replaced nothing
    assert "fx=510.0" in entries[0].summary and "fx=500.0" in entries[1].summary
    assert "rms=0.25 px" in entries[0].summary
    assert all(e.valid for e in entries)
    assert entries[0].archived_at >= entries[1].archived_at
    datetime.fromisoformat(entries[0].archived_at)
    assert entries[0].saved_at is not None and entries[0].size_bytes == entries[0].path.stat().st_size
    assert entries[0].path.parent == tmp_path / "history"
    assert set(entries[0].to_dict()) == {"id", "archived_at", "saved_at", "summary", "valid", "size_bytes"}
    assert s.load().calibration.camera.fx == 520.0


def test_restore_puts_entry_back_and_is_undoable(tmp_path):
    path = tmp_path / "calibration.json"
    s = CalibrationStore(path)
    for fx in (500.0, 510.0, 520.0):
        s.save(cal_fx(fx))
    oldest = s.history()[-1]
    s.restore(oldest.id)
    assert path.read_bytes() == oldest.path.read_bytes()  # restored byte for byte (its saved_at kept)
    assert s.load().calibration.camera.fx == 500.0
    newest = s.history()[0]
    assert "fx=520.0" in newest.summary  # what restore replaced went to history
    s.restore(newest.id)
    assert s.load().calibration.camera.fx == 520.0


def test_restore_refuses_unknown_and_invalid_entries(tmp_path):
    path = tmp_path / "calibration.json"
    s = CalibrationStore(path)
    s.save(cal_fx(500.0))
    path.write_text('{"schema": "seapose.calibration/7"}')  # someone broke the file
    s.save(cal_fx(510.0))  # the broken file is kept in history, not lost
    (broken,) = s.history()
    assert not broken.valid and "unknown version" in broken.summary
    before = path.read_bytes()
    with pytest.raises(StoreError, match="cannot be restored"):
        s.restore(broken.id)
    unknown_seq = "calibration-999999-" + broken.id.rsplit("-", 1)[1]
    for bad_id in ("nope", "../calibration", "tagmap-000001-20260101T000000.000000Z", unknown_seq,
                   "calibration-000001-20260101T000000.000000Z/../../x"):
        with pytest.raises(UnknownEntryError):
            s.restore(bad_id)
    assert path.read_bytes() == before
    assert len(s.history()) == 1


def test_history_is_per_file_and_pruned(tmp_path):
    cs = CalibrationStore(tmp_path / "calibration.json", max_history=3)
    ts = TagMapStore(tmp_path / "tagmap.json")
    for i in range(6):
        cs.save(cal_fx(500.0 + i))
    ts.save(TagMap())
    ts.save(TagMap())
    entries = cs.history()
    assert [e.summary.split()[2] for e in entries] == ["fx=504.0", "fx=503.0", "fx=502.0"]
    assert len(ts.history()) == 1 and "no tags" in ts.history()[0].summary
    assert len(os.listdir(tmp_path / "history")) == 4


def test_rapid_saves_get_distinct_entries(tmp_path):
    s = CalibrationStore(tmp_path / "calibration.json", max_history=None)
    for i in range(30):
        s.save(cal_fx(400.0 + i))
    ids = [e.id for e in s.history()]
    assert len(ids) == len(set(ids)) == 29
    assert [float(e.summary.split()[2][3:]) for e in s.history()] == [428.0 - i for i in range(29)]


def test_update_keeps_the_other_parts(tmp_path):
    s = CalibrationStore(tmp_path / "calibration.json")
    imu = ImuCalibration(bno055_offsets=bytes(range(22)), levels={"sys": 3, "gyro": 3, "accel": 3, "mag": 3})
    s.update(imu=imu)
    s.update(camera=cal_fx(555.0).camera)
    cal = s.load().calibration
    assert cal.imu.bno055_offsets == bytes(range(22)) and cal.camera.fx == 555.0
    assert cal.saved_at is not None
    assert len(s.history()) == 1


def test_concurrent_updates_do_not_lose_parts(tmp_path):
    path = tmp_path / "calibration.json"
    CalibrationStore(path).save(Calibration())
    errors: list[BaseException] = []

    def worker(kind: str) -> None:
        s = CalibrationStore(path)
        try:
            for i in range(15):
                if kind == "cam":
                    s.update(camera=cal_fx(600.0 + i).camera)
                else:
                    s.update(imu=ImuCalibration(bno055_offsets=bytes([i] * 22)))
        except BaseException as exc:  # noqa: BLE001 - surfaced below
            errors.append(exc)

    threads = [threading.Thread(target=worker, args=(k,)) for k in ("cam", "imu")]
    for t in threads:
        t.start()
    for t in threads:
        t.join(30)
    assert not errors
    cal = CalibrationStore(path).load().calibration
    assert cal.camera.fx == 614.0 and cal.imu.bno055_offsets == bytes([14] * 22)


def test_save_stamps_saved_at_and_writes_documented_json(tmp_path):
    path = tmp_path / "calibration.json"
    CalibrationStore(path).save(replace(Calibration(), saved_at=None))
    doc = json.loads(path.read_text())
    assert doc["schema"] == "seapose.calibration/1"
    assert set(doc) == {"schema", "saved_at", "imu", "camera", "extrinsics"}
    assert datetime.fromisoformat(doc["saved_at"]).utcoffset().total_seconds() == 0
    assert path.read_text().endswith("}\n")


def test_order_survives_a_clock_that_jumps_back(tmp_path, monkeypatch):
    """A Pi has no RTC: before NTP its clock may be far behind the time of earlier saves."""
    s = CalibrationStore(tmp_path / "calibration.json", max_history=2)
    for fx in (500.0, 510.0):
        s.save(cal_fx(fx))

    class EarlyClock(datetime):
        @classmethod
        def now(cls, tz=None):
            return datetime(1970, 1, 1, 0, 0, 5, tzinfo=tz)

    monkeypatch.setattr(store_mod, "datetime", EarlyClock)
    s.save(cal_fx(520.0))
    s.save(cal_fx(530.0))
    monkeypatch.undo()
    entries = s.history()
    assert [e.summary.split()[2] for e in entries] == ["fx=520.0", "fx=510.0"]  # pruned the oldest
    assert entries[0].archived_at.startswith("1970")


def _fxs(store: CalibrationStore) -> list[float]:
    return [float(e.summary.split()[2][3:]) for e in store.history()]


def test_history_is_bounded_in_bytes(tmp_path):
    s = CalibrationStore(tmp_path / "calibration.json", max_history=None, max_history_bytes=10_000)
    s.save(cal_fx(300.0))
    size = len((tmp_path / "calibration.json").read_bytes())
    for i in range(40):
        s.save(cal_fx(301.0 + i))
    total = sum(e.size_bytes for e in s.history())
    assert total <= 10_000 and len(s.history()) == 10_000 // size
    assert _fxs(s)[0] == 339.0  # the newest kept, the oldest dropped


def test_a_save_loop_keeps_the_pinned_save(tmp_path):
    """The wizards' save (pin=True) survives any number of later saves, by count and by bytes."""
    s = CalibrationStore(tmp_path / "calibration.json", max_history=3, max_history_bytes=50_000)
    s.save(cal_fx(400.0))
    s.update(camera=cal_fx(450.0).camera, pin=True)  # a wizard's Accept
    for i in range(20):
        s.save(cal_fx(500.0 + i))
    fxs = _fxs(s)
    assert 450.0 in fxs and len(fxs) == 3
    assert fxs[:2] == [518.0, 517.0]
    # a newer pinned save takes the protection over
    s.update(camera=cal_fx(460.0).camera, pin=True)
    for i in range(5):
        s.save(cal_fx(600.0 + i))
    assert 460.0 in _fxs(s) and 450.0 not in _fxs(s)


def test_wizard_saves_are_pinned(tmp_path):
    from app.wizards import save_calibration_parts

    class Rt:
        calibration = cal_fx(400.0)
        store = CalibrationStore(tmp_path / "calibration.json", max_history=2)

        def apply_calibration(self, cal, *, save=True):
            self.calibration = cal

    rt = Rt()
    rt.store.save(cal_fx(400.0))
    save_calibration_parts(rt, camera=cal_fx(450.0).camera)
    for i in range(6):
        rt.store.save(cal_fx(500.0 + i))
    assert 450.0 in _fxs(rt.store)
