"""The serve bench's host-speed probe: CPU time of a fixed loop, in this process."""

import time

from app.servebench import PROBE_ITERATIONS, host_probe


def test_probe_measures_its_own_cpu_time():
    t0 = time.process_time()
    ms = host_probe()
    spent_ms = (time.process_time() - t0) * 1e3
    assert PROBE_ITERATIONS >= 100_000
    assert 0.0 < ms <= spent_ms + 1.0  # what the loop took, within what this call took
