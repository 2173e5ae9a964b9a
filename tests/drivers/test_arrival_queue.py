"""ArrivalQueue: a lagging consumer loses the oldest waiting frames, never IMU samples, and order holds."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from core.samples import Frame, ImuSample
from drivers.sources import ArrivalQueue


def imu(t: int) -> ImuSample:
    return ImuSample(t_ns=t, accel=np.zeros(3), gyro=np.zeros(3))


def frame(t: int) -> Frame:
    return Frame(t_ns=t, image=np.zeros((2, 2), np.uint8), seq=t)


def drain(q: ArrivalQueue) -> list:
    out = []
    while (ev := q.get(timeout=0)) is not None:
        out.append(ev)
    return out


def test_frames_beyond_the_limit_go_oldest_first_and_every_sample_stays():
    q = ArrivalQueue(max_frames=2)
    for t in range(30):
        q.put(frame(t) if t % 3 == 0 else imu(t))
    got = drain(q)
    assert [e.t_ns for e in got if isinstance(e, Frame)] == [24, 27]
    assert [e.t_ns for e in got if isinstance(e, ImuSample)] == [t for t in range(30) if t % 3]
    assert [e.t_ns for e in got] == sorted(e.t_ns for e in got)      # arrival order kept
    assert q.dropped_frames == 8 and q.dropped_events == 0


def test_past_max_events_the_oldest_goes_and_a_marker_passes():
    q = ArrivalQueue(max_frames=1, max_events=5)
    end = object()
    for t in range(8):
        q.put(imu(t))
    q.put(end)
    got = drain(q)
    assert [getattr(e, "t_ns", None) for e in got] == [4, 5, 6, 7, None] and got[-1] is end
    assert q.dropped_events == 4


def test_get_waits_for_a_put_from_another_thread():
    q = ArrivalQueue()
    threading.Timer(0.05, q.put, args=(imu(1),)).start()
    assert q.get(timeout=5.0).t_ns == 1
    assert q.get(timeout=0.01) is None


def test_bad_limits_are_refused():
    with pytest.raises(ValueError):
        ArrivalQueue(max_frames=0)
    with pytest.raises(ValueError):
        ArrivalQueue(max_frames=10, max_events=5)
