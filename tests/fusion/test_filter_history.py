"""The filter history's lazy covariance: the same numbers as propagating it at every step."""

from __future__ import annotations

import numpy as np
import pytest

from fusion.filter import FilterOptions, PoseFilter
from fusion.propagate import propagate
from tests.fusion.ekf_truth_harness import Scenario, make_events


class EagerFilter(PoseFilter):
    """The reference: every step's covariance computed as soon as its state is (the filter before
    the covariance was made lazy)."""

    def _step(self, prev, e):
        x, P = propagate(prev.x, prev.P, 0.5 * (prev.accel + e.accel), 0.5 * (prev.gyro + e.gyro),
                         (e.t_ns - prev.t_ns) * 1e-9, self.options.noise)
        e.x, e.P = x, (P if e.gap_s is None else self._gap_inflated(P, e.gap_s))


def _events():
    """3 s with frames 35 ms late, a 0.3 s IMU gap (widened, not reinitialised), and a frame that
    reaches the filter ahead of the IMU samples of its exposure (late samples go in before it)."""
    sc = Scenario(duration_s=3.0, seed=2, latency_s=0.035, with_quat=True)
    events, _, cam, tm, ext = make_events(sc)
    events = [ev for ev in events  # the rig stalled: neither IMU nor frames for 0.3 s
              if not 2.0e9 <= (ev[1].t_ns if ev[0] == "imu" else ev[1]) < 2.3e9]
    ahead = min((i for i, ev in enumerate(events) if ev[0] == "frame" and ev[1] > 1.04e9),
                key=lambda i: events[i][1])
    frame = events.pop(ahead)
    first_late = next(i for i, ev in enumerate(events) if ev[0] == "imu" and ev[1].t_ns > 1.0e9)
    events.insert(first_late, frame)
    return events, cam, tm, ext


def _same_estimate(a, b) -> None:
    assert (a is None) == (b is None)
    if a is not None:
        assert np.array_equal(a.P, b.P)
        assert np.array_equal(a.T_world_imu.t, b.T_world_imu.t)
        assert np.array_equal(a.T_world_imu.R, b.T_world_imu.R)
        assert np.array_equal(a.v_world, b.v_world) and a.state == b.state


@pytest.mark.parametrize("attitude_source", ["off", "roll_pitch"])
def test_lazy_covariance_equals_the_eager_one(attitude_source):
    events, cam, tm, ext = _events()
    opts = FilterOptions(attitude_source=attitude_source)
    lazy, eager = PoseFilter(cam, tm, ext, opts), EagerFilter(cam, tm, ext, opts)
    pending_seen = 0
    for ev in events:
        if ev[0] == "imu":
            lazy.add_imu(ev[1])
            eager.add_imu(ev[1])
            pending_seen += sum(h.covariance_pending for h in lazy._hist)
            continue
        _, t_ns, dets, tp, _ = ev
        ul, ue = lazy.add_frame(t_ns, dets, tp), eager.add_frame(t_ns, dets, tp)
        assert (ul.accepted, ul.reason, ul.mahalanobis) == (ue.accepted, ue.reason, ue.mahalanobis) \
            or np.isnan(ul.mahalanobis)
        _same_estimate(ul.estimate, ue.estimate)
        _same_estimate(lazy.estimate_at(t_ns), eager.estimate_at(t_ns))
    c = lazy.status()["counts"]
    assert c == eager.status()["counts"]
    assert c["imu_gaps"] == 1 and c["accepted"] > 60 and c["imu_out_of_order"] == 0
    assert attitude_source == "off" or c["attitude_updates"] > 10
    assert pending_seen > 100  # the covariance was lazy: otherwise this test proves nothing
    _same_estimate(lazy.estimate(), eager.estimate())
    assert len(lazy._hist) == len(eager._hist)
    for hl, he in zip(lazy._hist, eager._hist, strict=True):
        assert hl.t_ns == he.t_ns and np.array_equal(hl.P, he.P)


