"""The IMU wizard's feeder takes the bus's "imu" records only: nothing else is queued or built for it."""

from __future__ import annotations

import threading
import time
from types import SimpleNamespace

from app.runtime import Broadcaster
from app.wizards.imu import WizardPoller


def test_the_wizard_feeder_takes_imu_records_only():
    bus = Broadcaster()
    fed: list = []
    got_one = threading.Event()

    def feed(rec):
        fed.append(rec)
        got_one.set()

    poller = WizardPoller(SimpleNamespace(runtime=SimpleNamespace(bus=bus), feed=feed), idle_stop_s=2.0)
    poller.touch()
    deadline = time.monotonic() + 30.0
    while bus.n_subscribers == 0 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert bus.n_subscribers == 1
    # the SSE output asks before building: only the IMU record is wanted while only the wizard listens
    assert bus.wants("imu") and not any(bus.wants(n) for n in ("pose", "detections", "status"))
    bus.publish_many([("pose", {"x": 1.0}), ("detections", {"d": []}), ("imu", {"t_ns": 1})])
    assert got_one.wait(30.0)
    (sub,) = bus._subs  # noqa: SLF001 - what was queued for the wizard
    assert fed == [{"t_ns": 1}] and sub.dropped == 0 and not sub._q  # noqa: SLF001