def test_a_pending_covariance_is_the_chain_of_propagate_steps():
    """Three samples after a fix, unread: reading the last one gives what ``propagate`` gives step
    by step, widened by the gap before it."""
    events, cam, tm, ext = _events()
    f = PoseFilter(cam, tm, ext)
    it = iter(events)
    for ev in it:
        if ev[0] == "frame":
            if f.add_frame(ev[1], ev[2], ev[3]).accepted:
                break
        else:
            f.add_imu(ev[1])
    samples = [ev[1] for ev in it if ev[0] == "imu"][:3]
    start = f._hist[-1]
    x, P = start.x, start.P.copy()
    prev = start
    for i, s in enumerate(samples):
        if i == 2:  # hold the last one back: a gap of 0.15 s
            s = type(s)(s.t_ns + 150_000_000, s.accel, s.gyro)
        f.add_imu(s)
        dt = (s.t_ns - prev.t_ns) * 1e-9
        x, P = propagate(x, P, 0.5 * (prev.accel + s.accel), 0.5 * (prev.gyro + s.gyro), dt,
                         f.options.noise)
        prev = s
    P = f._gap_inflated(P, dt)
    last = f._hist[-1]
    assert last.covariance_pending and f._hist[-2].covariance_pending
    assert np.array_equal(last.P, P) and np.array_equal(last.x.p_world_imu, x.p_world_imu)
    assert not f._hist[-2].covariance_pending  # read on the way


def test_a_late_frame_re_propagated_across_an_imu_gap_keeps_its_widening():
    """A frame exposed before an IMU gap reaches the filter after it (the camera ran on while the
    IMU was silent): the re-propagation across the gap widens it as the first pass did."""
    sc = Scenario(duration_s=1.6, seed=2, latency_s=0.035)
    events, _, cam, tm, ext = make_events(sc)
    f = PoseFilter(cam, tm, ext)
    held = None
    for ev in events:
        t = ev[1].t_ns if ev[0] == "imu" else ev[1]
        if t > 1.45e9:
            if ev[0] == "frame" and held is None:
                held = ev  # exposed before the gap, delivered after it
            continue
        if ev[0] == "imu":
            f.add_imu(ev[1])
        else:
            f.add_frame(ev[1], ev[2], ev[3])
    last = next(ev[1] for ev in reversed(events) if ev[0] == "imu" and ev[1].t_ns <= 1.45e9)
    s = type(last)(last.t_ns + 300_000_000, last.accel, last.gyro)
    f.add_imu(s)  # 0.3 s of silence
    assert f.status()["counts"]["imu_gaps"] == 1
    assert f.add_frame(held[1], held[2], held[3]).accepted
    end = f._hist[-1]
    prev = f._hist[-2]
    assert end.t_ns == s.t_ns and end.gap_s == pytest.approx(0.3, abs=0.011) and prev.t_ns < s.t_ns - 2e8
    x, P = propagate(prev.x, prev.P, 0.5 * (prev.accel + end.accel), 0.5 * (prev.gyro + end.gyro),
                     (end.t_ns - prev.t_ns) * 1e-9, f.options.noise)
    assert np.array_equal(end.P, f._gap_inflated(P, end.gap_s))
    assert not np.allclose(end.P, P)  # the widening is there, not dropped by the re-propagation


def test_estimates_read_from_another_thread_while_the_filter_runs():
    """Outputs read estimates on their own threads (their covariance is resolved on read) while
    the pipeline thread steps and updates the history: no reader error, no torn covariance."""
    import threading

    events, cam, tm, ext = _events()
    f = PoseFilter(cam, tm, ext)
    stop, errors, reads = threading.Event(), [], [0]

    def reader():
        while not stop.is_set():
            try:
                e = f.estimate()
                if e is not None:
                    assert e.P is not None and np.all(np.isfinite(e.P))
                    reads[0] += 1
            except Exception as exc:  # noqa: BLE001 - any error of the reader fails the test
                errors.append(repr(exc))
                return

    threads = [threading.Thread(target=reader)]
    for t in threads:
        t.start()
    try:
        for ev in events[:len(events) // 2]:
            if ev[0] == "imu":
                f.add_imu(ev[1])
            else:
                f.add_frame(ev[1], ev[2], ev[3])
    finally:
        stop.set()
        for t in threads:
            t.join(5.0)
    assert not errors, errors[:3]
    assert reads[0] > 10
